"""rgbd_node and pointcloud_node as real processes: the topic contract, and bad input answered by logs."""

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from groot_common import topics
from groot_common.camera import CameraIntrinsics
from groot_common.messages import (array_to_image, camera_info_to_intrinsics, cloud_to_object_points,
                                       image_to_array, intrinsics_to_camera_info, matrix_to_transform,
                                       stamp_to_ns, transform_to_matrix)
from groot_common.testing import spin_until
from groot_common.transforms import make_transform, matrix_to_quaternion, rotation_about_axis

K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])
T_BASE_CAMERA = make_transform([0.5, 0.0, 0.6], matrix_to_quaternion(rotation_about_axis([1, 0, 0], np.pi)))


def probe(context):
    node = Node("probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return node, executor


def test_rgbd_node_publishes_synchronized_model_resolution_frames(ros_context, spawn_node):
    rgbd = spawn_node("groot_perception", "rgbd_node")
    node, executor = probe(ros_context)
    got = {}
    for key, spec in (("color", topics.RGBD_COLOR), ("depth", topics.RGBD_DEPTH), ("info", topics.RGBD_CAMERA_INFO),
                      ("extrinsics", topics.CAMERA_EXTRINSICS), ("tf_static", topics.TF_STATIC)):
        node.create_subscription(spec.msg_type, spec.name, lambda m, k=key: got.setdefault(k, []).append(m), spec.qos)
    color_pub = node.create_publisher(Image, topics.CAMERA_COLOR.name, topics.SENSOR_DATA)
    depth_pub = node.create_publisher(Image, topics.CAMERA_DEPTH.name, topics.SENSOR_DATA)
    info_pub = node.create_publisher(CameraInfo, topics.CAMERA_INFO.name, topics.SENSOR_DATA)
    extrinsics_pub = node.create_publisher(TransformStamped, topics.SOURCE_EXTRINSICS.name, topics.LATCHED)
    assert spin_until(executor, lambda: color_pub.get_subscription_count() and info_pub.get_subscription_count()
                      and depth_pub.get_subscription_count(), timeout=30), rgbd.output()
    color = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = np.full((480, 640), 800, np.uint16)
    stamp = [1_000_000_000]

    def publish_frame():
        stamp[0] += 33_000_000
        for pub, msg in ((color_pub, array_to_image(color, "rgb8", stamp_ns=stamp[0], frame_id="cam")),
                         (depth_pub, array_to_image(depth, "16UC1", stamp_ns=stamp[0], frame_id="cam")),
                         (info_pub, intrinsics_to_camera_info(CameraIntrinsics(640, 480, K), stamp_ns=stamp[0],
                                                              frame_id="cam"))):
            pub.publish(msg)

    # No extrinsics yet: frames are dropped with a log line.
    assert spin_until(executor, lambda: publish_frame() or "no T_base_camera yet" in rgbd.output(), timeout=15)
    assert not got.get("color")
    extrinsics_pub.publish(matrix_to_transform(T_BASE_CAMERA, "panda_link0", "cam", stamp_ns=1))
    def common_stamps():
        by_stamp = [{stamp_to_ns(m.header.stamp): m for m in got.get(k, [])} for k in ("color", "depth", "info")]
        return by_stamp, set(by_stamp[0]) & set(by_stamp[1]) & set(by_stamp[2])

    # Until one frame has arrived on all three topics (they are separate streams, so under load one may lag).
    assert spin_until(executor, lambda: publish_frame() or common_stamps()[1], timeout=15), rgbd.output()
    by_stamp, common = common_stamps()
    assert common, "no frame published on all three /groot/rgbd topics with one stamp"
    c, d, i = (stream[max(common)] for stream in by_stamp)
    assert image_to_array(c).shape == (224, 224, 3) and image_to_array(d).dtype == np.uint16
    intrinsics = camera_info_to_intrinsics(i)
    assert intrinsics.width == 224 and np.isclose(intrinsics.fx, 615.0 * 224 / 480)
    # The latched extrinsics are a fourth stream: under load they may come after the first frame.
    assert spin_until(executor, lambda: got.get("extrinsics"), timeout=15), rgbd.output()
    assert np.allclose(transform_to_matrix(got["extrinsics"][-1])[0], T_BASE_CAMERA)
    # ... and on /tf_static as tf2_msgs/TFMessage, where RViz and Foxglove place the camera
    assert spin_until(executor, lambda: got.get("tf_static"), timeout=15), rgbd.output()
    (static,) = got["tf_static"][-1].transforms
    assert (static.header.frame_id, static.child_frame_id) == ("panda_link0", "cam")
    assert np.allclose(transform_to_matrix(static)[0], T_BASE_CAMERA)
    # A frame with the wrong depth encoding is refused by name, and nothing is published for it.
    bad_stamps = set()

    def publish_bad_frame():
        stamp[0] += 33_000_000
        bad_stamps.add(stamp[0])
        depth_pub.publish(array_to_image(color, "rgb8", stamp_ns=stamp[0], frame_id="cam"))
        color_pub.publish(array_to_image(color, "rgb8", stamp_ns=stamp[0], frame_id="cam"))
        info_pub.publish(intrinsics_to_camera_info(CameraIntrinsics(640, 480, K), stamp_ns=stamp[0], frame_id="cam"))
        return "expected encoding 16UC1 or 32FC1, got 'rgb8'" in rgbd.output()

    assert spin_until(executor, publish_bad_frame, timeout=15), rgbd.output()
    spin_until(executor, lambda: False, timeout=0.5)
    assert not bad_stamps & {stamp_to_ns(m.header.stamp) for m in got["color"]}
    assert rgbd.process.poll() is None  # still running
    # One frame stamped an hour ahead (a clock gone wrong) is dropped with a log line, counted on /diagnostics,
    # and does not block the correctly stamped frames after it.
    diagnostics = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    now = node.get_clock().now().nanoseconds
    for pub, msg in ((color_pub, array_to_image(color, "rgb8", stamp_ns=now + 3600 * 10**9, frame_id="cam")),
                     (depth_pub, array_to_image(depth, "16UC1", stamp_ns=now + 3600 * 10**9, frame_id="cam")),
                     (info_pub, intrinsics_to_camera_info(CameraIntrinsics(640, 480, K), stamp_ns=now + 3600 * 10**9,
                                                          frame_id="cam"))):
        pub.publish(msg)
    assert spin_until(executor, lambda: "is ahead of this clock" in rgbd.output(), timeout=10), rgbd.output()
    before = len(got["color"])
    assert spin_until(executor, lambda: publish_frame() or len(got["color"]) >= before + 5, timeout=15), \
        f"frames after a future-stamped one were blocked\n{rgbd.output()}"
    assert spin_until(executor, lambda: any(
        int({kv.key: kv.value for kv in a.status[0].values}.get("dropped_future", 0)) >= 1 for a in diagnostics),
        timeout=5), "no dropped_future count on /diagnostics"
    executor.shutdown()
    node.destroy_node()


def test_pointcloud_node_publishes_fixed_size_base_frame_objects(ros_context, spawn_node):
    cloud_node = spawn_node("groot_perception", "pointcloud_node", parameters={"object_ids": [1, 2]})
    node, executor = probe(ros_context)
    clouds = []
    node.create_subscription(PointCloud2, topics.OBJECT_POINTS.name, clouds.append, topics.OBJECT_POINTS.qos)
    depth_pub = node.create_publisher(Image, topics.RGBD_DEPTH.name, topics.PIPELINE)
    info_pub = node.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.PIPELINE)
    masks_pub = node.create_publisher(Image, topics.MASKS.name, topics.PIPELINE)
    extrinsics_pub = node.create_publisher(TransformStamped, topics.CAMERA_EXTRINSICS.name, topics.LATCHED)
    extrinsics_pub.publish(matrix_to_transform(T_BASE_CAMERA, "panda_link0", "cam", stamp_ns=1))
    assert spin_until(executor, lambda: masks_pub.get_subscription_count() and depth_pub.get_subscription_count()
                      and info_pub.get_subscription_count(), timeout=30), cloud_node.output()
    k224 = np.array([[287.0, 0, 111.5], [0, 287.0, 111.5], [0, 0, 1]])
    depth = np.full((224, 224), 600, np.uint16)  # 0.6 m below the camera: the plane z = 0 in the base frame
    masks = np.zeros((224, 224), np.uint8)
    masks[50:80, 50:80], masks[150:170, 150:170], masks[:10] = 1, 2, 3   # 3 = robot, not an object id
    stamp = [2_000_000_000]

    def publish():
        stamp[0] += 50_000_000
        depth_pub.publish(array_to_image(depth, "16UC1", stamp_ns=stamp[0], frame_id="cam"))
        info_pub.publish(intrinsics_to_camera_info(CameraIntrinsics(224, 224, k224), stamp_ns=stamp[0],
                                                   frame_id="cam"))
        masks_pub.publish(array_to_image(masks, "mono8", stamp_ns=stamp[0], frame_id="cam"))
        return bool(clouds)

    assert spin_until(executor, publish, timeout=20), cloud_node.output()
    xyz, ids = cloud_to_object_points(clouds[0])
    assert xyz.shape == (1024, 3) and np.array_equal(ids, np.repeat([1, 2], 512))
    assert np.allclose(xyz[:, 2], 0.0, atol=1e-3) and clouds[0].header.frame_id == "panda_link0"
    assert stamp_to_ns(clouds[0].header.stamp) in range(2_000_000_000, stamp[0] + 1)
    # All-zero or all-NaN depth gives no points (and a log line), never the previous points under a new stamp.
    for invalid, encoding in ((np.zeros((224, 224), np.uint16), "16UC1"),
                              (np.full((224, 224), np.nan, np.float32), "32FC1")):
        first_bad = stamp[0] + 50_000_000
        for _ in range(5):
            stamp[0] += 50_000_000
            depth_pub.publish(array_to_image(invalid, encoding, stamp_ns=stamp[0], frame_id="cam"))
            info_pub.publish(intrinsics_to_camera_info(CameraIntrinsics(224, 224, k224), stamp_ns=stamp[0],
                                                       frame_id="cam"))
            masks_pub.publish(array_to_image(masks, "mono8", stamp_ns=stamp[0], frame_id="cam"))
            spin_until(executor, lambda: False, timeout=0.1)
        assert spin_until(executor, lambda: "% of its pixels valid" in cloud_node.output(), timeout=5), \
            cloud_node.output()
        assert not [c for c in clouds if stamp_to_ns(c.header.stamp) >= first_bad], f"points for {encoding} depth"
    executor.shutdown()
    node.destroy_node()


