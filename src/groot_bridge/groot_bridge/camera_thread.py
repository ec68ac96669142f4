"""The realtime stand-in's camera: a thread that exposes frames at its own rate from the newest physics state (no ROS).

A robot's camera does not wait for the arm's controller, and the controller does not wait for a picture. In
realtime the stand-in steps physics at 20 Hz on its own clock and hands each new state to a :class:`CameraThread`
(:meth:`CameraThread.post`, a copy of a few hundred floats); the thread renders the newest state at ``rate_hz``
with a :class:`~groot_bridge.scene_camera.SceneCamera` of its own, stamps the frame with its exposure time and
passes it on. Rendering (most of a step's work) then costs physics nothing but a share of the CPU: MuJoCo's
render and read-back run with the GIL released.

The model is shared: whoever changes it (a reset applies the setting's perturbations) holds ``model_lock``,
which every render holds too. A render that raises stops the thread with the error kept in :attr:`fault`,
and no further frame is sent (the node then stops the arm, docs/safety.md).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from groot_bridge.scene_camera import SceneCamera, SceneState
from groot_bridge.step_timing import StepTiming

LOG = logging.getLogger("groot.camera")


@dataclass(frozen=True)
class CameraFrame:
    rgb: np.ndarray                 # (H, W, 3) uint8
    depth_m: np.ndarray             # (H, W) float32, metres along the optical axis
    masks: Optional[np.ndarray]     # (H, W) uint8 annotation labels, when the camera renders them
    stamp_ns: int                   # exposure time
    state: SceneState               # the physics state the picture shows


class CameraThread:
    def __init__(self, make_camera: Callable[[], SceneCamera], rate_hz: float,
                 deliver: Callable[[CameraFrame], None], now_ns: Callable[[], int],
                 model_lock: threading.Lock, thread_setup: Optional[Callable[[], None]] = None) -> None:
        """``make_camera`` is called in the thread (a GL context is current in one thread only); ``deliver`` gets
        every frame, in the thread; ``now_ns`` is the clock frames are stamped with (the node's ROS clock);
        ``thread_setup`` runs first in the thread (e.g. its scheduling priority, which the renderer's own worker
        threads then inherit)."""
        if not 1.0 <= rate_hz <= 120.0:
            raise ValueError(f"camera rate {rate_hz} Hz: expected 1..120 Hz")
        self.period_s = 1.0 / float(rate_hz)
        self.make_camera, self.deliver, self.now_ns, self.model_lock = make_camera, deliver, now_ns, model_lock
        self.thread_setup = thread_setup
        self.timing = StepTiming(self.period_s, late_after_s=2.0 * self.period_s)
        self.fault: Optional[BaseException] = None
        self.ready = threading.Event()     # the camera is open (set also when opening failed: see fault)
        self._state: Optional[SceneState] = None
        self._posted = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def post(self, state: SceneState) -> None:
        """The newest physics state; the next exposure shows it (older ones not yet shown are skipped)."""
        with self._posted:
            self._state = state
            self._posted.notify()

    def pause(self) -> None:
        """Between episodes: no frame until the next :meth:`post`, and the gap is not a late frame."""
        with self._posted:
            self._state = None
        self.timing.reset_gap()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self._posted:
            self._posted.notify()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        camera = None
        try:
            if self.thread_setup is not None:
                self.thread_setup()
            camera = self.make_camera()
            camera.open()
            self.ready.set()
            due = time.monotonic()
            while not self._stop.is_set():
                with self._posted:
                    while self._state is None and not self._stop.is_set():
                        self._posted.wait(0.1)
                        due = time.monotonic()   # paused: the next exposure is when a state comes
                    state = self._state
                if self._stop.is_set():
                    break
                wait = due - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                start = time.monotonic()
                # a camera more than a period behind drops the exposures it missed instead of bursting
                due = max(due + self.period_s, start)
                with self._posted:
                    state = self._state or state
                stamp_ns = self.now_ns()
                with self.model_lock:
                    rgb, depth, masks = camera.render_state(state)
                self.deliver(CameraFrame(rgb, depth, masks, stamp_ns, state))
                self.timing.record(start, time.monotonic() - start)
        except BaseException as error:  # noqa: BLE001 — kept for the node, which stops the arm and exits
            self.fault = error
            LOG.error("camera thread stopped: %s: %s", type(error).__name__, error)
        finally:
            self.ready.set()
            if camera is not None:
                try:
                    camera.close()
                except Exception as error:  # noqa: BLE001 — closing at shutdown; the frames are what matter
                    LOG.warning("camera close: %s", error)
