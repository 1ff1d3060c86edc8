"""An install as a cluster user makes it: a wheel (not an editable checkout) in a fresh virtual environment."""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_and_validates_from_an_empty_folder(tmp_path):
    """The wheel carries everything a run needs (the default recipe is built in, not a file beside the
    package): from a folder outside the repository, `run` and `validate` work with no checkout."""
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO)],
                   check=True, timeout=600)
    (wheel,) = wheels.glob("deformgrasp-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py, exe = venv / "bin" / "python", venv / "bin" / "deformgrasp"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True, timeout=600)
    # The dependencies come from this test environment, as a plain path entry: the .pth files there
    # (an editable install of this checkout among them) are not processed, so only the wheel's
    # deformgrasp can be imported.
    child_site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                     capture_output=True, text=True, check=True).stdout.strip())
    (child_site / "zz_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    empty = tmp_path / "elsewhere"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    where = subprocess.run([str(py), "-c", "import deformgrasp; print(deformgrasp.__file__)"], capture_output=True,
                           text=True, cwd=empty, env=env, check=True).stdout.strip()
    assert where.startswith(str(venv)), where
    run = subprocess.run([str(exe), "run", "--limit", "2", "--stages", "ingest,watertight", "--out", "ds"],
                         capture_output=True, text=True, cwd=empty, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "recipe file not found" not in run.stderr
    check = subprocess.run([str(exe), "validate", "--out", "ds"], capture_output=True, text=True, cwd=empty, env=env)
    assert check.returncode == 0, check.stdout + check.stderr
    manifest = yaml.safe_load((empty / "ds" / "data_manifest.yaml").read_text())
    assert manifest["tables"]["meshes"]["rows"] == 2
    assert manifest["git_revision"] is None  # a wheel is not a checkout
    recipe = subprocess.run([str(exe), "recipe", "--out", "recipe.yaml"], capture_output=True, text=True, cwd=empty,
                            env=env)
    assert recipe.returncode == 0 and (empty / "recipe.yaml").read_text() == (REPO / "data_manifest.yaml").read_text()


def test_commands_that_need_no_physics_do_not_load_pybullet():
    """pybullet prints a banner on stdout when imported; a command that only reads or refuses (here `stages`)
    must not load it, or its output and one-sentence refusals begin with that banner."""
    p = subprocess.run([sys.executable, "-c", "import sys, deformgrasp.app.cli; print('pybullet' in sys.modules)"],
                       capture_output=True, text=True, check=True)
    assert p.stdout.strip().splitlines()[-1] == "False", p.stdout