def annotated_sample_bag(tmp_path):
    """The lift sample bag and an annotation of its first frame (``groot_annotate --scribbles-from-sim-masks``)."""
    import subprocess
    from pathlib import Path

    from groot_common.runtime import resolve_executable

    bag = Path(__file__).resolve().parents[3] / "bags" / "sample" / "lift-canonical-seed7"
    annotation = tmp_path / "annotation"
    made = subprocess.run([resolve_executable("groot_perception", "groot_annotate"), str(bag),
                           "--scribbles-from-sim-masks", "--names", "cube,robot", "--out", str(annotation)],
                          capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    return bag, annotation


def recorded_frames(bag, wanted):
    """The bag's raw messages of ``wanted`` topics grouped by header stamp, in stamp order, only the stamps that
    have every one of them."""
    from groot_common.bags import deserialize, iter_messages
    frames = {}
    for topic, type_name, _, raw in iter_messages(bag, wanted):
        frames.setdefault(stamp_to_ns(deserialize(raw, type_name).header.stamp), {})[topic] = raw
    return [frames[s] for s in sorted(frames) if len(frames[s]) == len(wanted)]


def test_vos_node_streams_masks_with_the_color_stamp(ros_context, spawn_node, tmp_path):
    """The sample bag's frames through vos_node (tabletop), primed from an annotation of its first frame."""
    from groot_perception.annotation import iou
    from groot_common.bags import deserialize

    bag, annotation = annotated_sample_bag(tmp_path)
    ordered = recorded_frames(bag, [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name,
                                    "/sim/masks"])
    vos = spawn_node("groot_perception", "vos_node", parameters={"annotation": str(annotation)})
    node, executor = probe(ros_context)
    masks = {}
    node.create_subscription(Image, topics.MASKS.name, lambda m: masks.__setitem__(stamp_to_ns(m.header.stamp), m),
                             topics.MASKS.qos)
    pubs = {topics.CAMERA_COLOR.name: node.create_publisher(Image, topics.RGBD_COLOR.name, topics.PIPELINE),
            topics.CAMERA_DEPTH.name: node.create_publisher(Image, topics.RGBD_DEPTH.name, topics.PIPELINE),
            topics.CAMERA_INFO.name: node.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.PIPELINE)}
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=30), \
        vos.output()
    scores = []
    for frame in ordered[:30]:
        stamp = stamp_to_ns(deserialize(frame[topics.CAMERA_COLOR.name], "sensor_msgs/msg/Image").header.stamp)
        for topic, publisher in pubs.items():
            publisher.publish(frame[topic])  # the recorded bytes: same messages the bag player would send
        assert spin_until(executor, lambda: stamp in masks, timeout=10), vos.output()
        truth = image_to_array(deserialize(frame["/sim/masks"], "sensor_msgs/msg/Image"))
        scores.append(iou(image_to_array(masks[stamp]) == 1, truth == 1))
    assert np.mean(scores) > 0.85, scores
    assert "VOS backend 'tabletop'" in vos.output()
    executor.shutdown()
    node.destroy_node()


