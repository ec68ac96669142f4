"""``bag_player``: publishes a recorded bag's topics again — how a user replays bags through the pipeline.

The recorded CDR bytes are published as they are (no re-serialization), each topic with the reliability and
durability it was recorded with, so transient-local topics (extrinsics, episode events) are latched again;
on a start offset or a loop the newest latched message before that point is re-published first.

Timing: recorded timing scaled by ``rate``; or, with ``lockstep_topic`` set, one camera frame at a time: the
player publishes one camera frame's group and waits until a message stamped with
that frame's stamp appears on ``lockstep_topic`` (e.g. ``/groot/masks``), so a slow graph sees every frame.
A frame's group is everything recorded from its color image up to the next one (its depth, camera_info, …).

``live``: the bag stands in for a live camera — each stamped message goes out when its header stamp comes due
(the camera's own capture rate, scaled by ``rate``, not the recorder's arrival times) and is restamped with that
wall time, as a driver stamps at capture; a frame's color and depth keep one stamp whatever order they were
recorded in, and a loop keeps the cadence across the seam. Latency measured from such stamps is the graph's own;
this is how ``bench/latency_bench.py --bag`` feeds a steady 20 Hz camera. A stamp more than
``LIVE_SLACK_S`` before the pass's first frame (a static calibration stamped 0) goes out at once, stamped now.
``preload`` reads the bag into memory first, so neither reading nor reopening it at a loop delays a frame.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, Iterator, Optional, Tuple

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.task import Future

from groot_common import topics
from groot_common.bags import (BagError, bag_topics, has_header, header_stamp_ns, iter_messages,
                                   qos_profile_from_bag, with_header_stamp)
from groot_common.messages import stamp_to_ns
from groot_common.runtime import describe, node_main
from groot_common.topics import import_message_type


SETTLE_S = 0.5
ONE_FRAME_INTERVAL_S = 0.05   # live loop of a bag holding one frame: the seam's interval (20 Hz)
LIVE_SLACK_S = 1.0
TIMER_PERIOD_S = 0.002


class BagPlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("bag_player")
        p = self.declare_parameter
        self.bag = Path(p("bag", "", describe("rosbag2 folder to play", read_only=True)).value)
        self.rate = p("rate", 1.0, describe("playback speed factor", min=0.01, max=100.0)).value
        self.loop = p("loop", False, describe("start again at the end")).value
        self.start_offset = p("start_offset", 0.0, describe("seconds into the bag to start at", min=0.0,
                                                            max=1e6)).value
        only = [t for t in p("topics", [""], describe("topics to play; empty = all")).value if t]
        self.lockstep_topic = p("lockstep_topic", "", describe(
            "wait for a message with each camera frame's stamp on this topic before the next frame; empty = "
            "recorded timing")).value
        self.lockstep_timeout = p("lockstep_timeout", 5.0, describe(
            "lockstep: give up waiting for a frame after this long (s) and continue", min=0.1, max=600.0)).value
        self.frame_topic = p("frame_topic", topics.CAMERA_COLOR.name, describe(
            "lockstep and live: the topic whose messages are the frames")).value
        self.preload = p("preload", False, describe(
            "read the bag into memory before playing (needs its size in RAM; reading never delays a message)",
            read_only=True)).value
        self.live = p("live", False, describe(
            "play as a live camera: stamped messages paced by their header stamps (scaled by rate) and restamped "
            "with the wall time they go out")).value
        wait_for = [t for t in p("wait_for_topics", [topics.CAMERA_COLOR.name], describe(
            "start only once each of these topics has a subscriber ('*' = every played topic); a topic the bag "
            "does not hold (a result a recorder keeps) counts subscribers other than this player")).value if t]
        self.wait_timeout = p("wait_timeout", 10.0, describe(
            "start anyway after waiting this long for subscribers (s)", min=0.0, max=600.0)).value
        if self.live and self.lockstep_topic:
            raise ValueError("bag_player: live paces frames by their stamps, lockstep by the graph's results; set "
                             "one of 'live' and 'lockstep_topic', not both")
        if not str(self.bag) or str(self.bag) == ".":
            raise ValueError("bag_player: parameter 'bag' is required (a rosbag2 folder)")
        self.topics = [t for t in bag_topics(self.bag) if not only or t.name in only]
        if not self.topics:
            raise BagError(f"bag {self.bag}: none of the requested topics {only} are in it")
        self.publishers_by_topic = {}
        self.latched = set()
        for t in self.topics:
            qos = qos_profile_from_bag(t.qos)
            if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                self.latched.add(t.name)
            self.publishers_by_topic[t.name] = self.create_publisher(import_message_type(t.type_name), t.name, qos)
        self.names = [t.name for t in self.topics]
        self.preloaded = list(iter_messages(self.bag, self.names)) if self.preload else None
        self.stamped = {t.name for t in self.topics if has_header(t.type_name)}
        # live: a pass's timeline — its first frame's recorded stamp and the monotonic / ROS time it is due at
        self.timeline: Optional[Tuple[int, float, int]] = None
        self.last_frame_due: Optional[Tuple[float, float]] = None   # live: (due, interval to the one before)
        self.played = 0
        self.loops = 0
        self.finished = Future() if not self.loop else None
        self.waiting_stamp: Optional[int] = None   # lockstep: frame whose result is awaited
        self.open_frame: Optional[int] = None      # lockstep: frame published, its companions still going out
        self.waiting_since = 0.0
        self.lockstep_seen: set = set()
        self.lockstep_subscription = None
        self.wait_for = [n for n in self.names if "*" in wait_for or n in wait_for]
        self.wait_for_downstream = [t for t in wait_for if t != "*" and t not in self.names]
        self.wait_started = time.monotonic()
        self.started = False
        self.matched_at = None
        self.timer = self.create_timer(TIMER_PERIOD_S, self.tick)
        self.get_logger().info(f"playing {self.bag} ({len(self.names)} topics, "
                               f"{'lockstep on ' + self.lockstep_topic if self.lockstep_topic else f'rate {self.rate:g}'})")

    def subscribe_lockstep(self) -> bool:
        """Subscribe the lockstep topic once a publisher shows its type; False while it is not there yet."""
        if self.lockstep_subscription is not None:
            return True
        for name, types in self.get_topic_names_and_types():
            if name == self.lockstep_topic:
                self.lockstep_subscription = self.create_subscription(
                    import_message_type(types[0]), self.lockstep_topic, self.on_lockstep, 10)
                return True
        return False

    def others_subscribe(self, topic: str) -> bool:
        """Whether a node other than this player subscribes ``topic`` (the lockstep subscription is ours)."""
        me = (self.get_name(), self.get_namespace())
        return any((i.node_name, i.node_namespace) != me for i in self.get_subscriptions_info_by_topic(topic))

    # --- playback --------------------------------------------------------------------------------------
    def start_pass(self) -> None:
        self.messages: Iterator[Tuple[str, str, int, bytes]] = (
            iter(self.preloaded) if self.preloaded is not None else iter_messages(self.bag, self.names))
        self.next_message = next(self.messages, None)
        if self.next_message is None:
            raise BagError(f"bag {self.bag}: no messages")
        self.bag_start = self.next_message[2]
        offset_ns = int(self.start_offset * 1e9)
        newest_latched: Dict[str, bytes] = {}
        while self.next_message is not None and self.next_message[2] < self.bag_start + offset_ns:
            if self.next_message[0] in self.latched:
                newest_latched[self.next_message[0]] = self.next_message[3]
            self.next_message = next(self.messages, None)
        self.wall_start = time.monotonic()
        self.pass_start = self.next_message[2] if self.next_message else self.bag_start
        if self.live:
            self.start_timeline()
        for topic, raw in newest_latched.items():
            self.publishers_by_topic[topic].publish(self.restamped(topic, raw) if self.live else bytes(raw))

    def start_timeline(self) -> None:
        """live: anchor this pass's first frame at now, or one frame interval after the last pass's last frame."""
        frames = (self.preloaded if self.preloaded is not None else iter_messages(self.bag, [self.frame_topic]))
        first = next((header_stamp_ns(raw) for topic, _, bag_time, raw in frames
                      if topic == self.frame_topic and bag_time >= self.pass_start), None)
        if first is None:
            raise BagError(f"bag {self.bag}: live playback needs frames on {self.frame_topic}; it has none")
        now = time.monotonic()
        due = now if self.last_frame_due is None else sum(self.last_frame_due)
        self.timeline = (first, due, self.get_clock().now().nanoseconds + int((due - now) * 1e9))

    def live_offset_ns(self, topic: str, raw) -> Optional[int]:
        """live: a message's place on the pass's timeline (recorded stamp − first frame's, ns, scaled by rate);
        None for a message without a stamp or with one off the camera's timeline."""
        if topic not in self.stamped:
            return None
        offset = header_stamp_ns(raw) - self.timeline[0]
        return int(offset / self.rate) if offset >= -LIVE_SLACK_S * 1e9 else None

    def restamped(self, topic: str, raw) -> bytes:
        """live: ``raw`` stamped with the wall time its stamp comes due (off the timeline: now)."""
        if topic not in self.stamped:
            return bytes(raw)
        offset = self.live_offset_ns(topic, raw)
        stamp = self.get_clock().now().nanoseconds if offset is None else self.timeline[2] + offset
        return with_header_stamp(raw, max(0, stamp))

    def ready(self) -> bool:
        waiting = [n for n in self.wait_for if self.publishers_by_topic[n].get_subscription_count() == 0]
        waiting += [t for t in self.wait_for_downstream if not self.others_subscribe(t)]
        if self.lockstep_topic and not self.subscribe_lockstep():
            waiting.append(f"(a publisher of {self.lockstep_topic})")
        elif self.lockstep_subscription is not None and self.lockstep_subscription.get_publisher_count() == 0:
            waiting.append(f"(matching {self.lockstep_topic})")
        if not waiting:
            # Matching is reported before the data path is open: best-effort samples sent at once are lost
            # (measured in bench/transport_bench.py), so playback starts a moment later.
            if self.matched_at is None:
                self.matched_at = time.monotonic()
            return time.monotonic() - self.matched_at >= SETTLE_S
        if time.monotonic() - self.wait_started > self.wait_timeout:
            self.get_logger().warning(f"no subscriber on {waiting} after {self.wait_timeout:g} s: playing anyway")
            return True
        return False

    def tick(self) -> None:
        try:
            if not self.started:
                if not self.ready():
                    return
                self.started = True
                self.start_pass()
            self.play_due()
        except BagError as error:
            self.get_logger().error(str(error))
            if self.finished is not None and not self.finished.done():
                self.finished.set_result(1)
            self.timer.cancel()

    def play_due(self) -> None:
        if self.waiting_stamp is not None:
            if self.waiting_stamp in self.lockstep_seen:
                self.lockstep_seen.discard(self.waiting_stamp)
                self.waiting_stamp = None
            elif time.monotonic() - self.waiting_since > self.lockstep_timeout:
                self.get_logger().warning(f"lockstep: nothing on {self.lockstep_topic} for frame stamp "
                                          f"{self.waiting_stamp} within {self.lockstep_timeout:g} s; continuing")
                self.waiting_stamp = None
            else:
                return
        while self.next_message is not None:
            topic, _, timestamp, raw = self.next_message
            if self.lockstep_topic and topic == self.frame_topic and self.open_frame is not None:
                self.wait_for_frame()  # the previous frame and its depth/info are out: wait for its result
                return
            if not self.lockstep_topic:
                if self.live:
                    offset = self.live_offset_ns(topic, raw)
                    due = float("-inf") if offset is None else self.timeline[1] + offset / 1e9
                else:
                    due = self.wall_start + (timestamp - self.pass_start) / 1e9 / self.rate
                wait = due - time.monotonic()
                if wait > 0:
                    if not (self.live and wait < TIMER_PERIOD_S):
                        return
                    time.sleep(wait)   # live: out on time, not at the next tick (the node has nothing else to do)
                if self.live and topic == self.frame_topic:
                    previous = self.last_frame_due
                    self.last_frame_due = (due, due - previous[0] if previous and due > previous[0]
                                           else ONE_FRAME_INTERVAL_S)
            if self.live:
                raw = self.restamped(topic, raw)
            self.publishers_by_topic[topic].publish(bytes(raw))
            self.played += 1
            self.next_message = next(self.messages, None)
            if self.lockstep_topic and topic == self.frame_topic:
                self.open_frame = header_stamp_ns(raw)
        if self.open_frame is not None:
            self.wait_for_frame()
            return
        if self.loop:
            self.loops += 1
            self.start_pass()
        elif self.finished is not None and not self.finished.done():
            self.get_logger().info(f"done: {self.played} messages played")
            self.finished.set_result(0)

    def wait_for_frame(self) -> None:
        self.waiting_stamp, self.open_frame = self.open_frame, None
        self.waiting_since = time.monotonic()

    def on_lockstep(self, msg) -> None:
        self.lockstep_seen.add(stamp_to_ns(msg.header.stamp))
        if len(self.lockstep_seen) > 100:
            self.lockstep_seen = set(sorted(self.lockstep_seen)[-50:])


main = node_main(BagPlayerNode)

if __name__ == "__main__":
    main()
