"""Fault injection for the crash tests: real native aborts, kept out of the package.

Python imports this module at start-up when this folder is on PYTHONPATH (tests.helpers.fault_env
puts it there for a child process). Each variable makes one kind of process die by SIGABRT:
- DEFORMGRASP_TEST_CRASH_ON=stage:object_id  a worker, when it starts that stage on that object;
- DEFORMGRASP_TEST_COACD_ABORT=1             the CoACD child, when it is asked for a decomposition
  (as CoACD's failed assertions do).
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
