"""The robosuite stand-in: geometry, perturbations, the scripted expert and command checks (no ROS)."""

import numpy as np
import pytest

from groot_bridge.commands import check_twist_command, twist_limits
from groot_bridge.expert import ScriptedExpert
from groot_bridge.settings import SETTINGS, SETTINGS_BY_BACKEND, perturbation_for, perturbation_for_task
from groot_common.tasks import SETTING_NAMES, task_settings
from groot_bridge.sim import BASE_FRAME, Perturbation, SimTask
from groot_common.osc import action_to_twist, twist_to_action
from groot_common.transforms import apply_transform

TABLE_TOP_WORLD_Z = 0.8  # robosuite's table_offset for Lift/Stack
BASE_WORLD_Z = 0.912


@pytest.fixture(scope="module")
def stack():
    sim = SimTask("stack", seed=3)
    yield sim
    sim.close()


def back_project(sim, obs):
    k = sim.intrinsics_matrix()
    v, u = np.mgrid[0:obs.depth_m.shape[0], 0:obs.depth_m.shape[1]]
    d = obs.depth_m
    camera = np.stack([(u - k[0, 2]) * d / k[0, 0], (v - k[1, 2]) * d / k[1, 1], d], -1).reshape(-1, 3)
    return apply_transform(sim.camera_pose_base(), camera)


@pytest.mark.parametrize("perturbation", [Perturbation(), perturbation_for("camera-hard")],
                         ids=["canonical", "camera-hard"])
def test_back_projected_table_lands_at_its_true_height(stack, perturbation):
    stack.set_perturbation(perturbation)
    obs = stack.reset(seed=3)
    points = back_project(stack, obs)
    background = points[obs.masks.reshape(-1) == 0]
    near_table = background[np.abs(background[:, 2] - (TABLE_TOP_WORLD_Z - BASE_WORLD_Z)) < 0.03]
    assert abs(np.median(near_table[:, 2]) - (TABLE_TOP_WORLD_Z - BASE_WORLD_Z)) < 0.005
    stack.set_perturbation(Perturbation())


def test_masks_follow_the_annotation_convention(stack):
    obs = stack.reset(seed=3)
    assert set(np.unique(obs.masks)) == {0, 1, 2, 3}  # background, red cube, green cube, robot (last)
    points = back_project(stack, obs)
    for k in (1, 2):  # visible surface centroid within a cube's size of the true centre
        centroid = points[obs.masks.reshape(-1) == k].mean(0)
        assert np.linalg.norm(centroid - obs.object_poses[k - 1][:3, 3]) < 0.025


def test_camera_perturbation_moves_extrinsics_and_image(stack):
    canonical = stack.reset(seed=3)
    pose_before = stack.camera_pose_base()
    stack.set_perturbation(Perturbation(camera_yaw_deg=30.0, camera_pitch_deg=10.0))
    moved = stack.reset(seed=3)
    pose_after = stack.camera_pose_base()
    centre = stack.workspace_centre() - stack.base_pose_world()[:3, 3]
    # Rotation about the workspace centre keeps the camera's distance to it.
    assert np.isclose(np.linalg.norm(pose_before[:3, 3] - centre), np.linalg.norm(pose_after[:3, 3] - centre))
    angle = np.degrees(np.arccos(np.clip((np.trace(pose_before[:3, :3].T @ pose_after[:3, :3]) - 1) / 2, -1, 1)))
    assert 25 < angle < 40
    assert np.abs(moved.rgb.astype(int) - canonical.rgb.astype(int)).mean() > 10
    assert np.allclose(moved.object_poses, canonical.object_poses)  # same scene, other view
    stack.set_perturbation(Perturbation())


def test_background_changes_pixels_off_the_objects_but_not_the_masks(stack):
    canonical = stack.reset(seed=3)
    stack.set_perturbation(SETTINGS["background-hard"])
    shifted = stack.reset(seed=3)
    assert np.array_equal(shifted.masks, canonical.masks)
    background = canonical.masks == 0
    diff = np.abs(shifted.rgb.astype(int) - canonical.rgb.astype(int)).mean(-1)
    assert diff[background].mean() > 20
    stack.set_perturbation(Perturbation())


