"""Converted messages cross a real DDS link intact (in-process nodes, fresh context, unique domain)."""

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image, PointCloud2

from groot_common import topics
from groot_common.messages import (array_to_image, cloud_to_object_points, image_to_array,
                                       object_points_to_cloud)
from groot_common.testing import spin_until


def test_image_and_cloud_survive_dds(ros_context):
    node = Node("pubsub_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    received = {}
    node.create_subscription(Image, "/test/depth", lambda m: received.setdefault("depth", m), topics.PIPELINE)
    node.create_subscription(PointCloud2, "/test/points", lambda m: received.setdefault("points", m),
                             topics.PIPELINE)
    depth_pub = node.create_publisher(Image, "/test/depth", topics.PIPELINE)
    cloud_pub = node.create_publisher(PointCloud2, "/test/points", topics.PIPELINE)
    depth = np.random.default_rng(0).integers(0, 4000, (224, 224), dtype=np.uint16)
    xyz = np.random.default_rng(1).standard_normal((1024, 3)).astype(np.float32)
    ids = np.repeat([1, 2], 512).astype(np.uint8)
    assert spin_until(executor, lambda: depth_pub.get_subscription_count() and cloud_pub.get_subscription_count())

    def publish_until_received():
        if "depth" not in received:
            depth_pub.publish(array_to_image(depth, "16UC1", stamp_ns=10, frame_id="camera"))
        if "points" not in received:
            cloud_pub.publish(object_points_to_cloud(xyz, ids, stamp_ns=10, frame_id="base"))
        return len(received) == 2

    assert spin_until(executor, publish_until_received, timeout=10.0)
    assert np.array_equal(image_to_array(received["depth"]), depth)
    out_xyz, out_ids = cloud_to_object_points(received["points"])
    assert np.array_equal(out_xyz, xyz) and np.array_equal(out_ids, ids)
    executor.shutdown()
    node.destroy_node()
