"""The simulated tasks, the generalization settings and the deployment faults by name: the one definition the
stand-in, the evaluation and the benchmarks share.

A task's objects are listed in annotation order: mask id k (1-based) is the k-th object, and the robot comes
after them when it is annotated. The magnitudes of each setting live with the stand-in
(:mod:`groot_bridge.settings`); here are only the names, in the order every table shows them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Tuple


@dataclass(frozen=True)
class TaskSpec:
    env_name: str                     # robosuite environment, or the LIBERO task (its BDDL file's name)
    objects: Tuple[str, ...]          # robosuite instance names, in annotation order (mask ids 1..K)
    object_names: Tuple[str, ...]     # the names a person would give them
    horizon: int                      # steps before an episode times out
    backend: str = "robosuite"        # the simulator: robosuite (this venv) or libero (a venv of its own)
    suite: str = ""                   # LIBERO: the benchmark suite the task comes from
    settings: Tuple[str, ...] = ()    # the generalization settings its stand-in has; () = all of SETTING_NAMES
    new_object: str = ""              # LIBERO: the object category the first object is built from in new-object
    instruction: str = ""             # the task in words (LeRobot's per-frame "task"; LIBERO's language goal)

    @property
    def object_ids(self) -> List[int]:
        """The mask ids of the task's objects (the ids pointcloud_node keeps)."""
        return list(range(1, len(self.objects) + 1))


#: The paper's generalization settings, in table order.
PAPER_SETTING_NAMES: Tuple[str, ...] = ("canonical", "background-easy", "background-hard", "camera-easy",
                                        "camera-hard", "new-object")
#: Every setting of the robosuite stand-in, in table order: the paper's, then look-alike clutter (copies of the task
#: objects' boxes, near them, of nearby colours and sizes: docs/simulation.md).
SETTING_NAMES: Tuple[str, ...] = PAPER_SETTING_NAMES + ("lookalike-clutter",)
#: The settings the LIBERO stand-in has (docs/libero.md); new-object where LIBERO has another object of the kind.
LIBERO_SETTINGS: Tuple[str, ...] = ("canonical", "background-easy", "background-hard", "camera-easy", "camera-hard")
LIBERO_NEW_OBJECT_SETTINGS: Tuple[str, ...] = LIBERO_SETTINGS + ("new-object",)

TASKS: Dict[str, TaskSpec] = {
    "lift": TaskSpec("Lift", ("cube",), ("cube",), 150, instruction="lift the cube"),
    "stack": TaskSpec("Stack", ("cubeA", "cubeB"), ("red cube", "green cube"), 300,
                      instruction="stack the red cube on the green cube"),
    "pick_place_can": TaskSpec("PickPlaceCan", ("Can",), ("can",), 400, settings=PAPER_SETTING_NAMES,
                               instruction="put the can into its bin"),
    # The paper's LIBERO scenes (docs/libero.md). Its third task, "reposition the yellow and white mug", is not
    # among the bundled ones: libero_mug_on_plate is the closest (the same mug, put on the right-hand plate).
    # New-object: LIBERO's yellow moka pot, its white porcelain mug; it has no second frying pan.
    "libero_moka_pot": TaskSpec("KITCHEN_SCENE3_put_the_moka_pot_on_the_stove", ("moka_pot_1", "flat_stove_1"),
                                ("moka pot", "stove"), 600, backend="libero", suite="libero_90",
                                settings=LIBERO_NEW_OBJECT_SETTINGS, new_object="yellow_moka_pot",
                                instruction="put the moka pot on the stove"),
    "libero_frying_pan": TaskSpec("KITCHEN_SCENE3_put_the_frying_pan_on_the_stove",
                                  ("chefmate_8_frypan_1", "flat_stove_1"), ("frying pan", "stove"), 600,
                                  backend="libero", suite="libero_90", settings=LIBERO_SETTINGS,
                                  instruction="put the frying pan on the stove"),
    "libero_mug_on_plate": TaskSpec("LIVING_ROOM_SCENE5_put_the_yellow_and_white_mug_on_the_right_plate",
                                    ("white_yellow_mug_1", "plate_2"), ("yellow and white mug", "right plate"), 600,
                                    backend="libero", suite="libero_90", settings=LIBERO_NEW_OBJECT_SETTINGS,
                                    new_object="white_porcelain_mug",
                                    instruction="put the yellow and white mug on the right plate"),
}

#: Simulator seeds from here on are evaluation episodes (``groot_eval``); demonstrations use 0..N-1. The LIBERO
#: stand-in draws evaluation episodes from the benchmark's 50 init states and demonstrations from the 50 others.
EVAL_SEED_BASE = 100_000

#: The faults a deployment brings, by name: the stand-in parameters (docs/simulation.md) and magnitudes each
#: sets; ``groot_eval --fault NAME`` runs them (rows ``<method>+NAME``). The frame faults need the realtime clock.
FAULTS: Dict[str, Dict[str, str]] = {
    # an RGB-D camera's depth: 2 mm at 1 m, growing with distance squared (the table is 1.0-1.6 m away)
    "depth-noise": {"depth_noise": "0.002"},
    # no depth on half the pixels at depth edges and on dark or saturated surfaces
    "depth-holes": {"depth_edge_holes": "0.5", "depth_dark_holes": "0.5"},
    "dropped-frames": {"frame_drop": "0.2"},                            # one frame in five never arrives
    "late-frames": {"frame_late": "0.2", "frame_late_s": "0.06"},       # one in five arrives 60 ms late
    # 3 s into every episode, 0.5 s during which every frame arrives 250 ms late
    "latency-spike": {"spike_at_s": "3.0", "spike_duration_s": "0.5", "spike_delay_s": "0.25"},
    # the camera knocked after calibration: 5 mm sideways, 2° yaw, 1° down; the extrinsics stay as calibrated
    "camera-bump": {"camera_bump_shift": "[0.005, 0.0, 0.0]", "camera_bump_yaw_deg": "2.0",
                    "camera_bump_pitch_deg": "1.0"},
}
#: The faults only a realtime stand-in has (when frames arrive).
REALTIME_FAULTS: Tuple[str, ...] = ("dropped-frames", "late-frames", "latency-spike")


def task_settings(task: str) -> Tuple[str, ...]:
    """The generalization settings ``task``'s stand-in has."""
    return task_spec(task).settings or SETTING_NAMES


def task_spec(task: str) -> TaskSpec:
    if task not in TASKS:
        raise ValueError(f"task {task!r}: expected one of {', '.join(TASKS)}")
    return TASKS[task]