def test_object_variant_changes_mask_size_and_colour(stack):
    canonical = stack.reset(seed=3)
    stack.set_perturbation(Perturbation(object_scale=1.4, object_rgba=((0.1, 0.3, 0.9, 1.0),)))
    variant = stack.reset(seed=3)
    for k in (1, 2):
        assert (variant.masks == k).sum() > 1.5 * (canonical.masks == k).sum()
        colour = variant.rgb[variant.masks == k].mean(0)
        assert colour[2] > colour[0] + 30  # blue now, where the canonical cubes are red and green
    stack.set_perturbation(Perturbation())


def test_bad_perturbations_are_refused(stack):
    with pytest.raises(ValueError, match="object_scale and object_aspect"):
        stack.set_perturbation(Perturbation(object_scale=5.0))
    with pytest.raises(ValueError, match="background texture 'lava'"):
        stack.set_perturbation(Perturbation(table_texture="lava"))
    with pytest.raises(ValueError, match="setting 'underwater'"):
        perturbation_for("underwater")


def run_expert(sim, task, seed):
    """One scripted-expert episode: (final observation, expert)."""
    obs, expert = sim.reset(seed=seed), ScriptedExpert(task)
    for _ in range(sim.spec.horizon):
        obs = sim.step(expert.act(obs.ee_pose, obs.object_poses, obs.target_pose))
        if obs.success:
            break
    return obs, expert


@pytest.mark.parametrize("task", ["lift", "stack", "pick_place_can"])
def test_scripted_expert_solves_the_task(task):
    sim = SimTask(task, render=False)
    try:
        for seed in range(3):
            obs, expert = run_expert(sim, task, 100 + seed)
            assert obs.success, f"{task} seed {100 + seed}: failed in phase {expert.phase}"
    finally:
        sim.close()


def test_a_placed_can_is_masked_wherever_it_is_seen():
    """PickPlace's translucent target copies are hidden: the can at its target is labelled in every pixel it
    changes (they labelled the can seen through its copy as background)."""
    sim = SimTask("pick_place_can", seed=500)
    try:
        sim.reset(seed=500)
        joint = sim.model.get_joint_qpos_addr(sim.mujoco_object("Can").joints[0])[0]

        def can_at(position, tilt_deg=60.0):
            sim.sim.data.qpos[joint:joint + 3] = position
            half = np.radians(tilt_deg) / 2
            sim.sim.data.qpos[joint + 3:joint + 7] = [np.cos(half), np.sin(half), 0.0, 0.0]
            sim.sim.forward()
            return sim.observe()

        target = sim.env.target_bin_placements[sim.env.object_to_id["can"]]
        placed = can_at(target + np.array([0.02, 0.03, 0.04]))
        away = can_at(target + np.array([0.0, 0.0, -2.0]))           # under the floor: out of view
        changed = (np.abs(placed.depth_m - away.depth_m) > 0.005) & (placed.masks != 2)
        assert changed.sum() > 100
        assert np.array_equal(changed, placed.masks == 1)
    finally:
        sim.close()


def test_two_rendering_tasks_in_one_process_each_render_their_own_scene(stack):
    """robosuite renders into the current GL context: a second task (created, then closed) must not leave the
    first one rendering into a context that is not its own."""
    before = stack.reset(seed=21)
    other = SimTask("lift", seed=0)
    lift = other.reset(seed=0)
    again = stack.reset(seed=21)
    assert np.array_equal(again.rgb, before.rgb) and np.allclose(again.depth_m, before.depth_m)
    assert not np.array_equal(lift.rgb, before.rgb)
    other.close()
    after = stack.reset(seed=21)
    assert np.array_equal(after.rgb, before.rgb) and np.allclose(after.depth_m, before.depth_m)


def test_success_is_relative_to_the_start_height():
    sim = SimTask("lift", render=False, perturbation=Perturbation(object_scale=2.0))
    try:
        obs = sim.reset(seed=0)
        for _ in range(20):
            obs = sim.step(np.zeros(7))
        assert not obs.raw_success  # a taller object standing still is not "lifted"
    finally:
        sim.close()


def test_same_seed_gives_the_same_scene(stack):
    a = stack.reset(seed=11).object_poses
    b = stack.reset(seed=12).object_poses
    c = stack.reset(seed=11).object_poses
    assert np.allclose(a, c) and not np.allclose(a, b)


