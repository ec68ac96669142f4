"""The LIBERO stand-in in its own venv (robosuite 1.4, numpy 2): scene, masks, init states, success, bad input.

Run by ``make test`` with the LIBERO venv's pytest (``.venv-libero/bin/python -m pytest src/groot_bridge/test_libero``).
"""

import numpy as np
import pytest

from groot_bridge.expert import ScriptedExpert
from groot_bridge.libero_sim import BENCHMARK_INIT_STATES, LiberoTask
from groot_bridge.sim import Perturbation
from groot_bridge.simulators import make_sim_task
from groot_bridge.settings import perturbation_for, perturbation_for_task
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
    moka.set_perturbation(perturbation_for(setting, "libero"))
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


@pytest.fixture(scope="module")
def moka_hard():
    sim = make_sim_task("libero_moka_pot", seed=0, width=128, height=128,
                        perturbation=perturbation_for("background-hard", "libero"))
    yield sim
    sim.close()


def distractor_positions(sim):
    return np.array([sim.sim.data.xpos[sim.model.body_name2id(obj.root_body)] for obj in sim.env.distractor_objects])


def test_background_hard_retextures_and_stands_libero_objects_beside_the_task(moka, moka_hard):
    hard = moka_hard.reset(seed=EVAL_SEED_BASE + 3)
    canonical = moka.reset(seed=EVAL_SEED_BASE + 3)
    # the init state lands on the same joints with three more bodies in the scene
    np.testing.assert_allclose(hard.object_poses[:, :3, 3], canonical.object_poses[:, :3, 3], atol=0.005)
    assert np.abs(hard.rgb.astype(int) - canonical.rgb.astype(int)).mean() > 10   # table, floor, walls, light
    positions = distractor_positions(moka_hard)
    assert len(positions) == 3
    table_z = moka_hard.workspace_centre()[2]
    assert np.all(positions[:, 2] > table_z - 0.01), positions   # standing on the table, not fallen off
    scene = [moka_hard.sim.data.xpos[b] for b in moka_hard.env.obj_body_id.values()]   # world frame, as positions
    for i, p in enumerate(positions):
        for q in scene + [r for j, r in enumerate(positions) if j != i]:
            assert np.linalg.norm(p[:2] - q[:2]) > 0.1, (p, q)
    labels = moka_hard.geom_labels()
    for obj in moka_hard.env.distractor_objects:   # not task objects, not the robot
        root = moka_hard.model.body_name2id(obj.root_body)
        assert not labels[moka_hard.model._model.body_rootid[moka_hard.model._model.geom_bodyid] == root].any()
    for k in (1, 2, 3):
        assert (hard.masks == k).sum() > 0.8 * (canonical.masks == k).sum()
    moka_hard.reset(seed=EVAL_SEED_BASE + 3)
    np.testing.assert_allclose(distractor_positions(moka_hard), positions, atol=1e-9)   # per episode seed
    moka_hard.reset(seed=EVAL_SEED_BASE + 4)
    assert np.abs(distractor_positions(moka_hard)[:, :2] - positions[:, :2]).max() > 0.02


def test_libero_scene_changes_that_need_a_rebuild_are_refused(moka_hard):
    with pytest.raises(ValueError, match="textures are compiled into a LIBERO scene"):
        moka_hard.set_perturbation(perturbation_for("background-hard", "libero", table_texture="gray_plaster"))
    with pytest.raises(ValueError, match=r"distractors: expected 0..3, got 4"):
        moka_hard.set_perturbation(perturbation_for("background-hard", "libero", distractors=4))
    moka_hard.set_perturbation(perturbation_for("background-hard", "libero", distractors=1, light_scale=1.0))
    moka_hard.reset(seed=1)
    assert np.all(distractor_positions(moka_hard)[1:, 0] > 9)   # the other two parked beyond the walls
    moka_hard.set_perturbation(perturbation_for("background-hard", "libero"))


def test_new_object_builds_the_first_object_from_another_libero_asset_of_its_kind(moka):
    canonical = moka.reset(seed=EVAL_SEED_BASE + 2)
    sim = make_sim_task("libero_moka_pot", width=128, height=128,
                        perturbation=perturbation_for_task("libero_moka_pot", "new-object"))
    try:
        obs = sim.reset(seed=EVAL_SEED_BASE + 2)
        np.testing.assert_allclose(obs.object_poses[:, :3, 3], canonical.object_poses[:, :3, 3], atol=0.01)

        def blue_deficit(o):   # the yellow moka pot where the silver one stood
            pixels = o.rgb[o.masks == 1].astype(float)
            return pixels[:, :2].mean() - pixels[:, 2].mean()
        assert blue_deficit(obs) > 40 > 15 > blue_deficit(canonical)
        expert = ScriptedExpert("libero_moka_pot")   # by LIBERO's predicate, on the new pot
        while not obs.success and obs.step < 250:
            obs = sim.step(expert.act(obs.ee_pose, obs.object_poses, obs.target_pose))
        assert obs.success
        with pytest.raises(ValueError, match="object_category None: the scene was built with 'yellow_moka_pot'"):
            sim.set_perturbation(Perturbation())
    finally:
        sim.close()


def test_bad_input_names_what_was_expected(moka):
    with pytest.raises(ValueError, match=r"init state 100: .* ships 100 \(expected 0..99"):
        moka.reset(init_state=100)
    with pytest.raises(ValueError, match=r"distractors: expected 0..0, got 2"):
        moka.set_perturbation(Perturbation(distractors=2))
    with pytest.raises(ValueError, match=r"perturbation \['object_scale'\]: the LIBERO stand-in does not resize"):
        moka.set_perturbation(Perturbation(object_scale=1.2))
    with pytest.raises(ValueError, match=r"background textures \['nope'\]: expected LIBERO textures \(.*white_wall"):
        LiberoTask("libero_moka_pot", perturbation=Perturbation(table_texture="nope"))
    with pytest.raises(ValueError, match="setting 'new-object': the libero stand-in has canonical"):
        perturbation_for("new-object", "libero")
    with pytest.raises(ValueError, match="setting 'new-object': the libero_frying_pan stand-in has canonical"):
        perturbation_for_task("libero_frying_pan", "new-object")   # LIBERO has one frying pan
    with pytest.raises(ValueError, match=r"object_category 'teapot': expected a LIBERO object category \(.*moka_pot"):
        LiberoTask("libero_moka_pot", perturbation=Perturbation(object_category="teapot"))
    with pytest.raises(ValueError, match="hand_board"):
        LiberoTask("libero_moka_pot", hand_board=object())
    with pytest.raises(ValueError, match="task 'moka': expected one of"):
        make_sim_task("moka")
    moka.reset(seed=0)   # still usable


def test_background_easy_recolours_the_table_and_the_backdrop(moka):
    canonical = moka.reset(seed=5)
    moka.set_perturbation(perturbation_for("background-easy", "libero"))
    try:
        easy = moka.reset(seed=5)
    finally:
        moka.set_perturbation(Perturbation())
    background = (easy.masks == 0) & (canonical.masks == 0)
    shift = np.abs(easy.rgb.astype(int) - canonical.rgb.astype(int))[background].mean(axis=0)
    assert shift.max() > 20, shift
    np.testing.assert_array_equal(easy.masks, canonical.masks)   # nothing moved
