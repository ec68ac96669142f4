"""The RealSense paths without a device: pyrealsense2 faked at the SDK boundary, and realsense2_camera's topics."""

from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from groot_common import topics
from groot_common.camera import CameraIntrinsics
from groot_common.messages import (array_to_image, camera_info_to_intrinsics, image_to_array,
                                       intrinsics_to_camera_info, matrix_to_transform)
from groot_perception.realsense import CameraError, RealSenseCamera, RealSenseSettings, import_sdk
from groot_common.testing import spin_until

W, H = 64, 48


class FakeFrame:
    def __init__(self, data, timestamp_ms):
        self.data, self.timestamp_ms = data, timestamp_ms

    def get_data(self):
        return memoryview(self.data)

    def get_timestamp(self):
        return self.timestamp_ms

    def __bool__(self):
        return self.data is not None


class FakeSdk:
    """The part of pyrealsense2 the source uses: config, pipeline, profile, align, frames."""

    stream = SimpleNamespace(color="color", depth="depth")
    format = SimpleNamespace(rgb8="rgb8", z16="z16")

    def __init__(self, *, depth_scale=0.001, connected=True, drop_depth_at=(), timeouts_at=(), size=(W, H)):
        self.depth_scale, self.connected, self.size = depth_scale, connected, size
        self.drop_depth_at, self.timeouts_at = set(drop_depth_at), set(timeouts_at)
        self.enabled, self.started, self.stopped, self.reads = [], 0, 0, 0
        sdk = self

        class Config:
            def enable_device(self, serial):
                sdk.enabled.append(("device", serial))

            def enable_stream(self, stream, width, height, fmt, fps):
                sdk.enabled.append((stream, width, height, fmt, fps))

        class Pipeline:
            def start(self, config):
                if not sdk.connected:
                    raise RuntimeError("No device connected")
                sdk.started += 1
                intrinsics = SimpleNamespace(width=sdk.size[0], height=sdk.size[1], fx=50.0, fy=51.0, ppx=31.5,
                                             ppy=23.5, coeffs=[0.1, -0.05, 0.0, 0.0, 0.01])
                stream_profile = SimpleNamespace(as_video_stream_profile=lambda: SimpleNamespace(
                    get_intrinsics=lambda: intrinsics))
                sensor = SimpleNamespace(get_depth_scale=lambda: sdk.depth_scale)
                return SimpleNamespace(get_device=lambda: SimpleNamespace(first_depth_sensor=lambda: sensor),
                                       get_stream=lambda stream: stream_profile)

            def wait_for_frames(self, timeout_ms):
                sdk.reads += 1
                if sdk.reads in sdk.timeouts_at:
                    raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
                color = np.full((H, W, 3), sdk.reads % 256, np.uint8)
                depth = None if sdk.reads in sdk.drop_depth_at else np.full((H, W), 1000, np.uint16)
                return SimpleNamespace(color=FakeFrame(color, 10.0 * sdk.reads), depth=FakeFrame(depth, 0.0))

            def stop(self):
                sdk.stopped += 1

        class Align:
            def __init__(self, to):
                assert to == "color"

            def process(self, frames):
                return SimpleNamespace(get_color_frame=lambda: frames.color, get_depth_frame=lambda: frames.depth)

        self.config, self.pipeline, self.align = Config, Pipeline, Align


def test_frames_are_aligned_color_and_millimetre_depth():
    sdk = FakeSdk(depth_scale=0.00025)   # an L515-style quarter millimetre per unit
    camera = RealSenseCamera(RealSenseSettings(W, H, 30, serial="123"), sdk)
    camera.start()
    assert ("device", "123") in sdk.enabled and ("color", W, H, "rgb8", 30) in sdk.enabled
    frame = camera.read()
    assert frame.color.shape == (H, W, 3) and frame.color.dtype == np.uint8
    assert frame.depth_mm.dtype == np.uint16 and np.all(frame.depth_mm == 250)
    assert np.isclose(frame.intrinsics.fx, 50.0) and np.isclose(frame.intrinsics.cy, 23.5)
    assert frame.intrinsics.d == (0.1, -0.05, 0.0, 0.0, 0.01) and frame.device_ms == 10.0
    camera.stop()
    assert sdk.stopped == 1


def test_device_errors_are_named_and_reading_goes_on():
    with pytest.raises(CameraError, match=r"RealSense 999 at .*cannot start \(No device connected\)"):
        RealSenseCamera(RealSenseSettings(W, H, serial="999"), FakeSdk(connected=False)).start()
    with pytest.raises(CameraError, match="depth scale"):
        RealSenseCamera(RealSenseSettings(W, H), FakeSdk(depth_scale=0.0)).start()
    camera = RealSenseCamera(RealSenseSettings(W, H), FakeSdk(timeouts_at={1}, drop_depth_at={2}))
    with pytest.raises(CameraError, match="read\\(\\) before start"):
        camera.read()
    camera.start()
    with pytest.raises(CameraError, match="no frames within 1000 ms"):
        camera.read()
    with pytest.raises(CameraError, match="without both color and depth"):
        camera.read()
    assert camera.read().color[0, 0, 0] == 3
    wrong = RealSenseCamera(RealSenseSettings(W, H), FakeSdk(size=(W * 2, H * 2)))
    wrong.start()
    with pytest.raises(CameraError, match="expected"):
        wrong.read()
    with pytest.raises(ValueError, match="fps in 1..300"):
        RealSenseSettings(fps=0)


