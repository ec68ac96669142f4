"""The LIBERO stand-in in its own venv (robosuite 1.4, numpy 2): scene, masks, init states, success, bad input.

Run by ``make test`` with the LIBERO venv's pytest (``.venv-libero/bin/python -m pytest src/groot_bridge/test_libero``).
"""

import numpy as np
import pytest

from groot_bridge.expert import ScriptedExpert
from groot_bridge.libero_sim import BENCHMARK_INIT_STATES, LiberoTask
from groot_bridge.sim import Perturbation
from groot_bridge.simulators import make_sim_task
from groot_bridge.settings import perturbation_for
from groot_common.tasks import EVAL_SEED_BASE


@pytest.fixture(scope="module")
def moka():
    sim = make_sim_task("libero_moka_pot", seed=0, width=128, height=128)
    yield sim
    sim.close()


def test_this_venv_is_the_one_libero_needs():
    import robosuite
    assert int(np.__version__.split(".")[0]) >= 2 and robosuite.__version__ == "1.4.0"


def test_seeds_take_demonstration_and_benchmark_init_states_apart(moka):
    assert isinstance(moka, LiberoTask)
    demo = {moka.init_state_index(s) for s in range(50)}
    evaluation = {moka.init_state_index(EVAL_SEED_BASE + 1000 * k + i) for k in range(3) for i in range(50)}
    assert evaluation == set(range(BENCHMARK_INIT_STATES)) and demo == set(range(BENCHMARK_INIT_STATES, 100))
    a = moka.reset(seed=EVAL_SEED_BASE + 7)
    assert moka.init_state == 7
    b = moka.reset(seed=EVAL_SEED_BASE + 7)
    np.testing.assert_array_equal(a.rgb, b.rgb)   # an init state is one start, whatever ran before
    np.testing.assert_allclose(a.object_poses, b.object_poses)


def pixels_to_base(obs, sim, label):
    """Base-frame points of the pixels labelled ``label`` (depth back-projected through the published camera)."""
    K = sim.intrinsics_matrix()
    v, u = np.nonzero(obs.masks == label)
    z = obs.depth_m[v, u]
    camera = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z, np.ones_like(z)])
    return (sim.calibrated_camera_pose_base() @ camera)[:3].T


@pytest.mark.parametrize("setting", ["canonical", "camera-easy"])
def test_masks_depth_and_extrinsics_place_each_object_where_it_is(moka, setting):
    moka.set_perturbation(perturbation_for(setting))
    try:
        obs = moka.reset(seed=3)
        assert obs.rgb.shape == (128, 128, 3) and obs.depth_m.dtype == np.float32
        # the pot's body frame is at its centre; the stove's is 15 cm off its burner, which the cook region marks
        centres = (obs.object_poses[0][:3, 3], obs.target_pose[:3, 3])
        for k, (name, centre) in enumerate(zip(moka.spec.objects, centres), start=1):
            points = pixels_to_base(obs, moka, k)
            assert len(points) > 30, (name, len(points))
            assert np.linalg.norm(np.median(points, axis=0)[:2] - centre[:2]) < 0.08, (setting, name)
        robot = len(moka.spec.objects) + 1
        assert (obs.masks == robot).sum() > 100 and obs.masks.max() == robot
    finally:
        moka.set_perturbation(Perturbation())


@pytest.mark.parametrize("task", ["libero_moka_pot", "libero_frying_pan", "libero_mug_on_plate"])
def test_the_scripted_expert_solves_each_task_by_libero_s_own_predicate(task):
    sim = make_sim_task(task, render=False)
    try:
        for seed in (11, EVAL_SEED_BASE + 37):   # init states 61 and 37 (the pan beside the pot's handle)
            obs, expert = sim.reset(seed=seed), ScriptedExpert(task)
            assert not obs.raw_success
            while not obs.success and obs.step < 250:
                obs = sim.step(expert.act(obs.ee_pose, obs.object_poses, obs.target_pose))
            assert obs.success, (task, seed, obs.step, expert.phase)
            assert sim.env._check_success()
    finally:
        sim.close()


def test_bad_input_names_what_was_expected(moka):
    with pytest.raises(ValueError, match=r"init state 100: .* ships 100 \(expected 0..99"):
        moka.reset(init_state=100)
    with pytest.raises(ValueError, match="distractors"):
        moka.set_perturbation(Perturbation(distractors=2))
    with pytest.raises(ValueError, match=r"perturbation \['table_rgba', 'light_scale'\]: the LIBERO stand-in moves"):
        moka.set_perturbation(perturbation_for("background-easy", light_scale=0.5, floor_rgba=None, wall_rgba=None))
    with pytest.raises(ValueError, match="hand_board"):
        LiberoTask("libero_moka_pot", hand_board=object())
    with pytest.raises(ValueError, match="task 'moka': expected one of"):
        make_sim_task("moka")
    moka.reset(seed=0)   # still usable
