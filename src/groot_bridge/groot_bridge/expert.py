"""A scripted expert that solves lift, stack, pick_place_can and the LIBERO tasks from privileged poses
(docs/simulation.md, docs/libero.md).

Everything is in the robot base frame and in 7-D normalized OSC delta actions, exactly what a person's teleop
produces: a waypoint state machine — above the object with the gripper open and yaw aligned to the object's
nearest 90° symmetry, descend, close, lift, and for place tasks carry above the target, lower, open, retreat.
A phase ends when its waypoint is reached or progress stalls (< 1 mm in 5 steps: OSC payload sag).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from groot_common.transforms import matrix_to_quaternion, rotation_about_axis
from groot_common.osc import OSC_OUTPUT_MAX

OPEN, CLOSE = -1.0, 1.0


@dataclass(frozen=True)
class HandleGrasp:
    """How the expert picks and places a LIBERO object by a part of it (a handle, a rim): the grasp point in the
    object's frame, the object axis the fingers close along, and where the object's frame goes over the target."""

    offset: tuple                # grasp point, object frame (m)
    finger_axis: int             # the object axis the fingers close along (0 x, 1 y)
    place_height: float          # object frame above the target's frame at release (m)
    lift: float = 0.12           # lift above the grasp before carrying (m)
    finger_yaw_deg: float = 0.0  # the fingers' heading turned this far from the finger axis (about the vertical)
    carry_clearance: float = 0.08  # the carry's height above the release pose (m)


#: The LIBERO tasks' grasps, measured on their meshes (docs/libero.md).
HANDLE_GRASPS = {
    # the handle's outer vertical bar (1.3 cm thick in x, at local +y), 3.5 cm above the pot's mid-height; the
    # cook region's site lies 2 cm below the stove's surface, the pot's frame 6.7 cm above its base
    "libero_moka_pot": HandleGrasp((0.0, 0.075, 0.035), 0, 0.0986),
    # the rim opposite the handle (9 cm out along the pan's -x, 3 cm above its bottom), fingers across the rim. By
    # the handle, the hand hits the moka pot beside it, whose own handle points at the pan's (11 of 100 init states
    # failed, whatever the grasp's offset and yaw); lifted 18 cm and carried 14 cm above the release, to pass over
    # the pot on the way to the stove
    "libero_frying_pan": HandleGrasp((-0.09, 0.0, 0.03), 0, 0.033, lift=0.18, carry_clearance=0.14),
    # the rim opposite the handle (the mug's wall at -6.6 cm along its x; the handle is too close to the wall for
    # a finger), fingers across the wall, 2.3 cm below the rim; the plate's rim is 1.6 cm above the plate's frame
    "libero_mug_on_plate": HandleGrasp((-0.066, 0.0, 0.08), 0, 0.026),
}
EXPERT_TASKS = ("lift", "stack", "pick_place_can") + tuple(HANDLE_GRASPS)


def rotation_to_axis_angle(rotation: np.ndarray) -> np.ndarray:
    q = matrix_to_quaternion(rotation)  # (x, y, z, w), w >= 0
    s = np.linalg.norm(q[:3])
    if s < 1e-12:
        return np.zeros(3)
    return q[:3] / s * 2.0 * np.arctan2(s, q[3])


def yaw_of(rotation: np.ndarray, axis: int = 0) -> float:
    """Heading in the base xy-plane of one of a rotation's axes."""
    return float(np.arctan2(rotation[1, axis], rotation[0, axis]))


def wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


@dataclass
class Phase:
    name: str
    target: np.ndarray          # eef position waypoint, base frame
    grip: float
    tolerance: float = 0.01
    hold_steps: int = 0         # fixed-duration phases (closing, opening)


