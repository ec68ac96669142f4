"""The simulated tasks and the generalization settings by name: the one definition the stand-in, the
evaluation and the benchmarks share.

A task's objects are listed in annotation order: mask id k (1-based) is the k-th object, and the robot comes
after them when it is annotated. The magnitudes of each setting live with the stand-in
(:mod:`groot_bridge.settings`); here are only the names, in the order every table shows them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple


@dataclass(frozen=True)
class TaskSpec:
    env_name: str
    objects: Tuple[str, ...]          # robosuite instance names, in annotation order (mask ids 1..K)
    object_names: Tuple[str, ...]     # the names a person would give them
    horizon: int                      # steps before an episode times out

    @property
    def object_ids(self) -> List[int]:
        """The mask ids of the task's objects (the ids pointcloud_node keeps)."""
        return list(range(1, len(self.objects) + 1))


TASKS: Dict[str, TaskSpec] = {
    "lift": TaskSpec("Lift", ("cube",), ("cube",), 150),
    "stack": TaskSpec("Stack", ("cubeA", "cubeB"), ("red cube", "green cube"), 300),
    "pick_place_can": TaskSpec("PickPlaceCan", ("Can",), ("can",), 400),
}

#: The paper's generalization settings, in table order.
SETTING_NAMES: Tuple[str, ...] = ("canonical", "background-easy", "background-hard", "camera-easy", "camera-hard",
                                  "new-object")


def task_spec(task: str) -> TaskSpec:
    if task not in TASKS:
        raise ValueError(f"task {task!r}: expected one of {', '.join(TASKS)}")
    return TASKS[task]
