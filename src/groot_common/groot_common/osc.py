"""The robot-side contract (docs/architecture.md): Cartesian velocity = OSC delta ÷ period, and the joint names.

The robot side (robosuite's OSC pose controller in delta mode, or deoxys on a Franka) takes a 7-D normalized
action: position delta ÷ 0.05 m, axis-angle delta ÷ 0.5 rad, both per 20 Hz step, and the gripper −1 … +1.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

CONTROL_HZ = 20.0
#: ``/joint_states``: 7 arm joints and the two gripper fingers (Franka names).
ARM_JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES = ("panda_finger_joint1", "panda_finger_joint2")
#: OSC_POSE output limits of robosuite's default Panda controller: action 1.0 = 5 cm or 0.5 rad per step.
OSC_OUTPUT_MAX = np.array([0.05, 0.05, 0.05, 0.5, 0.5, 0.5])


def twist_to_action(linear, angular, gripper: float, period: float = 1.0 / CONTROL_HZ, *,
                    clip: bool = True) -> np.ndarray:
    """Cartesian velocity (m/s, rad/s, base frame) + gripper → 7-D normalized OSC action (delta × period ÷
    output limits), clipped to [-1, 1] unless ``clip=False``."""
    delta = np.concatenate([np.asarray(linear, dtype=np.float64), np.asarray(angular, dtype=np.float64)]) * period
    action = np.concatenate([delta / OSC_OUTPUT_MAX, [float(gripper)]])
    return np.clip(action, -1.0, 1.0) if clip else action


def action_to_twist(action, period: float = 1.0 / CONTROL_HZ) -> Tuple[np.ndarray, np.ndarray, float]:
    """The inverse of :func:`twist_to_action`: 7-D normalized action → (linear m/s, angular rad/s, gripper)."""
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    delta = a[:6] * OSC_OUTPUT_MAX / period
    return delta[:3], delta[3:], float(a[6])
