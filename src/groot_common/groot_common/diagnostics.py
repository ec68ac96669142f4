"""``/diagnostics`` for the perception nodes' stamp matching: every dropped or out-of-order frame is logged
(throttled) and counted, so a stalled stream shows where it stalled instead of going silent."""

from __future__ import annotations

from typing import Callable, Dict, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile

from groot_common.sync import FUTURE, RESTART, StampSynchronizer

DIAGNOSTICS_TOPIC = "/diagnostics"
THROTTLE_S = 2.0


def diagnostic_array(status, stamp) -> DiagnosticArray:
    """One DiagnosticStatus, or a list of them, in one message."""
    array = DiagnosticArray(status=list(status) if isinstance(status, (list, tuple)) else [status])
    array.header.stamp = stamp
    return array


class SyncMonitor:
    """A node's stamp synchronizer, watched: drops logged by kind and stream, counts on ``/diagnostics`` at 1 Hz
    (WARN while frames were dropped in the last second)."""

    def __init__(self, node, streams: Sequence[str], slop: float, on_match: Callable[..., None], *,
                 queue_size: int = 4, future_tolerance_s: float = 0.1, topics: Dict[str, str] = None) -> None:
        self.node = node
        self.topics = dict(topics or {})
        self.sync = StampSynchronizer(streams, slop=slop, queue_size=queue_size, on_match=on_match,
                                      clock=lambda: node.get_clock().now().nanoseconds,
                                      future_tolerance_s=future_tolerance_s, on_drop=self.on_drop)
        self.publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(depth=10))
        self._reported = self.sync.stats.as_dict()
        node.create_timer(1.0, self.publish)

    def header_callback(self, stream: str):
        return self.sync.header_callback(stream)

    def on_drop(self, kind: str, stream: str, stamp_ns: int) -> None:
        where = self.topics.get(stream, stream)
        logger = self.node.get_logger()
        if kind == FUTURE:
            logger.warning(f"{where}: frame stamped {stamp_ns} is ahead of this clock by more than "
                           f"{self.sync.future_tolerance_ns / 1e6:.0f} ms: dropped (is the source's clock "
                           "synchronized?)", throttle_duration_sec=THROTTLE_S)
        elif kind == RESTART:
            logger.warning(f"{where}: stamps jumped back (the source restarted or its clock stepped): matching starts "
                           "over", throttle_duration_sec=THROTTLE_S)
        else:
            logger.warning(f"{where}: frame stamped {stamp_ns} is {kind} (not newer than the last one): dropped",
                           throttle_duration_sec=THROTTLE_S)

    def publish(self) -> None:
        counts = self.sync.stats.as_dict()
        dropped = {k: v - self._reported.get(k, 0) for k, v in counts.items() if k != "matched"}
        self._reported = counts
        status = DiagnosticStatus(name=f"{self.node.get_name()}: stamp sync")
        if any(dropped.values()):
            status.level = DiagnosticStatus.WARN
            status.message = "dropped " + ", ".join(f"{v} {k}" for k, v in dropped.items() if v)
        else:
            status.level, status.message = DiagnosticStatus.OK, "matching"
        status.values = [KeyValue(key=k, value=str(v)) for k, v in counts.items()]
        self.publisher.publish(diagnostic_array(status, self.node.get_clock().now().to_msg()))