class ScriptedExpert:
    """``act(ee_pose, object_poses, target_pose) -> action``; one instance per episode (or call reset)."""

    def __init__(self, task: str, *, approach_height: float = 0.10, lift_height: float = 0.15,
                 gain: float = 0.05, object_scale: float = 1.0) -> None:
        """``object_scale``: the size factor of the task objects (privileged, from the episode's perturbation);
        it sets how high cubeA is released above cubeB."""
        if task not in EXPERT_TASKS:
            raise ValueError(f"expert task {task!r}: expected one of {', '.join(EXPERT_TASKS)}")
        self.task = task
        self.handle = HANDLE_GRASPS.get(task)
        self.approach_height, self.lift_height, self.gain = approach_height, lift_height, gain
        self.object_scale = object_scale
        self.reset()

    def reset(self) -> None:
        self.phases: List[Phase] = []
        self.index = 0
        self.steps_in_phase = 0
        self.progress: List[float] = []
        self.down_rotation: Optional[np.ndarray] = None
        self.grasp_rotation: Optional[np.ndarray] = None
        self.grasp_offset: Optional[np.ndarray] = None   # handle grasps: eef minus object position at the grasp
        self.done = False

    @property
    def phase(self) -> str:
        return self.phases[self.index].name if self.phases and self.index < len(self.phases) else "done"

    def _plan(self, ee: np.ndarray, objects: np.ndarray, target: Optional[np.ndarray]) -> None:
        self.down_rotation = ee[:3, :3].copy()
        obj = objects[0]
        if self.handle is not None:
            self._plan_handle(obj)
            return
        grasp = obj[:3, 3].copy()
        if self.task == "pick_place_can":
            grasp[2] += 0.0
        above = grasp + [0, 0, self.approach_height]
        lifted = grasp + [0, 0, self.lift_height]
        self.grasp_rotation = self._grasp_rotation(obj, objects, target)
        phases = [Phase("approach", above, OPEN, 0.012), Phase("descend", grasp, OPEN, 0.006),
                  Phase("close", grasp, CLOSE, hold_steps=10), Phase("lift", lifted, CLOSE, 0.015)]
        if self.task == "stack":
            phases += [Phase("carry", None, CLOSE, 0.01), Phase("lower", None, CLOSE, 0.006),
                       Phase("release", None, OPEN, hold_steps=8), Phase("retreat", None, OPEN, 0.02)]
        elif self.task == "pick_place_can":
            phases += [Phase("carry", None, CLOSE, 0.02), Phase("lower", None, CLOSE, 0.015),
                       Phase("release", None, OPEN, hold_steps=8), Phase("retreat", None, OPEN, 0.03)]
        self.phases = phases

    def _plan_handle(self, obj: np.ndarray) -> None:
        """Pick by the handle from above, carry over the target keeping the grasp, set down, let go, rise."""
        h = self.handle
        grasp = obj[:3, 3] + obj[:3, :3] @ np.asarray(h.offset, dtype=np.float64)
        self.grasp_offset = grasp - obj[:3, 3]
        # fingers (eef y) along the object's finger axis: of the two headings, the one nearer the current
        current = yaw_of(self.down_rotation, axis=1)
        heading = yaw_of(obj[:3, :3], axis=h.finger_axis) + np.deg2rad(h.finger_yaw_deg)
        best = min((wrap(heading + k * np.pi) for k in range(2)), key=lambda c: abs(wrap(c - current)))
        self.grasp_rotation = rotation_about_axis([0, 0, 1], wrap(best - current)) @ self.down_rotation
        self.phases = [Phase("approach", grasp + [0, 0, self.approach_height], OPEN, 0.01),
                       Phase("descend", grasp, OPEN, 0.005), Phase("close", grasp, CLOSE, hold_steps=10),
                       Phase("lift", grasp + [0, 0, h.lift], CLOSE, 0.015), Phase("carry", None, CLOSE, 0.01),
                       Phase("lower", None, CLOSE, 0.006), Phase("release", None, OPEN, hold_steps=8),
                       Phase("retreat", None, OPEN, 0.02)]

    def _handle_target(self, phase: Phase, ee: np.ndarray, target: np.ndarray) -> np.ndarray:
        placed = target[:3, 3] + self.grasp_offset + [0.0, 0.0, self.handle.place_height]
        if phase.name == "carry":
            return placed + [0.0, 0.0, self.handle.carry_clearance]
        if phase.name == "lower":
            return placed
        if phase.name == "release":
            return ee[:3, 3]
        return placed + [0.0, 0.0, 0.10]

    def _grasp_rotation(self, obj: np.ndarray, objects: np.ndarray, target: Optional[np.ndarray]) -> np.ndarray:
        """Gripper pointing down, yaw on the object's nearest 90° symmetry; for stack, fingers (eef y) kept
        perpendicular to the A→B direction so they do not hit the second cube."""
        current = yaw_of(self.down_rotation, axis=1)
        object_yaw = yaw_of(obj[:3, :3], axis=0)
        candidates = [wrap(object_yaw + k * np.pi / 2) for k in range(4)]
        if self.task == "stack" and target is not None:
            direction = target[:3, 3] - obj[:3, 3]
            heading = np.arctan2(direction[1], direction[0])
            score = [abs(np.cos(c - heading)) + 0.1 * abs(wrap(c - current)) for c in candidates]
        else:
            score = [abs(wrap(c - current)) for c in candidates]
        best = candidates[int(np.argmin(score))]
        return rotation_about_axis([0, 0, 1], wrap(best - current)) @ self.down_rotation

    def _dynamic_target(self, phase: Phase, ee: np.ndarray, objects: np.ndarray,
                        target: Optional[np.ndarray]) -> np.ndarray:
        if phase.target is not None:
            return phase.target
        if self.handle is not None:
            return self._handle_target(phase, ee, target)
        if self.task == "stack":
            b = target[:3, 3]
            if phase.name == "carry":
                return b + [0, 0, 0.10]
            if phase.name == "lower":
                # cubeA's centre resting on cubeB: half sizes 0.02 + 0.025 (canonical), scaled, plus a margin.
                return b + [0, 0, 0.045 * self.object_scale + 0.01]
            if phase.name == "release":
                return ee[:3, 3]
            return b + [0, 0, 0.15]
        bin_target = target[:3, 3]
        if phase.name == "carry":
            return bin_target + [0, 0, 0.20]
        if phase.name == "lower":
            return bin_target + [0, 0, 0.12]
        if phase.name == "release":
            return ee[:3, 3]
        return bin_target + [0, 0, 0.25]

    def act(self, ee_pose: np.ndarray, object_poses: np.ndarray, target_pose: Optional[np.ndarray] = None
            ) -> np.ndarray:
        if not self.phases:
            self._plan(ee_pose, object_poses, target_pose)
        if self.index >= len(self.phases):
            self.done = True
            return np.array([0, 0, 0, 0, 0, 0, self.phases[-1].grip])
        phase = self.phases[self.index]
        goal = self._dynamic_target(phase, ee_pose, object_poses, target_pose)
        if phase.name == "release" and phase.target is None:
            phase.target = goal.copy()  # hold still where the release started
        error = goal - ee_pose[:3, 3]
        action = np.zeros(7)
        action[:3] = np.clip(error / self.gain, -1.0, 1.0)
        rotation_error = rotation_to_axis_angle(self.grasp_rotation @ ee_pose[:3, :3].T)
        action[3:6] = np.clip(rotation_error / OSC_OUTPUT_MAX[3:], -1.0, 1.0)
        action[6] = phase.grip
        self.steps_in_phase += 1
        distance = float(np.linalg.norm(error))
        self.progress.append(distance)
        if phase.hold_steps:
            finished = self.steps_in_phase >= phase.hold_steps
        else:
            stalled = len(self.progress) > 5 and self.progress[-6] - distance < 0.001 and self.steps_in_phase > 8
            finished = distance < phase.tolerance or stalled
        if finished:
            self.index += 1
            self.steps_in_phase = 0
            self.progress = []
        return action
