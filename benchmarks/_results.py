"""What every benchmark shares: its flags, its last line (the ratio), the VM's steal share, and RESULTS.md.

Each benchmark builds its parser with `parser(__doc__)` (adding `--quick` and `--record`), opens a
`Run` before it measures, and ends with `run.finish(ratio, baseline, kind)`, which prints the ratio
as the last line:

    ratio 1.83x against 1 pipeline worker (competitor)

`kind` says what the baseline is: `competitor`, a way a user would pick to do the same work, or
`ceiling`, a bound no real method reaches (raw ray casting, a bare render loop), so that a ratio
under 1 is the expected reading. With `--record` the run appends an entry to RESULTS.md: the
command line, the commit (`+changes` when the working tree differs from it), the date, the wall
time, the share of the cores the VM's host took back during the run (steal, /proc/stat) and
everything the run printed. Entries are never edited by hand: rerun the command to replace one.

Not a benchmark itself (the leading underscore keeps it out of CI's loop over benchmarks/*.py).
"""
from __future__ import annotations

import argparse
import datetime
import io
import shlex
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"
RECORDED = "## Recorded runs"
KINDS = ("competitor", "ceiling")


def parser(doc: str, quick: str = "a small run for CI: under 3 minutes on 2 cores") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=quick)
    ap.add_argument("--record", action="store_true", help=f"append this run's figures to {RESULTS.name}")
    return ap


def children_cpu() -> float:
    """CPU seconds (user + system) of this process's live children, through psutil (dask's dependency):
    a child that lives on between objects, as CoACD's does, is missed by resource.RUSAGE_CHILDREN."""
    try:
        import psutil
    except ImportError:
        return 0.0
    total = 0.0
    for c in psutil.Process().children(recursive=True):
        try:
            t = c.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def host_cpu_times() -> list[int] | None:
    """The machine's CPU time counters (the `cpu` line of /proc/stat), or None off Linux."""
    try:
        return [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except OSError:
        return None


def steal_share(before, after) -> float | None:
    """The share of the cores' time a VM's host took back between two readings (steal is field 8):
    on a shared VM it moves wall times by more than the change being measured."""
    if not before or not after or len(before) < 8:
        return None
    d = [b - a for a, b in zip(before, after)]
    return d[7] / max(sum(d), 1)


def commit() -> str:
    """HEAD's short hash, with `+changes` where tracked files (but RESULTS.md) differ from it; 'unknown'
    outside git."""
    repo = Path(__file__).resolve().parent.parent

    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout.strip()

    try:
        head = git("rev-parse", "--short=7", "HEAD")
        # RESULTS.md itself does not count: each recorded run changes it
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!benchmarks/RESULTS.md")
        return head + ("+changes" if changed else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


class _Tee(io.TextIOBase):
    """stdout that also keeps what it was given, for the record."""

    def __init__(self, out):
        self.out, self.kept = out, io.StringIO()

    def write(self, s):
        self.kept.write(s)
        return self.out.write(s)

    def flush(self):
        self.out.flush()


class Run:
    """One benchmark run: its wall time and steal share from here to `finish`, and its printed lines."""

    def __init__(self, args: argparse.Namespace):
        self.record = getattr(args, "record", False)
        self.command = shlex.join(["python", _relative(sys.argv[0]), *sys.argv[1:]])
        self.cpu0, self.t0 = host_cpu_times(), time.perf_counter()
        self.tee = sys.stdout = _Tee(sys.stdout)

    def steal(self) -> float | None:
        """The steal share since the run began."""
        return steal_share(self.cpu0, host_cpu_times())

    def finish(self, ratio: float | None, baseline: str, kind: str) -> str:
        """Print the wall time, the steal share and, last, the ratio line; append the entry with --record."""
        if kind not in KINDS:
            sys.stdout = self.tee.out
            raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
        steal = self.steal()
        wall = time.perf_counter() - self.t0
        print(f"wall {wall:.1f} s; the VM's host took {'n/a' if steal is None else f'{steal:.1%}'} of the cores "
              f"(steal, /proc/stat) during the run")
        line = f"ratio {'n/a' if ratio is None else f'{ratio:.2f}x'} against {baseline} ({kind})"
        print(line)
        sys.stdout = self.tee.out
        if self.record:
            append_entry(self.command, commit(), steal, wall, self.tee.kept.getvalue())
            print(f"recorded in {RESULTS}", file=sys.stderr)
        return line


def _relative(path: str) -> str:
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path(__file__).resolve().parent.parent))
    except ValueError:
        return path


def append_entry(command: str, rev: str, steal: float | None, wall: float, output: str) -> None:
    """One entry at the end of RESULTS.md's recorded runs (the section is made on first use)."""
    text = RESULTS.read_text() if RESULTS.is_file() else "# Benchmark results\n"
    if RECORDED not in text:
        text = text.rstrip("\n") + (f"\n\n{RECORDED}\n\nWritten by `--record` (benchmarks/_results.py), oldest first; "
                                    "each entry's command reproduces it at its commit.\n")
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    steal_s = "n/a" if steal is None else f"{steal:.1%}"
    last = output.rstrip("\n").splitlines()[-1] if output.strip() else ""
    entry = (f"\n### `{command}`\n\ncommit {rev}, {date}, wall {wall:.0f} s, steal {steal_s}: **{last}**\n\n"
             f"```text\n{output.rstrip()}\n```\n")
    RESULTS.write_text(text.rstrip("\n") + "\n" + entry)
