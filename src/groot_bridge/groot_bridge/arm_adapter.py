"""From the policy's commands to a real arm's input, with the safety a person expects (docs/architecture.md; no ROS).

``/groot/cmd/twist`` + ``/groot/cmd/gripper`` are what the policy (or a teleop) says; :class:`ArmAdapter` decides,
once per control period, what the arm is told:

- **gate**: disabled (the default until a person enables it), or a dead-man signal that is not held → stop;
- the project's safety rule (:mod:`groot_common.safety`, docs/safety.md) over the command and end-effector pose
  streams: **stale** (no command received within ``stale_after_s``, no pose within ``pose_stale_after_s``; by
  receive time, checked every tick, so the arm stops within one control period of the input going quiet) or
  **refused** (a non-finite, wrong-frame or far out-of-range command, a non-finite pose) → stop, with the reason;
  resumed by the next valid input;
- **speed limits** per axis (clamped);
- **workspace bounds**: the end effector may not leave a box in the base frame. A velocity component is clamped
  so that one period of it ends inside the box; outside the box (after a manual move) only motion back towards
  it is allowed. Without a fresh end-effector pose the bounds cannot be enforced → stop.

A stop is a zero twist with the gripper held where it was (a stale input must not drop what the gripper holds).

Two outputs (``arm_adapter_node``'s ``output``): the twist itself, as a ``TwistStamped`` in the base frame for
MoveIt Servo, or (:func:`osc_delta`) a deoxys-style normalized OSC delta (position ÷ ``translation_scale`` m, axis-angle ÷ ``rotation_scale`` rad per
period, gripper −1 open … +1 grasp: deoxys moves the fingers apart for a < 0 and grasps for a ≥ 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from groot_bridge.commands import check_twist_command
from groot_common.osc import CONTROL_HZ
from groot_common.safety import INVALID, StreamGuard, finite_problem

COMMAND, POSE = "command", "pose"   # the streams the safety rule keeps

ACTIVE, DISABLED, DEADMAN, STALE, NO_POSE, REJECTED = "active", "disabled", "deadman", "stale", "no-pose", "rejected"


@dataclass(frozen=True)
class AdapterLimits:
    """The cell's limits: end-effector box (m, base frame) and per-axis speeds (m/s, rad/s)."""

    minimum: Sequence[float] = (0.25, -0.4, -0.1)
    maximum: Sequence[float] = (0.85, 0.4, 0.5)
    max_linear: float = 0.25
    max_angular: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.minimum, float), np.asarray(self.maximum, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"workspace bounds {list(self.minimum)} .. {list(self.maximum)}: expected two finite "
                             "[x, y, z] in metres")
        if np.any(hi <= lo):
            raise ValueError(f"workspace bounds {lo.tolist()} .. {hi.tolist()}: every maximum must exceed its minimum")
        if not (self.max_linear > 0 and self.max_angular > 0 and np.isfinite(self.max_linear)
                and np.isfinite(self.max_angular)):
            raise ValueError(f"speed limits {self.max_linear} m/s, {self.max_angular} rad/s: expected > 0")


@dataclass(frozen=True)
class ArmCommand:
    linear: np.ndarray     # (3,) m/s, base frame
    angular: np.ndarray    # (3,) rad/s, base frame
    gripper: float         # -1 open .. +1 close
    state: str             # ACTIVE, or why the arm is stopped
    reason: str = ""       # what was clamped or why it stopped

    @property
    def moving(self) -> bool:
        return bool(np.any(self.linear) or np.any(self.angular))