def test_twist_and_action_round_trip():
    action = np.array([0.5, -1.0, 0.2, 0.1, 0.0, -0.3, 1.0])
    linear, angular, gripper = action_to_twist(action)
    assert np.allclose(linear, [0.5, -1.0, 0.2]) and np.allclose(angular, [1.0, 0.0, -3.0])
    assert np.allclose(twist_to_action(linear, angular, gripper), action)


def test_bad_commands_are_rejected_or_clamped():
    max_linear, _ = twist_limits()
    ok = check_twist_command([0.1, 0, 0], [0, 0, 0], 1.0, BASE_FRAME, base_frame=BASE_FRAME)
    assert ok.action is not None and ok.reason == ""
    clamped = check_twist_command([1.5 * max_linear, 0, 0], [0, 0, 0], 1.0, BASE_FRAME, base_frame=BASE_FRAME)
    assert clamped.action[0] == 1.0 and "clamped" in clamped.reason
    for linear, gripper, frame, reason in [([np.nan, 0, 0], 0.0, BASE_FRAME, "non-finite"),
                                           ([np.inf, 0, 0], 0.0, BASE_FRAME, "non-finite"),
                                           ([50.0, 0, 0], 0.0, BASE_FRAME, "far out of range"),
                                           ([0.1, 0, 0], 7.0, BASE_FRAME, "far out of range"),
                                           ([0.1, 0, 0], 0.0, "camera_link", "frame_id 'camera_link'")]:
        check = check_twist_command(linear, [0, 0, 0], gripper, frame, base_frame=BASE_FRAME)
        assert check.action is None and reason in check.reason


def test_distractors_stand_on_the_table_clear_of_the_task_objects(stack):
    canonical = stack.reset(seed=3)
    stack.set_perturbation(Perturbation(distractors=3))
    shifted = stack.reset(seed=3)
    bodies = [stack.model.body_name2id(o.root_body) for o in stack.env.distractor_objects]
    on_table = [stack.sim.data.xpos[b] for b in bodies[:3]]
    parked = stack.sim.data.xpos[bodies[3]]
    assert all(abs(p[2] - TABLE_TOP_WORLD_Z) < 0.05 for p in on_table) and parked[0] > 5.0
    world_objects = [stack.sim.data.xpos[b][:2] for b in stack._object_bodies]
    assert all(np.linalg.norm(p[:2] - o) > 0.08 for p in on_table for o in world_objects)
    assert np.array_equal(shifted.masks, canonical.masks)  # distractors are background, objects unchanged
    assert np.abs(shifted.rgb.astype(int) - canonical.rgb.astype(int)).max(-1)[canonical.masks == 0].mean() > 1
    stack.set_perturbation(Perturbation())
    assert stack.sim.data.xpos[bodies[0]][0] > 5.0  # parked again


def test_action_noise_moves_the_arm_reproducibly_and_expert_still_succeeds():
    still = SimTask("lift", render=False)
    noisy = SimTask("lift", render=False, action_noise=0.2)
    try:
        def ee_after_zero_commands(sim, seed):
            obs = sim.reset(seed=seed)
            for _ in range(10):
                obs = sim.step(np.zeros(7))
            return obs.ee_pose[:3, 3]
        start = still.reset(seed=5).ee_pose[:3, 3]
        assert np.linalg.norm(ee_after_zero_commands(still, 5) - start) < 0.003    # holds still without noise
        moved = ee_after_zero_commands(noisy, 5)
        assert np.linalg.norm(moved - start) > 0.005                                # the executed motion is perturbed
        assert np.allclose(moved, ee_after_zero_commands(noisy, 5))                 # the same per episode seed
        assert not np.allclose(moved, ee_after_zero_commands(noisy, 6))
        obs, expert = run_expert(noisy, "lift", 100)   # the expert corrects the perturbations
        assert obs.success, f"lift under action noise 0.2: failed in phase {expert.phase}"
    finally:
        still.close()
        noisy.close()
    with pytest.raises(ValueError, match="action noise"):
        SimTask("lift", render=False, action_noise=1.5)


def test_the_stand_in_has_magnitudes_for_every_named_setting_in_table_order():
    assert tuple(SETTINGS) == SETTING_NAMES
    assert tuple(SETTINGS_BY_BACKEND["libero"]) + ("new-object",) == task_settings("libero_moka_pot")
    assert perturbation_for("background-hard", "libero").table_texture == "white_marble_floor"
    with pytest.raises(ValueError, match="simulator 'gazebo': expected one of robosuite, libero"):
        perturbation_for("canonical", "gazebo")
    assert perturbation_for_task("stack", "new-object") == SETTINGS["new-object"]
    assert perturbation_for_task("libero_mug_on_plate", "new-object").object_category == "white_porcelain_mug"
    with pytest.raises(ValueError, match="object_category 'yellow_moka_pot': a LIBERO object category"):
        SimTask("lift", render=False, perturbation=perturbation_for_task("libero_moka_pot", "new-object"))


