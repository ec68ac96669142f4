"""``recorder_node``: records topics to rosbag2 MCAP bags, one bag per episode (docs/architecture.md).

Raw subscriptions (the CDR bytes DDS delivered, never re-serialized), QoS mirrored from each topic's
publishers, a writer thread so callbacks stay short. Topics may appear late: the graph is polled and a topic is
subscribed as soon as a publisher shows up. Episode splitting is :class:`groot_bridge.recording.EpisodeRecorder`.
SIGINT/SIGTERM close the open bag so it stays readable. A write error (full disk, removed folder) is logged with
the bag's path and ends the node with exit code 1 — never a silent loss.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Dict, List

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future

from groot_common import topics
from groot_bridge.recording import EpisodeRecorder
from groot_common.bags import BagError, bag_qos
from groot_common.runtime import describe, node_main
from groot_common.topics import import_message_type

#: What a training set needs, plus the episode events and the simulator's truth (absent on a real robot).
DEFAULT_TOPICS = [topics.CAMERA_COLOR.name, topics.CAMERA_DEPTH.name, topics.CAMERA_INFO.name,
                  topics.SOURCE_EXTRINSICS.name, topics.CAMERA_EXTRINSICS.name,   # the source's or the calibration's
                  topics.JOINT_STATES_TOPIC.name, topics.EE_POSE.name,
                  topics.CMD_TWIST.name, topics.CMD_GRIPPER.name, topics.EPISODE.name,
                  topics.SIM_MASKS.name, topics.SIM_OBJECT_POSES.name]


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        self.topic_names: List[str] = list(self.declare_parameter(
            "topics", DEFAULT_TOPICS, describe("topics to record")).value)
        output_dir = Path(self.declare_parameter(
            "output_dir", "bags/recorded", describe("folder the bags are written into", read_only=True)).value)
        split = self.declare_parameter("split_on_episode", True, describe(
            "one bag per /groot/episode start..end; false = one bag for the whole run", read_only=True)).value
        bag_name = self.declare_parameter("bag_name", "recording", describe(
            "bag name when not splitting on episodes", read_only=True)).value
        self.max_queue = self.declare_parameter("max_queue", 2000, describe(
            "messages buffered for the writer thread", min=10, max=100_000, integer=True)).value
        self.recorder = EpisodeRecorder(output_dir, split_on_episode=split, bag_name=bag_name)
        self.recorder.on_bag_closed = lambda path, counts: self.get_logger().info(
            f"bag closed: {path} ({sum(counts.values())} messages)")
        self.subscribed: Dict[str, str] = {}
        self.queue: "queue.Queue" = queue.Queue(maxsize=self.max_queue)
        self.dropped = 0
        self.finished = Future()
        self.lock = threading.Lock()
        self.writer_thread = threading.Thread(target=self.write_loop, name="bag-writer", daemon=True)
        self.writer_thread.start()
        self.discover()
        self.discovery_timer = self.create_timer(0.25, self.discover)
        self.get_logger().info(f"recording {len(self.topic_names)} topics into {output_dir} "
                               f"({'one bag per episode' if split else bag_name})")

    def discover(self) -> None:
        """Subscribe each wanted topic once it has a publisher, mirroring reliability and durability."""
        types = dict(self.get_topic_names_and_types())
        for topic in self.topic_names:
            if topic in self.subscribed or topic not in types:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            type_name = types[topic][0]
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                             else ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            with self.lock:
                self.recorder.add_topic(topic, type_name, bag_qos(not best_effort, latched, 10), latched)
            self.subscribed[topic] = type_name
            self.create_subscription(import_message_type(type_name), topic,
                                     lambda raw, t=topic: self.on_message(t, raw), qos, raw=True)
            self.get_logger().info(f"subscribed {topic} [{type_name}] "
                                   f"({'best effort' if best_effort else 'reliable'}{', latched' if latched else ''})")

    def on_message(self, topic: str, raw: bytes) -> None:
        item = (topic, time.time_ns(), raw)  # receive time, as ros2 bag record stamps (system clock)
        if topic == topics.EPISODE.name:
            self.queue.put(item)  # never dropped: bags open and close on these
            return
        try:
            self.queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            self.get_logger().error(f"writer queue full ({self.max_queue}): dropped a message on {topic}",
                                    throttle_duration_sec=1.0)

    def write_loop(self) -> None:
        while True:
            try:
                item = self.queue.get(timeout=0.1)
            except queue.Empty:
                item = ()
            if item is None:
                return
            try:
                with self.lock:
                    if item:
                        self.recorder.record(*item, now_s=time.monotonic())
                    else:
                        self.recorder.expire(time.monotonic())
            except BagError as error:
                self.get_logger().error(f"recording stopped: {error}")
                if not self.finished.done():
                    self.finished.set_result(1)
                return

    def close(self) -> None:
        """Drain the queue and close the open bags (SIGINT/SIGTERM included)."""
        self.queue.put(None)
        self.writer_thread.join(timeout=30.0)
        with self.lock:
            try:
                self.recorder.close()
            except BagError as error:
                self.get_logger().error(str(error))
        if self.dropped:
            self.get_logger().error(f"{self.dropped} messages dropped (writer queue full)")


main = node_main(RecorderNode)

if __name__ == "__main__":
    main()
