"""The stand-in's camera against robosuite's own renderer, and the realtime camera thread."""

import threading
import time

import numpy as np
import pytest

from groot_bridge.camera_thread import CameraThread
from groot_bridge.scene_camera import SceneState
from groot_bridge.sim import Perturbation, SimTask, _with_distractors


def robosuite_reference(task: SimTask):
    """A robosuite environment of the same scene (the same seed draws the same object sizes) rendering with
    robosuite's own camera sensors (instance segmentation included), with the stand-in's render options (no
    shadows, reflections, skybox, MSAA)."""
    import mujoco
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config
    from robosuite.environments.base import REGISTERED_ENVS
    cls = _with_distractors(REGISTERED_ENVS[task.spec.env_name])
    env = cls(robots="Panda", controller_configs=load_composite_controller_config(robot="Panda"),
              has_renderer=False, has_offscreen_renderer=True, use_camera_obs=True, camera_names=[task.camera],
              camera_heights=task.height, camera_widths=task.width, camera_depths=True,
              camera_segmentations="instance", control_freq=20, hard_reset=False, horizon=1000, seed=task.seed)
    env.reset()
    context = env.sim._render_context_offscreen
    env.sim.model.vis.quality.offsamples = 0
    context.con.free()
    context._set_mujoco_context_and_buffers()
    for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
        context.scn.flags[flag] = 0
    return env


@pytest.mark.parametrize("task_name", ["lift", "stack"])
def test_the_camera_renders_what_robosuites_own_camera_renders(task_name):
    """Same state, same camera: color identical, depth identical (robosuite's linearisation), and the instance
    masks equal robosuite's instance segmentation mapped to the annotation convention."""
    from robosuite.utils.camera_utils import get_real_depth_map
    task = SimTask(task_name, seed=4, render_masks=True)
    reference = robosuite_reference(task)
    try:
        observation = task.reset(seed=4)
        action = np.array([0.4, -0.2, -0.6, 0, 0, 0, 1.0])
        for _ in range(4):
            observation = task.step(action)
        # put the reference scene in the state the stand-in rendered: its own render reads the live data
        state = task.scene_state()
        reference.sim.data.qpos[:] = state.qpos
        reference.sim.forward()
        rgb, depth, labels = task.make_camera(masks=True).render(reference.sim.data._data)
        reference.sim._render_context_offscreen.gl_ctx.make_current()   # robosuite renders in the current context
        raw = reference._get_observations(force_update=True)
        assert np.array_equal(rgb, raw[f"{task.camera}_image"])
        assert np.array_equal(depth, get_real_depth_map(reference.sim, raw[f"{task.camera}_depth"])[..., 0]
                              .astype(np.float32))
        instances = list(reference.model.instances_to_ids)
        seg = raw[f"{task.camera}_segmentation_instance"][..., 0]
        expected = np.zeros_like(labels)
        for k, name in enumerate(task.spec.objects, start=1):
            expected[seg == instances.index(name) + 1] = k
        robot = [instances.index(n) + 1 for n in ("Panda0", "PandaGripper0_right", "RethinkMount0") if n in instances]
        expected[np.isin(seg, robot)] = len(task.spec.objects) + 1
        assert np.array_equal(labels, expected)
        assert all((labels == k).any() for k in range(1, len(task.spec.objects) + 2))   # every object in view
        assert observation.rgb.shape == rgb.shape
    finally:
        reference.close()
        task.close()


def test_a_copied_state_renders_as_the_live_one():
    """What the realtime camera thread renders (a SceneState through a private MjData) is the live scene."""
    task = SimTask("stack", seed=2, perturbation=Perturbation(camera_yaw_deg=20.0, distractors=2))
    task.reset(seed=2)
    for _ in range(3):
        task.step(np.array([0.3, 0.3, -0.4, 0, 0, 0, -1.0]))
    task.sim.forward()   # the live kinematics of the current qpos (a step leaves them one substep behind)
    camera = task.make_camera()
    live = camera.render(task.sim.data._data)
    copied = camera.render_state(task.scene_state())
    for a, b in zip(live, copied):
        assert np.array_equal(a, b)
    task.close()


