"""Fault injection for the crash tests: real native aborts, kept out of the package.

Python imports this module at start-up when this folder is on PYTHONPATH (tests.helpers.fault_env
puts it there for a child process). Each variable makes one kind of process die by SIGABRT:
- DEFORMGRASP_TEST_CRASH_ON=stage:object_id  a worker, when it starts that stage on that object;
- DEFORMGRASP_TEST_COACD_ABORT=1             the CoACD child, when it is asked for a decomposition
  (as CoACD's failed assertions do);
and one makes a worker wait: DEFORMGRASP_TEST_HOLD_ON (below), for tests of what runs beside a run.
"""
import os

_crash_on = os.environ.get("DEFORMGRASP_TEST_CRASH_ON")
if _crash_on:
    from deformgrasp.stages.base import Stage

    _run_object = Stage.run_object

    def _run_object_or_abort(self, object_row, *args, **kwargs):
        if f"{self.name}:{object_row['object_id']}" == _crash_on:
            os.abort()
        return _run_object(self, object_row, *args, **kwargs)

    Stage.run_object = _run_object_or_abort

if os.environ.get("DEFORMGRASP_TEST_COACD_ABORT"):
    import coacd

    def _abort(*args, **kwargs):
        os.abort()

    coacd.run_coacd = _abort

# DEFORMGRASP_TEST_HOLD_ON=stage:object_id with DEFORMGRASP_TEST_HOLD_FILE=PATH: a worker that starts that
# stage on that object writes PATH.held and waits until PATH exists (the test's release), so a test can
# act while a run is surely in the middle of its work, with no timing guess.
_hold_on = os.environ.get("DEFORMGRASP_TEST_HOLD_ON")
if _hold_on:
    import time
    from pathlib import Path

    from deformgrasp.stages.base import Stage

    _held_run_object = Stage.run_object
    _release = Path(os.environ["DEFORMGRASP_TEST_HOLD_FILE"])

    def _run_object_held(self, object_row, *args, **kwargs):
        if f"{self.name}:{object_row['object_id']}" == _hold_on:
            _release.with_name(_release.name + ".held").write_text(str(os.getpid()))
            deadline = time.time() + 300
            while not _release.exists() and time.time() < deadline:
                time.sleep(0.05)
        return _held_run_object(self, object_row, *args, **kwargs)

    Stage.run_object = _run_object_held
