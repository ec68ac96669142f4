"""VOS protocol contract and the weight-free tabletop tracker on scripted scenes (occlusion included)."""

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from groot_perception.annotation import iou
from groot_common.camera import CameraIntrinsics
from groot_perception.vos import VosNotPrimedError
from groot_perception.vos.oracle import OracleVos
from groot_perception.robot_model import Gripper
from groot_perception.vos.tabletop import TabletopVos

SIZE = 96
K = CameraIntrinsics(SIZE, SIZE, np.array([[100.0, 0, 47.5], [0, 100.0, 47.5], [0, 0, 1]]))
TABLE = (150, 150, 150)


def scene(cube_xy, occluder=None, with_robot=True):
    """A camera 1 m above a grey table; a red 12 px cube 4 cm high at ``cube_xy``; a white arm block 30 cm
    above the table; optionally an occluding gripper block over ``occluder`` (x0, y0, x1, y1), joined to the arm."""
    rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
    rgb[:] = TABLE
    rgb += np.random.default_rng(int(cube_xy[0] * 7 + cube_xy[1])).integers(0, 6, rgb.shape, dtype=np.uint8)
    depth = np.full((SIZE, SIZE), 1.0, np.float32)
    truth = np.zeros((SIZE, SIZE), np.uint8)
    x, y = cube_xy
    rgb[y:y + 12, x:x + 12] = (200, 30, 30)
    depth[y:y + 12, x:x + 12] = 0.96
    truth[y:y + 12, x:x + 12] = 1
    if with_robot:
        rgb[0:15, 30:60] = (235, 235, 235)
        depth[0:15, 30:60] = 0.7
        truth[0:15, 30:60] = 2
    if occluder is not None:   # the gripper, hanging from the arm block on a 4 px bar
        x0, y0, x1, y1 = occluder
        rgb[y0:y1, x0:x1] = (235, 235, 235)
        depth[y0:y1, x0:x1] = 0.85
        truth[y0:y1, x0:x1] = 2
        bar = slice(15, y0), slice((x0 + x1) // 2 - 2, (x0 + x1) // 2 + 2)
        rgb[bar], depth[bar], truth[bar] = (235, 235, 235), 0.75, 2
    return rgb, depth, truth


@pytest.mark.parametrize("backend", [TabletopVos(), OracleVos()], ids=["tabletop", "oracle"])
def test_step_before_reset_is_refused(backend):
    rgb, depth, _ = scene((40, 40))
    with pytest.raises(VosNotPrimedError, match="reset"):
        backend.step(rgb, depth, stamp_ns=1)


def test_reset_refuses_an_empty_mask_and_mismatched_sizes():
    rgb, depth, truth = scene((40, 40))
    with pytest.raises(ValueError, match="no object"):
        TabletopVos().reset(rgb, depth, np.zeros_like(truth), intrinsics=K)
    with pytest.raises(ValueError, match="expected one size"):
        TabletopVos().reset(rgb, depth[:50], truth, intrinsics=K)
    with pytest.raises(ValueError, match="needs the camera intrinsics"):
        TabletopVos().reset(rgb, depth, truth)


def test_tracks_a_moving_object_and_keeps_the_annotation_ids():
    vos = TabletopVos()
    rgb, depth, truth = scene((20, 50))
    vos.reset(rgb, depth, truth, intrinsics=K)
    for step in range(1, 40):
        rgb, depth, truth = scene((20 + step, 50 - step // 2))
        out = vos.step(rgb, depth)
        assert set(np.unique(out)) <= {0, 1, 2}
        assert iou(out == 1, truth == 1) > 0.9, step
        assert not np.any((out == 1) & (truth == 2)), step  # the arm is never taken for the object


def test_object_hidden_under_the_gripper_is_found_again_after_it_moved():
    vos = TabletopVos()
    rgb, depth, truth = scene((30, 50))
    vos.reset(rgb, depth, truth, intrinsics=K)
    for step in range(8):  # the gripper covers the cube fully while it is carried 24 px away
        rgb, depth, truth = scene((30 + 3 * step, 50), occluder=(25 + 3 * step, 45, 47 + 3 * step, 67))
        out = vos.step(rgb, depth)
        assert (truth == 1).sum() == 0 and (out == 1).sum() == 0  # hidden: nothing claimed
    found = []
    for step in range(5):
        rgb, depth, truth = scene((54, 50))
        found.append(iou(vos.step(rgb, depth) == 1, truth == 1))
    assert found[0] > 0.8 and min(found) > 0.8, found


def test_memory_stays_bounded_over_5000_frames():
    vos = TabletopVos()
    rgb, depth, truth = scene((30, 40))
    vos.reset(rgb, depth, truth, intrinsics=K)
    frames = [scene((30 + (i % 20), 40)) for i in range(20)]
    for i in range(200):
        vos.step(*frames[i % 20][:2])
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(5000):
        vos.step(*frames[i % 20][:2])
    growth = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(before, "filename"))
    tracemalloc.stop()
    assert growth < 1_000_000, f"{growth} bytes retained over 5000 frames"


def rimmed_scene(x):
    """``scene`` with the cube's 1 px rim dark brown (shaded edges, as a small can's at 224 px) and a brown block
    beside it, 2 cm high (4 cm lower than the cube's top): clutter of the rim's colour."""
    rgb, depth, truth = scene((x, 40))
    rim = truth == 1
    rim[41:51, x + 1:x + 11] = False
    rgb[rim] = (90, 55, 30)
    rgb[40:52, x + 12:x + 24] = (90, 55, 30)
    depth[40:52, x + 12:x + 24] = 0.98
    return rgb, depth, truth


@pytest.mark.parametrize("grow", [True, False], ids=["grown", "not-grown"])
def test_an_object_keeps_its_rim_of_clutter_colour_but_not_the_clutter(grow, monkeypatch):
    import groot_perception.vos.tabletop as tabletop
    if not grow:
        monkeypatch.setattr(tabletop, "GROW_PIXELS", 0)
        monkeypatch.setattr(tabletop, "FILL_HOLES", False)
    vos = TabletopVos()
    vos.reset(*rimmed_scene(30), intrinsics=K)
    rgb, depth, truth = rimmed_scene(32)
    out = vos.step(rgb, depth)
    assert not np.any(out[40:52, 44:56] == 1)                      # the block beside it is not taken
    if grow:
        assert iou(out == 1, truth == 1) > 0.95
    else:   # what the growth is for: the rim's colour votes for the clutter
        assert iou(out == 1, truth == 1) < 0.7


def labelled_scene(x):
    """``scene`` with the cube's top half white, the arm's colour (a can's silver rim or white label), 4 cm
    from the arm in the image."""
    rgb, depth, truth = scene((x, 60))
    rgb[60:66, x:x + 12] = (235, 235, 235)
    return rgb, depth, truth


def track_moving(make_scene, primed_on=None):
    """Prime the tracker on ``primed_on`` (default ``make_scene(30)``) and step it through the scene moved to
    x = 31, 32, 33: each frame's (output, truth)."""
    vos = TabletopVos()
    vos.reset(*(primed_on if primed_on is not None else make_scene(30)), intrinsics=K)
    for x in (31, 32, 33):
        rgb, depth, truth = make_scene(x)
        yield vos.step(rgb, depth), truth


@pytest.mark.parametrize("gated", [True, False], ids=["arm-gated", "arm-anywhere"])
def test_an_object_keeps_its_part_of_the_arms_colour_away_from_the_arm(gated, monkeypatch):
    import groot_perception.vos.tabletop as tabletop
    if not gated:   # (and without the own-colour rule, which would keep the white half too: tested below)
        monkeypatch.setattr(tabletop, "ROBOT_GATE_PX", SIZE)
        monkeypatch.setattr(tabletop, "OWN_COLOUR_RATIO", np.inf)
    for out, truth in track_moving(labelled_scene):
        if gated:
            assert np.array_equal(out == 2, truth == 2)   # the arm itself is still found
    if gated:
        assert iou(out == 1, truth == 1) > 0.95
    else:   # what the gate is for: far from the arm, the white half still votes for the arm
        assert iou(out == 1, truth == 1) < 0.7


def held_scene(x):
    """``labelled_scene`` with the gripper on the cube: its block joins the cube's white half from above (in the
    image), hanging from the arm — the arm's colour touching the object's own part of that colour."""
    rgb, depth, truth = scene((x, 60), occluder=(x, 48, x + 12, 60))
    rgb[60:66, x:x + 12] = (235, 235, 235)
    return rgb, depth, truth


@pytest.mark.parametrize("own_colour", [True, False], ids=["own-colour-inside", "arm-wins"])
def test_a_held_object_keeps_its_part_of_the_arms_colour_inside_its_extent(own_colour, monkeypatch):
    import groot_perception.vos.tabletop as tabletop
    if not own_colour:
        monkeypatch.setattr(tabletop, "OWN_COLOUR_RATIO", np.inf)
    for out, truth in track_moving(held_scene):
        assert np.array_equal(out[truth == 2], truth[truth == 2])   # the gripper and the arm stay the arm's
    if own_colour:
        assert iou(out == 1, truth == 1) > 0.95
    else:   # what the rule is for: joined to the gripper, the white half goes to the arm (its gate admits it)
        assert iou(out == 1, truth == 1) < 0.7


def distractor_scene(x, distractor=True, cube_colour=(200, 30, 30)):
    """``scene`` with a blue block beside the cube, as tall and 2 px away: a colour neither the cube, the arm nor
    the table has, and no clutter class to take it (nothing else stood on the table at reset)."""
    rgb, depth, truth = scene((x, 40))
    rgb[truth == 1] = cube_colour
    if distractor:
        rgb[40:52, x + 14:x + 26] = (40, 70, 165)
        depth[40:52, x + 14:x + 26] = 0.96
    return rgb, depth, truth


@pytest.mark.parametrize("colour_first", [True, False], ids=["colour-first", "prior-alone"])
def test_a_distractor_of_a_colour_no_class_knows_is_not_taken_for_the_object(colour_first, monkeypatch):
    import groot_perception.vos.tabletop as tabletop
    if not colour_first:
        monkeypatch.setattr(tabletop, "UNIFORM_COLOUR", 0.0)
    *_, (out, truth) = track_moving(distractor_scene, primed_on=distractor_scene(30, distractor=False))
    block = out[40:52, 47:59]
    if colour_first:
        assert not np.any(block == 1) and iou(out == 1, truth == 1) > 0.95
    else:   # what the rule is for: the arm's class is barred from the block far from the arm, and the cube's
        # position prior takes its side within the cube's reach
        assert np.mean(block == 1) > 0.2


def test_a_new_instance_of_another_colour_is_still_tracked_by_position():
    """Primed on a red cube, shown a blue one where it stood (a new instance, the annotation's colours): no colour
    evidence anywhere, so the position prior finds it."""
    blue_cube = lambda x: distractor_scene(x, distractor=False, cube_colour=(40, 70, 165))
    for out, truth in track_moving(blue_cube, primed_on=distractor_scene(30, distractor=False)):
        assert iou(out == 1, truth == 1) > 0.9


LOOKALIKE_RED = (185, 50, 60)   # CIELAB ΔE 20 from the cube's red: the lookalike-clutter setting's distance


def lookalike_scene(cube_xy, lookalike_xy, colour=LOOKALIKE_RED, height=0.04):
    """``scene`` with a look-alike block beside the cube: its size, and a nearby colour or another height."""
    rgb, depth, truth = scene(cube_xy)
    x, y = lookalike_xy
    rgb[y:y + 12, x:x + 12] = colour
    depth[y:y + 12, x:x + 12] = 1.0 - height
    return rgb, depth, truth


@pytest.mark.parametrize("colour, height, sure", [(LOOKALIKE_RED, 0.04, True), ((200, 30, 30), 0.07, True),
                                                  ((200, 30, 30), 0.04, False)],
                         ids=["nearby-colour", "taller", "identical"])
def test_a_new_scene_finds_the_object_not_the_look_alike_where_it_stood(colour, height, sure):
    """Primed on the annotation (the cube alone), a new scene puts a look-alike where the cube stood and the cube
    elsewhere: the search takes the candidate whose colours and height fit, and says when none fits better."""
    import groot_perception.vos.tabletop as tabletop
    vos = TabletopVos()
    vos.reset(*scene((30, 50)), intrinsics=K)
    vos.forget_positions()
    rgb, depth, truth = lookalike_scene((62, 62), (31, 50), colour, height)
    out = vos.step(rgb, depth)
    margin = vos.objects[0].search_margin
    if sure:
        assert iou(out == 1, truth == 1) > 0.9 and not np.any(out[50:62, 31:43] == 1)
        assert margin >= tabletop.AMBIGUOUS_MARGIN
    else:   # nothing tells them apart: whichever it took, it says it is not sure
        assert margin < tabletop.AMBIGUOUS_MARGIN


def test_a_tracked_object_does_not_take_a_look_alike_it_comes_close_to():
    """An identical block: the cube's colour and size, to a gap of two thirds of their size (the
    lookalike-clutter setting's nearest)."""
    vos = TabletopVos()
    vos.reset(*scene((20, 50)), intrinsics=K)
    for x in range(21, 37):
        rgb, depth, truth = lookalike_scene((x, 50), (56, 50), colour=(200, 30, 30))
        out = vos.step(rgb, depth)
        assert iou(out == 1, truth == 1) > 0.9 and not np.any(out[50:62, 56:68] == 1), x


def test_an_object_lost_behind_the_arm_is_not_found_again_in_a_look_alike_in_the_open():
    vos = TabletopVos()
    vos.reset(*scene((30, 50)), intrinsics=K)
    for step in range(6):   # the gripper covers the cube; a look-alike stands in the open
        rgb, depth, truth = lookalike_scene((30, 50), (62, 62))
        cover = (25, 45, 47, 67)
        rgb[45:67, 25:47], depth[45:67, 25:47], truth[45:67, 25:47] = (235, 235, 235), 0.85, 2
        rgb[15:45, 34:38], depth[15:45, 34:38], truth[15:45, 34:38] = (235, 235, 235), 0.75, 2
        out = vos.step(rgb, depth)
        assert not np.any(out == 1), step
    rgb, depth, truth = lookalike_scene((30, 50), (62, 62))   # the arm lifts: the cube is where it was
    assert iou(vos.step(rgb, depth) == 1, truth == 1) > 0.9


def test_oracle_returns_the_fed_mask_for_its_stamp():
    vos = OracleVos()
    rgb, depth, truth = scene((30, 40))
    vos.reset(rgb, depth, truth)
    vos.feed(42, truth)
    assert np.array_equal(vos.step(rgb, depth, stamp_ns=42), truth)
    with pytest.raises(LookupError, match="no simulator mask for stamp 43"):
        vos.step(rgb, depth, stamp_ns=43)


def test_oracle_keeps_a_mask_that_arrived_before_the_episode_reset():
    """The first frame's mask may arrive before that frame re-primes the VOS for a new episode."""
    vos = OracleVos()
    rgb, depth, truth = scene((30, 40))
    vos.feed(7, truth)
    assert vos.has_mask(7) and not vos.has_mask(8)
    vos.reset(rgb, depth, truth)
    assert np.array_equal(vos.step(rgb, depth, stamp_ns=7), truth)
    assert not vos.has_mask(7)


def test_a_moved_camera_keeps_the_table_and_the_objects():
    """Annotated from 1 m; the camera then comes 10 cm closer (and is rotated, for the plane algebra)."""
    from groot_common.transforms import make_transform, matrix_to_quaternion, rotation_about_axis
    rgb, depth, truth = scene((20, 50))
    moved, unmoved = TabletopVos(), TabletopVos()
    for vos in (moved, unmoved):
        vos.reset(rgb, depth, truth, intrinsics=K)
    moved.move_camera(make_transform([0.0, 0.0, 0.1], [0, 0, 0, 1]))   # new-frame point + (0, 0, 0.1) = old
    rgb, depth, truth = scene((20, 50))   # the cube where it stood: only the camera moved
    closer = depth - 0.1
    out_moved, out_unmoved = moved.step(rgb, closer), unmoved.step(rgb, closer)
    table = truth == 0
    assert iou(out_moved == 1, truth == 1) > 0.9 and np.mean(out_moved[table] != 0) < 0.05
    assert np.mean(out_unmoved[table] != 0) > 0.5   # not carried: the whole table stands above the old plane
    # A rotation too: table points expressed in the new frame lie on the carried plane.
    rotated = TabletopVos()
    rotated.reset(*scene((20, 50)), intrinsics=K)
    R = rotation_about_axis([1, 0, 0], np.deg2rad(20))
    T = make_transform([0.05, -0.02, 0.1], matrix_to_quaternion(R))
    old_points = np.array([[x, y, 1.0] for x in (-0.2, 0.0, 0.3) for y in (-0.1, 0.2)])
    normal_before, offset_before = rotated.normal.copy(), rotated.offset
    rotated.move_camera(T)
    new_points = (old_points - T[:3, 3]) @ T[:3, :3]      # Rᵀ (p_old − t), row-wise
    assert np.allclose(old_points @ normal_before + offset_before, 0, atol=2e-3)
    assert np.allclose(new_points @ rotated.normal + rotated.offset, 0, atol=2e-3)
    with pytest.raises(ValueError, match="4x4"):
        rotated.move_camera(np.eye(3))


# --- cutie: the learned backend, plumbing with a random checkpoint in the upstream format ------------------------

@pytest.fixture(scope="module")
def cutie_checkpoint(tmp_path_factory):
    from groot_perception.vos.cutie import save_random_checkpoint
    return save_random_checkpoint(tmp_path_factory.mktemp("cutie") / "cutie-small-mega.pth", "small")


def test_cutie_backend_follows_the_protocol(cutie_checkpoint, monkeypatch):
    import socket

    from groot_perception.vos.cutie import CutieVos

    def no_network(*args, **kwargs):
        raise AssertionError("the cutie backend tried to reach the network")
    monkeypatch.setattr(socket.socket, "connect", no_network)
    vos = CutieVos(cutie_checkpoint, model="small", device="cpu")
    rgb, depth, truth = scene((40, 40))
    with pytest.raises(VosNotPrimedError):
        vos.step(rgb, depth)
    vos.reset(rgb, depth, truth, intrinsics=K)
    for x in (42, 44):
        frame, frame_depth, _ = scene((x, 40))
        mask = vos.step(frame, frame_depth)
        assert mask.shape == truth.shape and mask.dtype == np.uint8
        assert set(np.unique(mask)) <= {0, 1, 2}          # the annotation's ids (random weights: any of them)
    with pytest.raises(ValueError, match="expected"):
        vos.step(rgb[:50], depth[:50])


def test_cutie_backend_refuses_a_missing_or_mismatched_checkpoint(cutie_checkpoint, tmp_path):
    from groot_perception.vos.cutie import CutieVos
    with pytest.raises(ValueError, match="not found"):
        CutieVos(tmp_path / "none.pth")
    with pytest.raises(ValueError, match="does not load into Cutie-base"):
        CutieVos(cutie_checkpoint, model="base")          # a small checkpoint is not a base one
    with pytest.raises(ValueError, match="expected one of"):
        CutieVos(cutie_checkpoint, model="large")


def pixel_point(u: float, v: float, z: float) -> np.ndarray:
    """The camera-frame point of pixel (u, v) at depth z (the scenes' intrinsics K)."""
    return np.array([(u - 47.5) * z / 100.0, (v - 47.5) * z / 100.0, z], np.float32)


CARRY_PATH = (0, 2, 6, 12, 20, 28, 36, 44, 50, 54)   # px right of (20, 50), frame by frame: soon ~7 cm a frame


def carried_scene(step: int):
    """The cube grasped at (20, 50), lifted 2 cm a frame for four frames and carried off to the right along
    CARRY_PATH, the hand turned over it (out of sight) in frames 3-6, while a look-alike of its colour stands in
    the open; the grip site on the cube's top face, the fingers closed on it."""
    x, z = 20 + CARRY_PATH[step], 0.96 - 0.02 * min(step, 4)
    rgb, depth, truth = lookalike_scene((20, 50), (30, 78), colour=(200, 30, 30))
    rgb[50:62, 20:32], depth[50:62, 20:32], truth[50:62, 20:32] = TABLE, 1.0, 0
    rgb[50:62, x:x + 12], depth[50:62, x:x + 12], truth[50:62, x:x + 12] = (200, 30, 30), z, 1
    if 3 <= step <= 6:
        hand = slice(45, 67), slice(x - 5, x + 17)
        rgb[hand], depth[hand], truth[hand] = (235, 235, 235), z - 0.1, 2
        bar = slice(15, 45), slice(x + 4, x + 8)
        rgb[bar], depth[bar], truth[bar] = (235, 235, 235), 0.75, 2
    return rgb, depth, truth, Gripper(pixel_point(x + 5.5, 55.5, z), 0.04)


@pytest.mark.parametrize("told", [True, False], ids=["gripper-told", "not-told"])
def test_a_carried_object_is_followed_with_the_gripper_out_of_sight_and_found_in_the_hand(told):
    """Told where the closed gripper is, the tracker follows the cube it carries, faster than the cube's own
    motion predicts and out of sight in the hand, and finds it there again, never in the look-alike; not told, it
    loses the cube once it reappears 30 px from where it went out of sight (the LIBERO pan's failure)."""
    vos = TabletopVos()
    rgb, depth, truth, gripper = carried_scene(0)
    vos.reset(rgb, depth, truth, intrinsics=K)
    ious, lookalike = [], []
    for step in range(len(CARRY_PATH)):
        rgb, depth, truth, gripper = carried_scene(step)
        out = vos.step(rgb, depth, gripper=gripper if told else None)
        if (truth == 1).any():
            ious.append(iou(out == 1, truth == 1))
        lookalike.append(bool(np.any(out[78:90, 30:42] == 1)))
    assert not any(lookalike)
    if told:
        assert min(ious) > 0.95 and vos.objects[0].carried, ious
    else:
        assert min(ious[-3:]) < 0.5, ious


def test_an_open_gripper_carries_nothing_and_a_closed_one_passing_by_does_not_drag_the_object():
    """The closed gripper sweeps past the standing cube (it does not move with it): the cube stays where it is."""
    vos = TabletopVos()
    rgb, depth, truth = scene((30, 50))
    vos.reset(rgb, depth, truth, intrinsics=K)
    for step in range(8):
        rgb, depth, truth = scene((30, 50))
        gripper = Gripper(pixel_point(36 + 4 * step, 56, 0.9), 0.0 if step % 2 else 0.08)
        out = vos.step(rgb, depth, gripper=gripper)
        assert iou(out == 1, truth == 1) > 0.9, step
        assert not vos.objects[0].carried, step


def large_object_scene(with_dark_clutter=True):
    """A 40 px (~40 cm) pan — a grey rim around a dark floor 1 cm over the table — and, standing apart, a dark box
    of the floor's colour (clutter at reset): beyond the motion gate (6 cm) of the pan's centre its floor explains
    no better as the pan than as clutter."""
    rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
    rgb[:] = TABLE
    depth = np.full((SIZE, SIZE), 1.0, np.float32)
    truth = np.zeros((SIZE, SIZE), np.uint8)
    rgb[20:60, 20:60], depth[20:60, 20:60], truth[20:60, 20:60] = (90, 90, 95), 0.97, 1    # the rim
    rgb[24:56, 24:56], depth[24:56, 24:56] = (30, 30, 32), 0.99                           # the floor
    if with_dark_clutter:
        rgb[70:80, 75:85], depth[70:80, 75:85] = (30, 30, 32), 0.95
    rgb[0:8, 30:60], depth[0:8, 30:60], truth[0:8, 30:60] = (235, 235, 235), 0.7, 3   # the arm, annotated last
    return rgb, depth, truth


@pytest.mark.parametrize("share", [1.3, 0.0], ids=["prior-over-its-extent", "gate-only"])
def test_a_large_object_keeps_its_far_side_and_a_small_one_standing_on_it_keeps_its_own(share, monkeypatch):
    """The position prior of an object larger than the motion gate spreads over its extent (PRIOR_EXTENT_SHARE),
    so a pan's floor away from its centre stays the pan's; a cube set on it stays the cube's (its own extent)."""
    import groot_perception.vos.tabletop as tabletop
    monkeypatch.setattr(tabletop, "PRIOR_EXTENT_SHARE", share)
    vos = TabletopVos()
    rgb, depth, truth = large_object_scene()
    rgb[8:16, 70:78], depth[8:16, 70:78], truth[8:16, 70:78] = (200, 30, 30), 0.96, 2   # the cube, apart
    vos.reset(rgb, depth, truth, intrinsics=K)
    pan_iou = []
    for step in range(11):   # the cube is carried onto the pan's floor
        rgb, depth, truth = large_object_scene()
        x, y = 70 - 3 * step, 8 + 3 * step
        rgb[y:y + 8, x:x + 8], depth[y:y + 8, x:x + 8], truth[y:y + 8, x:x + 8] = (200, 30, 30), 0.96, 2
        out = vos.step(rgb, depth)
        pan_iou.append(iou(out == 1, truth == 1))
        assert iou(out == 2, truth == 2) > 0.9, step
    if share:
        assert min(pan_iou) > 0.9, pan_iou
    else:
        assert min(pan_iou) < 0.5, pan_iou

