"""The code's identity: the package version, and the git revision where the code is a checkout.

`__version__` is bumped whenever a stage's version changes, so it names the code that made a
dataset; the realized manifest records both (a wheel install has no revision: None).
"""
from __future__ import annotations

import subprocess
from pathlib import Path

__version__ = "0.3.0"


def git_revision() -> str | None:
    """HEAD's commit of the checkout this package was imported from, '+dirty' when files differ
    from it; None outside a git checkout (a wheel) or without git."""
    here = Path(__file__).resolve().parents[1]  # the package folder: its files are the code
    try:
        sha = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no", "--", "."],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return sha.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
