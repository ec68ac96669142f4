"""Segmentation correspondence: new object instances found from the training annotation, in the stand-in's
scenes, through the core, groot_correspond and vos_node's ~/correspond; ambiguity reported; bad input refused."""

import subprocess
from pathlib import Path

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from groot_common import topics
from groot_perception.annotation import iou, load_annotation, write_annotation
from groot_common.camera import CameraIntrinsics
from groot_perception.matchers import make_matcher
from groot_perception.correspondence import (Correspondence, GeometryMatcher, Segment, preview_image,
                                             write_correspondence)
from groot_common.messages import array_to_image, intrinsics_to_camera_info, stamp_to_ns
from groot_common.runtime import resolve_executable
from groot_common.testing import spin_until

REPO = Path(__file__).resolve().parents[1]
NAMES = ["red cube", "green cube", "robot"]


SCENES = """
import sys, numpy as np
from groot_bridge.settings import CAMERA_HARD_YAW_DEG, perturbation_for
from groot_bridge.sim import SimTask
task = SimTask("stack", distractor_set="mixed")
reference = task.reset(seed=11)
out = {"ref_rgb": reference.rgb, "ref_depth": reference.depth_m, "ref_masks": reference.masks,
       "k": task.intrinsics_matrix(), "ref_T": task.camera_pose_base()}
for name, camera in (("canonical", {}), ("camera-hard", dict(camera_yaw_deg=CAMERA_HARD_YAW_DEG, camera_pitch_deg=10.0))):
    task.set_perturbation(perturbation_for("new-object", distractors=3, **camera))
    o = task.reset(seed=21)
    out.update({f"{name}_rgb": o.rgb, f"{name}_depth": o.depth_m, f"{name}_masks": o.masks,
                f"{name}_T": task.camera_pose_base()})
task.set_perturbation(perturbation_for("new-object"))
o = task.reset(seed=509)   # the smaller box behind the larger one, its foot out of sight
out.update({"behind_rgb": o.rgb, "behind_depth": o.depth_m, "behind_masks": o.masks, "behind_T": task.camera_pose_base()})
np.savez(sys.argv[1], **out)
"""


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """A canonical stack frame annotated with the simulator's masks (the reference) and two new-object scenes:
    groot_eval's new-object instances among cylinder and ball distractors, seen from the canonical camera and
    from camera-hard; and a third, ``behind``, with one new instance standing behind the other. Rendered in a child process: a second MuJoCo GL context alive in a test worker breaks the
    renders of the other sim tests there."""
    import sys
    from types import SimpleNamespace
    path = tmp_path_factory.mktemp("scenes") / "scenes.npz"
    made = subprocess.run([sys.executable, "-c", SCENES, str(path)], capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr[-3000:]
    data = np.load(path)
    intrinsics = CameraIntrinsics(data["ref_rgb"].shape[1], data["ref_rgb"].shape[0], data["k"])
    folder = write_annotation(tmp_path_factory.mktemp("ref") / "annotation", data["ref_rgb"], data["ref_masks"],
                              NAMES, depth_mm=np.round(data["ref_depth"] * 1000).astype(np.uint16),
                              intrinsics_k=intrinsics.k, extra={"T_base_camera": data["ref_T"].reshape(-1).tolist()})
    new = {name: (SimpleNamespace(rgb=data[f"{name}_rgb"], depth_m=data[f"{name}_depth"], masks=data[f"{name}_masks"]),
                  data[f"{name}_T"]) for name in ("canonical", "camera-hard", "behind")}
    return folder, intrinsics, new


@pytest.mark.parametrize("camera", ["canonical", "camera-hard"])
def test_new_instances_are_found_among_distractors(scenes, camera):
    folder, intrinsics, new = scenes
    observation, extrinsics = new[camera]
    result = Correspondence.from_annotation(load_annotation(folder)).find(
        observation.rgb, observation.depth_m, intrinsics, T_base_camera=extrinsics)
    assert len(result.proposals) >= 5, result.describe()          # two task objects and three distractors
    for object_id in (1, 2):
        assert iou(result.labels == object_id, observation.masks == object_id) >= 0.9, result.describe()
    assert not result.ambiguous
    assert result.robot_id == 3 and (result.labels == 3).any()   # the gripper, never a proposal
    assert result.timings_ms["total"] < 5000



@pytest.mark.parametrize("camera", ["canonical", "camera-hard"])
def test_an_episode_of_new_instances_is_primed_by_shape_and_one_of_known_colours_by_colour(scenes, camera):
    """vos_node's first frame (groot_perception.vos.priming): the recoloured, resized cubes match none of the
    annotation's colours, so the correspondence model primes the tracker; the annotation's own cubes, wherever
    the tracker thinks they stand, are found by colour and the correspondence model is not used."""
    from groot_common.messages import depth_to_metres
    from groot_perception.vos.priming import first_frame
    from groot_perception.vos.tabletop import tabletop_from_annotation
    folder, intrinsics, new = scenes
    annotation = load_annotation(folder)
    correspondence = Correspondence.from_annotation(annotation)
    observation, extrinsics = new[camera]
    colour_only = first_frame(tabletop_from_annotation(annotation, extrinsics), None, observation.rgb,
                              observation.depth_m, intrinsics, T_base_camera=extrinsics)
    assert colour_only.new_instances == [1, 2] and colour_only.primed_by == "annotation"
    primed = first_frame(tabletop_from_annotation(annotation, extrinsics), lambda: correspondence, observation.rgb,
                         observation.depth_m, intrinsics, T_base_camera=extrinsics)
    assert primed.primed_by == "correspondence" and primed.new_instances == [1, 2]
    for object_id in (1, 2):
        assert iou(primed.mask == object_id, observation.masks == object_id) >= 0.9, primed.correspondence.describe()
        assert iou(primed.vos.step(observation.rgb, observation.depth_m) == object_id,
                   observation.masks == object_id) >= 0.9   # and it tracks them from there
    known = first_frame(tabletop_from_annotation(annotation, annotation.T_base_camera), lambda: correspondence,
                        annotation.frame, depth_to_metres(annotation.depth_mm, "16UC1"), intrinsics)
    assert known.primed_by == "annotation" and known.new_instances == []
    for object_id in (1, 2):
        assert iou(known.mask == object_id, annotation.labels == object_id) >= 0.9

@pytest.mark.parametrize("hidden_foot", [True, False], ids=["hidden-foot-stands", "floating-is-robot"])
def test_a_box_behind_another_its_foot_out_of_sight_is_a_candidate_not_the_robot(scenes, hidden_foot, monkeypatch):
    """What floats over the table is the robot — unless something standing in front of it hides its foot: without
    that rule the box behind is no candidate at all and neither cube is found."""
    import groot_perception.correspondence as correspondence
    if not hidden_foot:
        monkeypatch.setattr(correspondence, "HIDDEN_SHARE", 1.0)
    folder, intrinsics, new = scenes
    observation, extrinsics = new["behind"]
    result = Correspondence.from_annotation(load_annotation(folder)).find(
        observation.rgb, observation.depth_m, intrinsics, T_base_camera=extrinsics)
    found = [iou(result.labels == object_id, observation.masks == object_id) >= 0.9 for object_id in (1, 2)]
    assert all(found) if hidden_foot else not any(found), result.describe()
    if hidden_foot:
        assert not np.any(result.labels[observation.masks == 1] == 3)


def segment(height, long_side, short_side, fill=1.0, chroma=(150.0, 140.0), _count=[0]):
    _count[0] += 1
    mask = np.zeros((8, 8), bool)
    mask.flat[_count[0] % 64] = True      # one pixel of its own: no two test segments overlap
    return Segment(mask, 100, height, (long_side, short_side), fill, np.array(chroma), 0.0, np.zeros(3))


def test_two_equally_good_candidates_are_reported_ambiguous():
    references = [segment(0.04, 0.04, 0.04), segment(0.05, 0.05, 0.05, chroma=(110.0, 141.0))]
    twins = [segment(0.05, 0.05, 0.05, chroma=(110.0, 141.0)), segment(0.04, 0.04, 0.04),
             segment(0.04, 0.04, 0.04), segment(0.04, 0.04, 0.04, fill=0.78)]
    chosen, _, runner_up, margin = GeometryMatcher().match(references, twins)
    assert chosen[0] in (1, 2) and runner_up[0] in (1, 2) and runner_up[0] != chosen[0] and margin[0] < 0.01
    assert chosen[1] == 0 and margin[1] > 1.0          # the other object is not in doubt
    distinct = [twins[0], twins[1], twins[3]]          # the cylinder-like twin (fill 0.78) is not a box
    _, _, _, margin = GeometryMatcher().match(references, distinct)
    assert min(margin) > 0.5


def test_fewer_candidates_than_objects_is_an_error():
    with pytest.raises(ValueError, match="1 candidate object.*annotation has 2"):
        GeometryMatcher().match([segment(0.04, 0.04, 0.04), segment(0.05, 0.05, 0.05)], [segment(0.04, 0.04, 0.04)])


def test_bad_frames_are_refused(scenes):
    folder, intrinsics, new = scenes
    model = Correspondence.from_annotation(load_annotation(folder))
    observation, _ = new["canonical"]
    with pytest.raises(ValueError, match="uint8 RGB"):
        model.find(observation.rgb.astype(np.float32), observation.depth_m, intrinsics)
    with pytest.raises(ValueError, match="one size"):
        model.find(observation.rgb, observation.depth_m[:100], intrinsics)
    with pytest.raises(ValueError, match="valid depth"):
        model.find(observation.rgb, np.full_like(observation.depth_m, np.nan), intrinsics)


def test_written_annotation_round_trips_and_primes_like_any_other(scenes, tmp_path):
    folder, intrinsics, new = scenes
    reference = load_annotation(folder)
    observation, extrinsics = new["canonical"]
    result = Correspondence.from_annotation(reference).find(observation.rgb, observation.depth_m, intrinsics,
                                                            T_base_camera=extrinsics)
    out = write_correspondence(tmp_path / "new", folder, reference, result, observation.rgb, observation.depth_m,
                               intrinsics, T_base_camera=extrinsics)
    written = load_annotation(out)
    assert written.names == NAMES and written.robot_id == 3
    assert np.array_equal(written.labels, result.labels)
    assert np.allclose(written.camera_k, intrinsics.k) and np.allclose(written.T_base_camera, extrinsics, atol=1e-8)
    assert written.info["correspondence"]["reference"] == str(folder.resolve())
    assert (out / "correspondence.png").is_file()
    assert preview_image(reference.frame, reference.labels, result, observation.rgb).shape[1] > 2 * 224
    with pytest.raises(FileExistsError):
        write_correspondence(out, folder, reference, result, observation.rgb, observation.depth_m, intrinsics)
    # A tracker primed on it follows the new instances from the next frame on.
    from groot_perception.vos.tabletop import tabletop_from_annotation
    tracker = tabletop_from_annotation(written, extrinsics, new_scene=False)
    mask = tracker.step(observation.rgb, observation.depth_m)
    assert iou(mask == 1, observation.masks == 1) > 0.9 and iou(mask == 2, observation.masks == 2) > 0.9


def test_groot_correspond_annotates_another_recorded_scene(tmp_path):
    """The sample lift bags: seed 8 annotated from scribbles, seed 7's first frame found from that annotation."""
    from groot_perception.annotate_tool import first_visible_frame
    tool = resolve_executable("groot_perception", "groot_correspond")
    annotate = resolve_executable("groot_perception", "groot_annotate")
    bags = REPO / "bags" / "sample"
    made = subprocess.run([annotate, str(bags / "lift-canonical-seed8"), "--scribbles-from-sim-masks", "--names",
                           "cube,robot", "--out", str(tmp_path / "lift")], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    run = subprocess.run([tool, str(bags / "lift-canonical-seed7"), "--annotation", str(tmp_path / "lift")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    out = next(tmp_path.glob("lift_correspond_*"))
    written = load_annotation(out)
    _, _, masks = first_visible_frame(bags / "lift-canonical-seed7", 1)
    assert iou(written.labels == 1, masks == 1) >= 0.9
    again = subprocess.run([tool, str(bags / "lift-canonical-seed7"), "--annotation", str(tmp_path / "lift"),
                            "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "already exists" in again.stderr
    missing = subprocess.run([tool, str(bags / "lift-canonical-seed7"), "--annotation", str(tmp_path / "none")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and "not found" in missing.stderr


@pytest.mark.parametrize("by_shape", [True, False], ids=["new-instances-by-shape", "colour-only"])
def test_vos_node_correspond_service_reprimes_on_the_new_scene(scenes, ros_context, spawn_node, by_shape):
    """The episode's first frame of new instances: primed through the correspondence model by default
    (correspond_new_instances), else tracked on the colour search's guess with a warning; ~/correspond re-primes
    on the latest frame either way."""
    folder, intrinsics, new = scenes
    observation, extrinsics = new["canonical"]
    vos = spawn_node("groot_perception", "vos_node", parameters={"annotation": str(folder),
                                                                 "correspond_new_instances": by_shape})
    node = Node("probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    masks = {}
    node.create_subscription(Image, topics.MASKS.name, lambda m: masks.__setitem__(stamp_to_ns(m.header.stamp), m),
                             topics.MASKS.qos)
    color = node.create_publisher(Image, topics.RGBD_COLOR.name, topics.PIPELINE)
    depth = node.create_publisher(Image, topics.RGBD_DEPTH.name, topics.PIPELINE)
    info = node.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.PIPELINE)
    client = node.create_client(Trigger, "/vos_node/correspond")
    assert spin_until(executor, lambda: color.get_subscription_count() and client.service_is_ready(), timeout=30), \
        vos.output()

    def send(stamp_ns):
        from builtin_interfaces.msg import Time
        stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        for publisher, msg in ((color, array_to_image(observation.rgb, "rgb8")),
                               (depth, array_to_image(observation.depth_m.astype(np.float32), "32FC1")),
                               (info, intrinsics_to_camera_info(intrinsics))):
            msg.header.stamp, msg.header.frame_id = stamp, "camera"
            publisher.publish(msg)
        assert spin_until(executor, lambda: stamp_ns in masks, timeout=15), vos.output()
        from groot_common.messages import image_to_array
        return image_to_array(masks[stamp_ns])

    first = send(10**9)
    if by_shape:
        assert "primed through the correspondence model" in vos.output()
        for object_id in (1, 2):
            assert iou(first == object_id, observation.masks == object_id) > 0.9, vos.output()
    else:
        assert "none of their colours on the table; tracking the colour search's best guess" in vos.output()
    future = client.call_async(Trigger.Request())
    assert spin_until(executor, future.done, timeout=30), vos.output()
    assert future.result().success, future.result().message
    saved = Path(future.result().message.rsplit("saved to ", 1)[1])
    assert saved.parent == folder.parent and saved.name.startswith("annotation_correspond_")
    assert (saved / "correspondence.png").is_file()
    mask = send(2 * 10**9)
    for object_id in (1, 2):
        assert iou(mask == object_id, observation.masks == object_id) > 0.9, vos.output()
    assert "correspondence (" in vos.output()
    executor.shutdown()
    node.destroy_node()


def test_no_pixel_goes_to_two_objects():
    """A merged reading of two segments is never matched together with one of them, whatever it costs."""
    def region(start, stop, **kwargs):
        s = segment(**kwargs)
        s.mask = np.zeros((8, 8), bool)
        s.mask.flat[start:stop] = True
        return s
    references = [segment(0.04, 0.04, 0.04), segment(0.05, 0.05, 0.05)]
    first, second = region(0, 10, height=0.04, long_side=0.06, short_side=0.02), region(10, 20, height=0.05,
                                                                                         long_side=0.06, short_side=0.02)
    merged = region(0, 20, height=0.04, long_side=0.04, short_side=0.04)   # fits the first reference exactly
    merged.origin = "merge 0+1"
    chosen, _, _, _ = GeometryMatcher().match(references, [first, second, merged])
    assert sorted(chosen) == [0, 1]     # the only assignment that gives each object pixels of its own


def test_dinov2_matcher_loads_an_upstream_format_checkpoint_and_matches(scenes, tmp_path):
    """Plumbing with a randomly initialised DINOv2 ViT-S/14 (2 blocks) saved in facebookresearch/dinov2's key names:
    loaded with weights_only, features attached to every segment, a one-to-one result; bad checkpoints refused."""
    import torch
    from groot_perception.dinov2 import save_random_checkpoint
    path = save_random_checkpoint(tmp_path / "dinov2_vits14_pretrain.pth", embed_dim=384, depth=2)
    keys = set(torch.load(path, weights_only=True))
    assert {"cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "blocks.1.attn.qkv.weight",
            "blocks.0.ls1.gamma", "blocks.1.mlp.fc2.bias", "norm.weight"} <= keys
    assert torch.load(path, weights_only=True)["pos_embed"].shape == (1, 37 * 37 + 1, 384)
    folder, intrinsics, new = scenes
    observation, extrinsics = new["canonical"]
    model = Correspondence.from_annotation(load_annotation(folder), matcher=make_matcher("dinov2", str(path)))
    result = model.find(observation.rgb, observation.depth_m, intrinsics, T_base_camera=extrinsics)
    assert result.matcher == "dinov2" and all(p.feature is not None and p.feature.shape == (384,)
                                              for p in result.proposals)
    assert len({m.proposal for m in result.matches}) == 2
    with pytest.raises(ValueError, match="not found"):
        make_matcher("dinov2", str(tmp_path / "none.pth"))
    with pytest.raises(ValueError, match="needs a local checkpoint"):
        make_matcher("dinov2", "")
    broken = tmp_path / "broken.pth"
    torch.save({"cls_token": torch.zeros(1, 1, 384)}, broken)
    with pytest.raises(ValueError, match="facebookresearch/dinov2 state dict"):
        make_matcher("dinov2", str(broken))