def test_a_camera_renders_only_in_the_thread_that_opened_it():
    task = SimTask("lift", render_masks=False)
    task.reset(seed=0)
    errors = []
    thread = threading.Thread(target=lambda: errors.append(
        pytest.raises(RuntimeError, task.camera_sensor.render, task.sim.data._data)))
    thread.start()
    thread.join()
    assert errors and "one thread" in str(errors[0].value)
    task.close()


class FakeCamera:
    """Renders nothing but the step of the state (fast, deterministic); raises when told to."""

    def __init__(self, fail_at=None):
        self.fail_at, self.closed, self.opened_in = fail_at, False, None

    def open(self):
        self.opened_in = threading.get_ident()

    def render_state(self, state):
        if self.fail_at is not None and state.step >= self.fail_at:
            raise ValueError("render failed")
        return np.full((2, 2, 3), state.step, np.uint8), np.zeros((2, 2), np.float32), None

    def close(self):
        self.closed = True


def state(step):
    return SceneState(np.zeros(1), np.zeros((0, 3)), np.zeros((0, 4)), stamp_ns=step, step=step)


def test_a_triggered_camera_exposes_each_state_once_stamped_with_it():
    camera, frames = FakeCamera(), []
    thread = CameraThread(lambda: camera, 20.0, frames.append, time.monotonic_ns, threading.Lock(), trigger="step")
    thread.start()
    assert thread.ready.wait(5)
    for step in range(1, 8):
        thread.post(state(step))
        time.sleep(0.03)
    time.sleep(0.1)   # no new state: no new frame
    thread.stop()
    assert [f.state.step for f in frames] == list(range(1, 8))
    assert [f.stamp_ns for f in frames] == list(range(1, 8))   # the state's stamp, not the render time


def test_a_free_running_camera_exposes_the_newest_state_at_its_rate_and_stops():
    camera, frames = FakeCamera(), []
    thread = CameraThread(lambda: camera, 50.0, frames.append, time.monotonic_ns, threading.Lock(), trigger="free")
    thread.start()
    assert thread.ready.wait(5)
    time.sleep(0.1)
    assert not frames   # nothing to show before the first state
    for step in range(1, 6):
        thread.post(state(step))
        time.sleep(0.06)
    thread.pause()
    time.sleep(0.05)
    count = len(frames)
    time.sleep(0.1)
    assert len(frames) == count   # paused: no frames until the next state
    thread.stop()
    assert not thread.alive and camera.closed and camera.opened_in != threading.get_ident()
    steps = [f.state.step for f in frames]
    assert steps == sorted(steps) and set(steps) == {1, 2, 3, 4, 5}   # the newest state each time, in order
    stamps = [f.stamp_ns for f in frames]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert 8 <= len(frames) <= 20   # ~50 Hz over ~0.3 s, on a loaded machine fewer
    assert thread.fault is None and thread.timing.steps == len(frames)


def test_a_render_failure_stops_the_frames_and_is_kept():
    camera, frames = FakeCamera(fail_at=3), []
    thread = CameraThread(lambda: camera, 50.0, frames.append, time.monotonic_ns, threading.Lock())
    thread.start()
    for step in range(1, 5):
        thread.post(state(step))
        time.sleep(0.05)
    time.sleep(0.1)
    assert not thread.alive and isinstance(thread.fault, ValueError) and camera.closed
    assert all(f.state.step < 3 for f in frames)


def test_a_camera_rate_outside_its_range_is_refused():
    with pytest.raises(ValueError, match="camera rate 500"):
        CameraThread(FakeCamera, 500.0, print, time.monotonic_ns, threading.Lock())
    with pytest.raises(ValueError, match="camera trigger 'hardware'"):
        CameraThread(FakeCamera, 20.0, print, time.monotonic_ns, threading.Lock(), trigger="hardware")
