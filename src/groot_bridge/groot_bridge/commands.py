"""Validation of incoming arm commands before they reach the (simulated or real) arm (docs/architecture.md).

Plain functions, no ROS: a command is accepted, clamped to the limits, or rejected with a reason. A rejected
command makes the arm hold still; it is never forwarded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from groot_common.osc import CONTROL_HZ, OSC_OUTPUT_MAX, twist_to_action

#: Command magnitudes beyond this multiple of the controller's limit are treated as corrupt, not clamped.
REJECT_FACTOR = 3.0


@dataclass
class CommandCheck:
    action: Optional[np.ndarray]   # 7-D normalized OSC action to apply, or None when rejected
    reason: str = ""               # why it was clamped or rejected ("" when accepted as is)


def check_twist_command(linear, angular, gripper: float, frame_id: str, *, base_frame: str,
                        period: float = 1.0 / CONTROL_HZ) -> CommandCheck:
    """A ``TwistStamped`` + gripper value → the 7-D action the arm receives, or a rejection."""
    v = np.asarray(linear, dtype=np.float64)
    w = np.asarray(angular, dtype=np.float64)
    if frame_id not in ("", base_frame):
        return CommandCheck(None, f"twist frame_id {frame_id!r}: expected {base_frame!r} (the robot base frame)")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w)) and np.isfinite(gripper)):
        return CommandCheck(None, f"non-finite command: linear {v.tolist()}, angular {w.tolist()}, gripper {gripper}")
    action = twist_to_action(v, w, gripper, period, clip=False)
    if np.any(np.abs(action) > REJECT_FACTOR):
        max_linear, max_angular = twist_limits(period)
        return CommandCheck(None, f"command far out of range: linear {v.round(3).tolist()} m/s, angular "
                                  f"{w.round(3).tolist()} rad/s, gripper {gripper:.3f}; limits "
                                  f"{max_linear:.2f} m/s, {max_angular:.2f} rad/s, gripper -1..1")
    clipped = np.clip(action, -1.0, 1.0)
    reason = "" if np.array_equal(clipped, action) else "command clamped to the controller limits"
    return CommandCheck(clipped, reason)


def twist_limits(period: float = 1.0 / CONTROL_HZ) -> Tuple[float, float]:
    """(max linear m/s, max angular rad/s) the controller accepts at this control period."""
    return float(OSC_OUTPUT_MAX[0] / period), float(OSC_OUTPUT_MAX[3] / period)
