"""The stand-in of a task in the simulator it needs: robosuite (:class:`~groot_bridge.sim.SimTask`, this venv) or
LIBERO (:class:`~groot_bridge.libero_sim.LiberoTask`, the LIBERO venv: docs/libero.md)."""

from __future__ import annotations

from groot_bridge.libero_sim import LiberoTask
from groot_bridge.sim import SimTask
from groot_common.tasks import task_spec


def make_sim_task(task: str, **kwargs) -> SimTask:
    """``SimTask(task, **kwargs)``, or ``LiberoTask`` for a LIBERO task."""
    simulator = LiberoTask if task_spec(task).backend == LiberoTask.BACKEND else SimTask
    return simulator(task, **kwargs)