def test_leaving_out_the_mask_render_changes_no_camera_image():
    """publish_sim_truth false skips the segmentation pass: the color and depth images stay identical, so
    evaluations that do not read /sim/masks are unchanged by it."""
    with_masks, without = SimTask("lift", seed=3), SimTask("lift", seed=3, render_masks=False)
    pairs = [(with_masks.reset(seed=3), without.reset(seed=3))]
    action = np.array([0.3, -0.2, -0.5, 0, 0, 0, -1.0])
    pairs += [(with_masks.step(action), without.step(action)) for _ in range(3)]
    for a, b in pairs:
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
    assert pairs[-1][0].masks.any() and not pairs[-1][1].masks.any()
    with_masks.close()
    without.close()


def test_every_perturbation_field_is_a_parameter_of_the_bridge():
    from dataclasses import fields
    from groot_bridge.nodes.sim_bridge_node import PARAMETER_TYPES, PERTURBATION_PARAMETERS
    assert set(PERTURBATION_PARAMETERS) == {f.name for f in fields(Perturbation)}
    assert set(PERTURBATION_PARAMETERS.values()) <= set(PARAMETER_TYPES)


def test_lookalikes_copy_the_task_objects_near_them_in_nearby_colours_and_sizes():
    import cv2
    setting = perturbation_for("lookalike-clutter")
    sim = SimTask("stack", seed=0, perturbation=setting)
    try:
        plain = SimTask("stack", render=False)
        assert plain.model._model.nbody + 6 == sim.model._model.nbody   # built only when asked for
        plain.close()
        obs = sim.reset(seed=5)
        m = sim.model
        objects = [sim.sim.data.xpos[b][:2] for b in sim._object_bodies]
        copies = sim.env.lookalike_objects
        assert len(copies) == 6 and sim.env.lookalike_sources == ["cubeA", "cubeB"] * 3
        for i, (copy, source) in enumerate(zip(copies, sim.env.lookalike_sources)):
            xyz = sim.sim.data.xpos[m.body_name2id(copy.root_body)]
            if i >= setting.lookalikes:
                assert xyz[0] > 5.0   # parked
                continue
            k = sim.spec.objects.index(source)
            distance = np.linalg.norm(xyz[:2] - objects[k])
            assert setting.lookalike_clearance_m - 1e-3 <= distance <= setting.lookalike_clearance_m + 0.08 + 1e-3
            assert abs(xyz[2] - TABLE_TOP_WORLD_Z) < 0.06
            visual = m.geom_name2id(copy.visual_geoms[0])
            original = m.geom_name2id(sim.mujoco_object(source).visual_geoms[0])
            factor = m.geom_size[visual][0] / m.geom_size[original][0]
            assert 0.8 - 1e-6 <= factor <= 1.2 + 1e-6
            lab = [cv2.cvtColor(np.asarray(c, np.float32).reshape(1, 1, 3), cv2.COLOR_RGB2LAB).reshape(3)
                   for c in (m.geom_rgba[visual][:3], sim._geom_colour(original))]
            assert abs(np.linalg.norm(lab[0] - lab[1]) - setting.lookalike_delta_e) < 0.1 * setting.lookalike_delta_e + 0.5
        assert set(np.unique(obs.masks)) <= {0, 1, 2, 3}   # the copies are background in the masks
        again = sim.reset(seed=5)
        assert np.array_equal(again.rgb, obs.rgb)   # the same episode seed, the same look-alikes
        with pytest.raises(ValueError, match="lookalikes: expected 0..6"):
            sim.set_perturbation(Perturbation(lookalikes=7))
    finally:
        sim.close()
    with pytest.raises(ValueError, match="lookalikes: expected 0..0"):
        SimTask("lift", render=False).set_perturbation(Perturbation(lookalikes=2))
    with pytest.raises(ValueError, match="setting 'lookalike-clutter': the pick_place_can stand-in has"):
        perturbation_for_task("pick_place_can", "lookalike-clutter")