def test_vos_node_gives_the_arm_s_pixels_to_the_robot_with_the_robot_model(ros_context, spawn_node, tmp_path):
    """robot_model panda: the pixels the recorded joint states put the arm on are the robot's in every mask (never
    the cube's), and the cube is tracked as well as without it."""
    from groot_perception.annotation import iou
    from groot_perception.robot_model import robot_mask
    from groot_common.bags import deserialize, iter_messages
    from groot_common.messages import depth_to_metres, joint_positions
    from groot_common.osc import ARM_JOINT_NAMES, FINGER_JOINT_NAMES

    bag, annotation = annotated_sample_bag(tmp_path)
    ordered = recorded_frames(bag, [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name,
                                    "/sim/masks", topics.JOINT_STATES_TOPIC.name])
    extrinsics = next(raw for _, _, _, raw in iter_messages(bag, [topics.SOURCE_EXTRINSICS.name]))
    T = transform_to_matrix(deserialize(extrinsics, "geometry_msgs/msg/TransformStamped"))[0]
    vos = spawn_node("groot_perception", "vos_node", parameters={"annotation": str(annotation),
                                                                 "robot_model": "panda"})
    node, executor = probe(ros_context)
    masks = {}
    node.create_subscription(Image, topics.MASKS.name, lambda m: masks.__setitem__(stamp_to_ns(m.header.stamp), m),
                             topics.MASKS.qos)
    pubs = {topics.JOINT_STATES_TOPIC.name: node.create_publisher(
                topics.JOINT_STATES_TOPIC.msg_type, topics.JOINT_STATES_TOPIC.name, topics.JOINT_STATES_TOPIC.qos),
            topics.CAMERA_COLOR.name: node.create_publisher(Image, topics.RGBD_COLOR.name, topics.PIPELINE),
            topics.CAMERA_DEPTH.name: node.create_publisher(Image, topics.RGBD_DEPTH.name, topics.PIPELINE),
            topics.CAMERA_INFO.name: node.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.PIPELINE)}
    extrinsics_pub = node.create_publisher(TransformStamped, topics.CAMERA_EXTRINSICS.name,
                                           topics.CAMERA_EXTRINSICS.qos)
    extrinsics_pub.publish(extrinsics)
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p in pubs.values()), timeout=30), \
        vos.output()
    spin_until(executor, lambda: False, timeout=0.5)   # the latched extrinsics reach it first
    scores, robot_share = [], []
    for frame in ordered[:30]:
        color = deserialize(frame[topics.CAMERA_COLOR.name], "sensor_msgs/msg/Image")
        stamp = stamp_to_ns(color.header.stamp)
        for topic, publisher in pubs.items():
            publisher.publish(frame[topic])
        assert spin_until(executor, lambda: stamp in masks, timeout=10), vos.output()
        out = image_to_array(masks[stamp])
        truth = image_to_array(deserialize(frame["/sim/masks"], "sensor_msgs/msg/Image"))
        depth_msg = deserialize(frame[topics.CAMERA_DEPTH.name], "sensor_msgs/msg/Image")
        depth = depth_to_metres(image_to_array(depth_msg), depth_msg.encoding)
        joints = deserialize(frame[topics.JOINT_STATES_TOPIC.name], "sensor_msgs/msg/JointState")
        arm = robot_mask(depth, camera_info_to_intrinsics(deserialize(frame[topics.CAMERA_INFO.name],
                                                                       "sensor_msgs/msg/CameraInfo")), T,
                         joint_positions(joints, ARM_JOINT_NAMES), joint_positions(joints, FINGER_JOINT_NAMES))
        if arm.any():
            robot_share.append(float(np.mean(out[arm] == 2)))
        scores.append(iou(out == 1, truth == 1))
    assert robot_share and min(robot_share) == 1.0
    assert np.mean(scores) > 0.85, scores
    executor.shutdown()
    node.destroy_node()


