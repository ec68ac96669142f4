"""The realtime stand-in's camera: a thread that exposes frames at its own rate from the newest physics state (no ROS).

A robot's camera does not wait for the arm's controller, and the controller does not wait for a picture. In
realtime the stand-in steps physics at 20 Hz on its own clock and hands each new state to a :class:`CameraThread`
(:meth:`CameraThread.post`, a copy of a few hundred floats); the thread renders it with a
:class:`~groot_bridge.scene_camera.SceneCamera` of its own and passes the frame on. Rendering (most of a step's
work) then costs physics nothing but a share of the CPU: MuJoCo's render and read-back run with the GIL released.

Two triggers: ``step`` exposes each new state as physics reaches it, stamped with the state's time (a camera
triggered by the controller, and the faithful one here: the simulated world only changes at the physics ticks,
so a picture taken between two shows a world up to a period old); ``free`` exposes the newest state on the
camera's own clock at ``rate_hz``, stamped with the exposure time (a free-running camera, e.g. at 30 Hz). Both
hold 20 Hz on the 2-core CPU with the whole graph (bench/realtime_bench.py); ``step``'s frames are about 50 ms
fresher, which did not change closed-loop success measurably (docs/simulation.md).

The model is shared: whoever changes it (a reset applies the setting's perturbations) holds ``model_lock``,
which every render holds too. A render that raises stops the thread with the error kept in :attr:`fault`,
and no further frame is sent (the node then stops the arm, docs/safety.md).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from groot_bridge.camera_faults import FrameSchedule
from groot_bridge.scene_camera import SceneCamera, SceneState
from groot_bridge.step_timing import StepTiming

LOG = logging.getLogger("groot.camera")
TRIGGERS = ("step", "free")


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
                 model_lock: threading.Lock, thread_setup: Optional[Callable[[], None]] = None,
                 trigger: str = "free", schedule: Optional[FrameSchedule] = None) -> None:
        """``make_camera`` is called in the thread (a GL context is current in one thread only); ``deliver`` gets
        every frame, in the thread; ``now_ns`` is the clock free-running frames are stamped with (the node's ROS
        clock); ``rate_hz``: the free-running rate, or the rate states come at (for the late-frame count);
        ``thread_setup`` runs first in the thread (e.g. its scheduling priority, which the renderer's own worker
        threads then inherit); ``schedule`` drops or delays frames (the camera faults of
        :mod:`groot_bridge.camera_faults`)."""
        if not 1.0 <= rate_hz <= 120.0:
            raise ValueError(f"camera rate {rate_hz} Hz: expected 1..120 Hz")
        if trigger not in TRIGGERS:
            raise ValueError(f"camera trigger {trigger!r}: expected one of {', '.join(TRIGGERS)}")
        self.trigger = trigger
        self.period_s = 1.0 / float(rate_hz)
        self.make_camera, self.deliver, self.now_ns, self.model_lock = make_camera, deliver, now_ns, model_lock
        self.thread_setup = thread_setup
        self.schedule = schedule
        self.dropped = 0                     # frames the schedule dropped
        self._later = DelayedDelivery(deliver) if schedule is not None else None
        self.timing = StepTiming(self.period_s, late_after_s=2.0 * self.period_s)
        self.fault: Optional[BaseException] = None
        self.ready = threading.Event()     # the camera is open (set also when opening failed: see fault)
        self._state: Optional[SceneState] = None
        self._warm_up: Optional[SceneState] = None
        self._posted = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def start(self, warm_up: Optional[SceneState] = None) -> None:
        """Opens the camera in its thread; with ``warm_up``, renders that state once (not delivered) before
        :attr:`ready`, so the first frame of an episode does not pay the renderer's first-use set-up."""
        self._warm_up = warm_up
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
        if self._later is not None:
            self._later.stop()
        self._stop.set()
        with self._posted:
            self._posted.notify()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _wait_for_state(self, shown: Optional[SceneState]) -> Optional[SceneState]:
        """The newest state once there is one other than ``shown``; None when stopped."""
        with self._posted:
            while (self._state is None or self._state is shown) and not self._stop.is_set():
                self._posted.wait(0.1)
            return None if self._stop.is_set() else self._state

    def _triggered(self):
        """(start, state, stamp) per new state, at once."""
        state = None
        while True:
            state = self._wait_for_state(state)
            if state is None:
                return
            yield time.monotonic(), state, state.stamp_ns

    def _free_running(self):
        """(start, state, stamp) every period of the camera's own clock, of the newest state."""
        due = time.monotonic()
        while not self._stop.is_set():
            with self._posted:
                paused = self._state is None
            if paused:
                if self._wait_for_state(None) is None:
                    return
                due = time.monotonic()   # paused: the next exposure is when a state comes
            wait = due - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                return
            start = time.monotonic()
            # a camera more than a period behind drops the exposures it missed instead of bursting
            due = max(due + self.period_s, start)
            with self._posted:
                state = self._state
            if state is not None:
                yield start, state, self.now_ns()

    def _run(self) -> None:
        camera = None
        try:
            if self.thread_setup is not None:
                self.thread_setup()
            camera = self.make_camera()
            camera.open()
            if self._warm_up is not None:
                with self.model_lock:
                    camera.render_state(self._warm_up)
            self.ready.set()
            exposures = self._triggered() if self.trigger == "step" else self._free_running()
            for start, state, stamp_ns in exposures:
                with self.model_lock:
                    rgb, depth, masks = camera.render_state(state)
                frame = CameraFrame(rgb, depth, masks, stamp_ns, state)
                delay = 0.0 if self.schedule is None else self.schedule.delay_s(stamp_ns)
                if delay is None:
                    self.dropped += 1
                elif delay > 0:
                    self._later.submit(frame, time.monotonic() + delay)
                else:
                    self.deliver(frame)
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


class DelayedDelivery:
    """Delivers frames at given monotonic times, in time order, from a thread of its own (late frames)."""

    def __init__(self, deliver: Callable[[CameraFrame], None]) -> None:
        self.deliver = deliver
        self._queue: list = []
        self._order = itertools.count()   # ties keep submission order
        self._condition = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="camera-delivery", daemon=True)
        self._thread.start()

    def submit(self, frame: CameraFrame, at_s: float) -> None:
        with self._condition:
            heapq.heappush(self._queue, (at_s, next(self._order), frame))
            self._condition.notify()

    def stop(self) -> None:
        with self._condition:
            self._stopped = True
            self._condition.notify()
        self._thread.join(2.0)

    def _run(self) -> None:
        while True:
            with self._condition:
                while not self._stopped and (not self._queue or self._queue[0][0] > time.monotonic()):
                    self._condition.wait(None if not self._queue else max(0.0, self._queue[0][0] - time.monotonic()))
                if self._stopped:
                    return
                _, _, frame = heapq.heappop(self._queue)
            try:
                self.deliver(frame)
            except Exception as error:  # noqa: BLE001 — one frame's delivery must not end the late ones'
                LOG.error("late frame delivery: %s: %s", type(error).__name__, error)
