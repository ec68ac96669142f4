"""The stand-in's camera faults: depth noise and holes, dropped, late and delayed frames, a bumped camera."""

import threading
import time

import numpy as np
import pytest

from groot_bridge.camera_faults import EDGE_JUMP_M, CameraFaults, FrameSchedule, corrupt_depth
from groot_bridge.camera_thread import CameraThread
from groot_bridge.scene_camera import SceneState
from groot_bridge.sim import Perturbation, SimTask
from groot_common.transforms import invert_transform


def test_no_fault_changes_nothing():
    depth, rgb = np.full((8, 8), 1.2, np.float32), np.zeros((8, 8, 3), np.uint8)
    out = corrupt_depth(depth, rgb, CameraFaults(), np.random.default_rng(0))
    assert np.array_equal(out, depth) and out is not depth
    assert not CameraFaults().corrupts_depth and not CameraFaults().changes_delivery and CameraFaults().active() == {}


def test_depth_noise_grows_with_the_square_of_the_distance():
    depth = np.concatenate([np.full((200, 200), 1.0), np.full((200, 200), 2.0)], axis=1).astype(np.float32)
    rgb = np.full(depth.shape + (3,), 128, np.uint8)
    out = corrupt_depth(depth, rgb, CameraFaults(depth_noise=0.002), np.random.default_rng(1))
    near, far = (out - depth)[:, :200].std(), (out - depth)[:, 200:].std()
    assert near == pytest.approx(0.002, rel=0.05) and far == pytest.approx(0.008, rel=0.05)
    assert (out > 0).all()


def test_holes_fall_on_depth_edges_and_dark_or_saturated_pixels_only():
    depth = np.full((100, 100), 1.0, np.float32)
    depth[:, 50:] = 1.0 + 2 * EDGE_JUMP_M   # a step: columns 49 and 50 are the edge
    rgb = np.full((100, 100, 3), 128, np.uint8)
    rgb[:20, :20] = 5       # dark
    rgb[80:, :20] = 255     # a highlight
    out = corrupt_depth(depth, rgb, CameraFaults(depth_edge_holes=0.5, depth_dark_holes=1.0),
                        np.random.default_rng(2))
    holes = out == 0
    assert holes[:20, :20].all() and holes[80:, :20].all()
    edge = holes[20:80, 49:51]
    assert 0.35 < edge.mean() < 0.65
    elsewhere = holes.copy()
    elsewhere[:20, :20] = elsewhere[80:, :20] = False
    elsewhere[:, 49:51] = False
    assert not elsewhere.any()


@pytest.mark.parametrize("field,value", [("frame_drop", 1.5), ("depth_noise", -0.1), ("spike_delay_s", 20.0)])
def test_bad_magnitudes_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        CameraFaults(**{field: value})


def test_the_frame_schedule_drops_delays_and_spikes_reproducibly():
    faults = CameraFaults(frame_drop=0.2, frame_late=0.25, frame_late_s=0.06, spike_at_s=2.0, spike_duration_s=0.5,
                          spike_delay_s=0.3)
    period = 50_000_000

    def draws(seed):
        schedule = FrameSchedule(faults)
        schedule.start_episode(seed, 10**9)
        return [schedule.delay_s(10**9 + k * period) for k in range(2000)]

    delays = draws(3)
    assert delays == draws(3) and delays != draws(4)
    dropped = sum(d is None for d in delays) / len(delays)
    assert dropped == pytest.approx(0.2, abs=0.03)
    kept = [d for k, d in enumerate(delays) if d is not None and not 40 <= k < 50]
    assert np.mean([d == 0.06 for d in kept]) == pytest.approx(0.25, abs=0.04)
    assert all(d == 0.3 for d in delays[40:50] if d is not None)   # 2.0..2.5 s into the episode


class StepCamera:
    def open(self):
        pass

    def render_state(self, state):
        return np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32), None

    def close(self):
        pass


def test_the_camera_thread_delivers_late_frames_late_and_drops_dropped_ones():
    delivered = []
    faults = CameraFaults(frame_drop=0.3, frame_late=0.5, frame_late_s=0.15)
    schedule = FrameSchedule(faults)
    schedule.start_episode(0, time.monotonic_ns())
    thread = CameraThread(StepCamera, 20.0, lambda f: delivered.append((time.monotonic_ns(), f)),
                          time.monotonic_ns, threading.Lock(), trigger="step", schedule=schedule)
    thread.start()
    assert thread.ready.wait(5)
    for step in range(1, 41):
        thread.post(SceneState(np.zeros(1), np.zeros((0, 3)), np.zeros((0, 4)), stamp_ns=time.monotonic_ns(),
                               step=step))
        time.sleep(0.01)
    time.sleep(0.3)
    thread.stop()
    assert 0.1 < thread.dropped / 40 < 0.5
    assert len(delivered) + thread.dropped == 40
    waits = np.array([(at - f.stamp_ns) * 1e-9 for at, f in delivered])
    late = waits > 0.1
    assert 0.2 < late.mean() < 0.8 and (waits[late] < 0.3).all()   # 150 ms late, the rest at once


def test_a_bumped_camera_moves_while_the_published_calibration_stays():
    bump = Perturbation(camera_yaw_deg=15.0, camera_bump_shift=(0.004, -0.003, 0.002), camera_bump_yaw_deg=2.0,
                        camera_bump_pitch_deg=1.0)
    plain, bumped = SimTask("lift", render=False, perturbation=Perturbation(camera_yaw_deg=15.0)), \
        SimTask("lift", render=False, perturbation=bump)
    for sim in (plain, bumped):
        sim.reset(seed=1)
    assert np.allclose(plain.calibrated_camera_pose_base(), plain.camera_pose_base(), atol=1e-9)
    assert np.allclose(bumped.calibrated_camera_pose_base(), plain.camera_pose_base(), atol=1e-9)
    moved = invert_transform(bumped.calibrated_camera_pose_base()) @ bumped.camera_pose_base()
    angle = np.degrees(np.arccos(np.clip((np.trace(moved[:3, :3]) - 1) / 2, -1, 1)))
    assert angle == pytest.approx(np.hypot(2.0, 1.0), abs=0.05)
    shift = bumped.camera_pose_base()[:3, 3] - plain.camera_pose_base()[:3, 3]
    assert np.linalg.norm(shift) == pytest.approx(np.linalg.norm([0.004, 0.003, 0.002]), abs=1e-6)
    # looking down: the optical axis (z) turns toward the table (base -z)
    pitched = SimTask("lift", render=False, perturbation=Perturbation(camera_bump_pitch_deg=3.0))
    pitched.reset(seed=1)
    assert pitched.camera_pose_base()[2, 2] < pitched.calibrated_camera_pose_base()[2, 2]
    for sim in (plain, bumped, pitched):
        sim.close()