def test_without_pyrealsense2_the_error_says_what_to_do(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_sdk(name, *args, **kwargs):
        if name == "pyrealsense2":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_sdk)
    with pytest.raises(CameraError, match="pip install pyrealsense2.*realsense2_camera"):
        import_sdk()


def test_realsense_node_feeds_rgbd_node(ros_context, spawn_node, tmp_path):
    """realsense_node (fake device, in this process) → the camera topics → rgbd_node (a process) → /groot/rgbd."""
    from groot_perception.nodes.realsense_node import RealSenseNode
    calibration = tmp_path / "calibration.yaml"
    calibration.write_text("parent_frame: panda_link0\nchild_frame: camera_color_optical_frame\n"
                           "translation: [0.5, 0.0, 0.6]\nrotation: [0.0, 1.0, 0.0, 0.0]\n")
    rgbd = spawn_node("groot_perception", "rgbd_node", parameters={"calibration_file": str(calibration),
                                                                   "width": 32, "height": 32})
    camera_node = RealSenseNode(sdk=FakeSdk(), context=ros_context)
    probe = Node("realsense_probe", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(camera_node)
    executor.add_node(probe)
    out = []
    probe.create_subscription(Image, topics.RGBD_COLOR.name, out.append, topics.RGBD_COLOR.qos)
    infos = []
    probe.create_subscription(CameraInfo, topics.RGBD_CAMERA_INFO.name, infos.append, topics.RGBD_CAMERA_INFO.qos)
    try:
        assert spin_until(executor, lambda: len(out) >= 3 and infos, timeout=60), rgbd.output()
    finally:
        camera_node.close()
        executor.shutdown()
        camera_node.destroy_node()
        probe.destroy_node()
    assert image_to_array(out[-1]).shape == (32, 32, 3) and out[-1].header.frame_id == "camera_color_optical_frame"
    assert np.isclose(camera_info_to_intrinsics(infos[-1]).fx, 51.0 * 32 / H, rtol=0.02)   # the centre crop, resized
    assert camera_node.frames >= 3


def test_rgbd_node_takes_realsense2_camera_topics_by_remapping(ros_context, spawn_node):
    """On a full ROS install the driver publishes /camera/camera/...; rgbd_node is pointed there with -r."""
    remaps = ["-r", f"{topics.CAMERA_COLOR.name}:=/camera/camera/color/image_raw",
              "-r", f"{topics.CAMERA_DEPTH.name}:=/camera/camera/aligned_depth_to_color/image_raw",
              "-r", f"{topics.CAMERA_INFO.name}:=/camera/camera/color/camera_info"]
    rgbd = spawn_node("groot_perception", "rgbd_node", parameters={"width": 32, "height": 32}, ros_args=remaps)
    node = Node("driver_stand_in", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    out = []
    node.create_subscription(Image, topics.RGBD_DEPTH.name, out.append, topics.RGBD_DEPTH.qos)
    color_pub = node.create_publisher(Image, "/camera/camera/color/image_raw", topics.SENSOR_DATA)
    depth_pub = node.create_publisher(Image, "/camera/camera/aligned_depth_to_color/image_raw", topics.SENSOR_DATA)
    info_pub = node.create_publisher(CameraInfo, "/camera/camera/color/camera_info", topics.SENSOR_DATA)
    extrinsics_pub = node.create_publisher(TransformStamped, topics.SOURCE_EXTRINSICS.name, topics.LATCHED)
    extrinsics_pub.publish(matrix_to_transform(np.eye(4), "panda_link0", "camera_color_optical_frame", stamp_ns=1))
    stamp = [1_000_000_000]
    k = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])

    def publish():
        stamp[0] += 33_000_000
        color_pub.publish(array_to_image(np.zeros((H, W, 3), np.uint8), "rgb8", stamp_ns=stamp[0]))
        depth_pub.publish(array_to_image(np.full((H, W), 700, np.uint16), "16UC1", stamp_ns=stamp[0]))
        info_pub.publish(intrinsics_to_camera_info(CameraIntrinsics(W, H, k), stamp_ns=stamp[0]))
        return bool(out)

    assert spin_until(executor, publish, timeout=60), rgbd.output()
    assert np.all(image_to_array(out[-1]) == 700)
    executor.shutdown()
    node.destroy_node()