def test_vos_node_refuses_a_missing_annotation(spawn_node, tmp_path):
    vos = spawn_node("groot_perception", "vos_node", parameters={"annotation": str(tmp_path / "none")})
    assert vos.process.wait(timeout=60) != 0
    assert "annotation" in vos.output() and "not found" in vos.output()


def test_vos_node_runs_the_cutie_backend_from_a_local_checkpoint(ros_context, spawn_node, tmp_path):
    from groot_perception.annotation import write_annotation
    from groot_perception.vos.cutie import save_random_checkpoint
    size = 96
    rgb = np.full((size, size, 3), 150, np.uint8)
    rgb[30:50, 30:50] = (200, 30, 30)
    depth = np.full((size, size), 1.0, np.float32)
    depth[30:50, 30:50] = 0.95
    labels = np.zeros((size, size), np.uint8)
    labels[30:50, 30:50] = 1
    intrinsics = CameraIntrinsics(size, size, np.array([[100.0, 0, 47.5], [0, 100.0, 47.5], [0, 0, 1]]))
    annotation = write_annotation(tmp_path / "annotation", rgb, labels, ["cube"], intrinsics_k=intrinsics.k,
                                  depth_mm=np.round(depth * 1000).astype(np.uint16))
    checkpoint = save_random_checkpoint(tmp_path / "cutie-small-mega.pth", "small")
    vos = spawn_node("groot_perception", "vos_node", parameters={
        "annotation": str(annotation), "backend": "cutie", "cutie_checkpoint": str(checkpoint), "cutie_model": "small"})
    node, executor = probe(ros_context)
    masks = []
    node.create_subscription(Image, topics.MASKS.name, masks.append, topics.MASKS.qos)
    pubs = [(node.create_publisher(Image, topics.RGBD_COLOR.name, topics.PIPELINE), array_to_image(rgb, "rgb8")),
            (node.create_publisher(Image, topics.RGBD_DEPTH.name, topics.PIPELINE), array_to_image(depth, "32FC1")),
            (node.create_publisher(CameraInfo, topics.RGBD_CAMERA_INFO.name, topics.PIPELINE),
             intrinsics_to_camera_info(intrinsics))]
    assert spin_until(executor, lambda: all(p.get_subscription_count() for p, _ in pubs), timeout=60), vos.output()
    for publisher, msg in pubs:
        msg.header.stamp.sec = 1
        publisher.publish(msg)
    assert spin_until(executor, lambda: masks, timeout=60), vos.output()
    mask = image_to_array(masks[0])
    assert mask.shape == (size, size) and set(np.unique(mask)) <= {0, 1}
    assert "VOS backend 'cutie'" in vos.output()
    executor.shutdown()
    node.destroy_node()