class ArmAdapter:
    def __init__(self, limits: AdapterLimits = AdapterLimits(), *, base_frame: str = "panda_link0",
                 period_s: float = 1.0 / CONTROL_HZ, stale_after_s: float = 0.1, pose_stale_after_s: float = 0.1,
                 deadman_timeout_s: Optional[float] = None, enabled: bool = False) -> None:
        """``deadman_timeout_s``: None = no dead-man signal; otherwise a held (True) signal newer than this is
        needed on top of the enable gate."""
        if not (0 < period_s <= 1.0 and stale_after_s > 0 and pose_stale_after_s > 0):
            raise ValueError(f"period {period_s} s, stale limits {stale_after_s} / {pose_stale_after_s} s: expected "
                             "0 < period ≤ 1 and limits > 0")
        if deadman_timeout_s is not None and deadman_timeout_s <= 0:
            raise ValueError(f"dead-man timeout {deadman_timeout_s} s: expected > 0 (or none)")
        self.limits = limits
        self.minimum, self.maximum = np.asarray(limits.minimum, float), np.asarray(limits.maximum, float)
        self.base_frame = base_frame
        self.period_s = float(period_s)
        self.deadman_timeout_s = deadman_timeout_s
        self.enabled = bool(enabled)
        self.gripper = -1.0
        self.guard = StreamGuard((COMMAND, POSE), {COMMAND: stale_after_s, POSE: pose_stale_after_s})
        self._twist: Optional[tuple] = None        # (linear, angular) of the newest valid command
        self._position: Optional[np.ndarray] = None   # the newest valid end-effector position
        self._deadman: Optional[tuple] = None      # (held, received_s)

    # --- inputs ---------------------------------------------------------------------------------------------
    def set_enabled(self, enabled: bool) -> None:
        """The gate. Enabling never replays a command that arrived while disabled."""
        if bool(enabled) and not self.enabled:
            self._twist = None
            self.guard.forget(COMMAND)
        self.enabled = bool(enabled)

    def command(self, linear, angular, frame_id: str, now_s: float) -> str:
        """A twist command; returns "" or why it was refused (a refused command stops the arm)."""
        check = check_twist_command(linear, angular, 0.0, frame_id, base_frame=self.base_frame, period=self.period_s)
        if check.action is None:
            self._twist = None
            self.guard.reject(COMMAND, check.reason)
            return check.reason
        self._twist = (np.asarray(linear, float), np.asarray(angular, float))
        self.guard.accept(COMMAND, now_s)
        return ""

    def set_gripper(self, value: float) -> str:
        if not np.isfinite(value):
            return f"gripper command {value}: expected a finite value in -1 .. 1; held at {self.gripper:+.2f}"
        self.gripper = float(np.clip(value, -1.0, 1.0))
        return ""

    def end_effector(self, position, now_s: float) -> str:
        """The end-effector position; returns "" or why it was refused (the bounds cannot be kept: stop)."""
        xyz = np.asarray(position, float)
        problem = (f"end-effector position: expected [x, y, z], got shape {xyz.shape}" if xyz.shape != (3,)
                   else finite_problem(xyz, "end-effector position"))
        if problem:
            self.guard.reject(POSE, problem)
            return problem
        self._position = xyz
        self.guard.accept(POSE, now_s)
        return ""

    def deadman(self, held: bool, now_s: float) -> None:
        self._deadman = (bool(held), float(now_s))

    # --- one control period -----------------------------------------------------------------------------------
    def tick(self, now_s: float) -> ArmCommand:
        if not self.enabled:
            return self._stop(DISABLED, "disabled: enable to move")
        if self.deadman_timeout_s is not None and (
                self._deadman is None or not self._deadman[0] or now_s - self._deadman[1] > self.deadman_timeout_s):
            return self._stop(DEADMAN, "dead-man signal not held")
        violation = self.guard.violation(now_s)
        if violation is not None:
            if violation.stream == POSE:
                return self._stop(NO_POSE, f"no valid, fresh end-effector pose ({violation}): workspace bounds "
                                           "cannot be enforced")
            return self._stop(REJECTED if violation.kind == INVALID else STALE, str(violation))
        linear, angular = self._twist
        limited_linear = np.clip(linear, -self.limits.max_linear, self.limits.max_linear)
        limited_angular = np.clip(angular, -self.limits.max_angular, self.limits.max_angular)
        reasons = [] if (np.array_equal(limited_linear, linear) and np.array_equal(limited_angular, angular)) else \
            ["speed limited"]
        bounded = self.bound(limited_linear, self._position)
        if not np.array_equal(bounded, limited_linear):
            reasons.append("held at the workspace bounds")
        return ArmCommand(bounded, limited_angular, self.gripper, ACTIVE, "; ".join(reasons))

    def bound(self, linear: np.ndarray, position: np.ndarray) -> np.ndarray:
        """Each component clamped so that one period of it ends inside the box; from outside, only inwards."""
        low = np.minimum((self.minimum - position) / self.period_s, 0.0)
        high = np.maximum((self.maximum - position) / self.period_s, 0.0)
        return np.clip(linear, low, high)

    def _stop(self, state: str, reason: str) -> ArmCommand:
        return ArmCommand(np.zeros(3), np.zeros(3), self.gripper, state, reason)


def osc_delta(command: ArmCommand, period_s: float = 1.0 / CONTROL_HZ, translation_scale: float = 0.05,
              rotation_scale: float = 1.0) -> np.ndarray:
    """The 7-D normalized OSC delta a deoxys-style controller takes (its defaults: 0.05 m and 1.0 rad per unit)."""
    delta = np.concatenate([command.linear * period_s / translation_scale, command.angular * period_s / rotation_scale])
    return np.concatenate([np.clip(delta, -1.0, 1.0), [command.gripper]])
