"""Episode-split recording of serialized messages into rosbag2 bags (the recorder node's core; no ROS).

Messages from different topics may arrive in any order around an episode boundary, so stamped messages are
routed by their ``header.stamp``, not by arrival: an episode owns the stamps from its start event's
``stamp_ns`` to its end event's. A bag stays open for ``close_grace_s`` after its end event to take late
arrivals; messages stamped after the end wait in a bounded buffer for the next episode. Unstamped messages
(the gripper command, the events themselves) go to the bag open when they arrive, or else to the
episode that just ended. The newest message of each
latched topic (extrinsics) is written into every new bag, so each episode bag is complete on its own.

Nothing is lost silently (docs/safety.md): open bags are flushed to their files every ``flush_period_s``, so a
recorder killed outright leaves at most that much unwritten and ``groot_bag recover`` rebuilds the bag; a recorder
stopped (SIGINT/SIGTERM) in the middle of an episode closes its bag with an end event marked ``interrupted``, which
``groot_bag2dataset`` leaves out of training sets by default.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Deque, Dict, List, Optional, Tuple

from groot_common.bags import BagError, BagWriter, deserialize, has_header, header_stamp_ns, serialize_string
from groot_common.messages import episode_event

LOG = logging.getLogger("groot.recorder")
EPISODE_TOPIC = "/groot/episode"


@dataclass
class TopicInfo:
    type_name: str
    qos: object          # rosbags Qos
    latched: bool
    stamped: bool = field(init=False)

    def __post_init__(self) -> None:
        self.stamped = has_header(self.type_name)


@dataclass
class OpenBag:
    writer: BagWriter
    start_ns: int
    episode_id: str = ""
    end_ns: Optional[int] = None       # set by the end event
    closing_at: Optional[float] = None  # receive time (s) after which the bag is closed


class EpisodeRecorder:
    def __init__(self, output_dir: Path, *, split_on_episode: bool = True, bag_name: str = "recording",
                 close_grace_s: float = 0.3, buffer_size: int = 200, flush_period_s: float = 0.5) -> None:
        self.output_dir = Path(output_dir)
        try:
            self.output_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise BagError(f"recorder output folder {self.output_dir}: cannot create ({error})") from error
        self.split = split_on_episode
        self.close_grace_s = close_grace_s
        self.flush_period_s = flush_period_s
        self.flushed_at = 0.0
        self.topics: Dict[str, TopicInfo] = {}
        self.latched_cache: Dict[str, Tuple[int, bytes]] = {}
        self.pending: Deque[Tuple[str, int, bytes, Optional[int]]] = deque(maxlen=buffer_size)
        self.current: Optional[OpenBag] = None
        self.closing: List[OpenBag] = []
        self.written: List[Path] = []
        self.on_bag_closed: Optional[Callable[[Path, Dict[str, int]], None]] = None
        if not self.split:
            self.current = OpenBag(self._new_writer(bag_name), start_ns=-1)

    def add_topic(self, topic: str, type_name: str, qos, latched: bool) -> None:
        self.topics[topic] = TopicInfo(type_name, qos, latched)
        for bag in self._open_bags():
            bag.writer.add_topic(topic, type_name, qos)

    def _open_bags(self) -> List[OpenBag]:
        return ([self.current] if self.current else []) + self.closing

    def _new_writer(self, name: str) -> BagWriter:
        path = self.output_dir / name
        suffix = 1
        while path.exists():
            path = self.output_dir / f"{name}_{suffix}"
            suffix += 1
        writer = BagWriter(path)
        for topic, info in self.topics.items():
            writer.add_topic(topic, info.type_name, info.qos)
        LOG.debug("bag opened: %s", path)
        return writer

    # --- the stream ----------------------------------------------------------------------------------
    def record(self, topic: str, receive_ns: int, raw: bytes, now_s: float) -> None:
        """Route one serialized message; ``receive_ns`` is its bag timestamp, ``now_s`` a monotonic clock."""
        info = self.topics[topic]
        stamp = header_stamp_ns(raw) if info.stamped else None
        if info.latched and topic != EPISODE_TOPIC:
            self.latched_cache[topic] = (receive_ns, raw)
        if topic == EPISODE_TOPIC and self.split:
            self._on_episode(receive_ns, raw, now_s)
        else:
            bag = self._bag_for(stamp)
            if bag is not None:
                bag.writer.write(topic, receive_ns, raw)
            elif self.split:
                self.pending.append((topic, receive_ns, raw, stamp))
        self.expire(now_s)

    def _bag_for(self, stamp: Optional[int]) -> Optional[OpenBag]:
        if stamp is None:  # unstamped (gripper command): the open episode, else the one just ended
            return self.current if self.current is not None else (self.closing[-1] if self.closing else None)
        for bag in self.closing:
            if bag.end_ns is not None and stamp <= bag.end_ns:
                return bag
        if self.current is not None and stamp >= self.current.start_ns:
            return self.current
        return None

    def _on_episode(self, receive_ns: int, raw: bytes, now_s: float) -> None:
        text = deserialize(raw, "std_msgs/msg/String").data
        info = episode_event(text)
        try:
            event, stamp = (info.get("event"), int(info.get("stamp_ns", 0))) if info is not None else (None, 0)
        except (TypeError, ValueError):
            event, stamp = None, 0
        if event not in ("start", "end"):
            # Unreadable or unknown: it splits nothing, but it is kept (the bag open now, else the one that just ended).
            LOG.warning("%s: not a start/end event (%r); recorded without splitting", EPISODE_TOPIC, text[:80])
            bag = self._bag_for(None)
            if bag is not None:
                bag.writer.write(EPISODE_TOPIC, receive_ns, raw)
            return
        if event == "start":
            if self.current is not None:  # a start without an end: close what was open
                self._begin_closing(self.current, stamp - 1, now_s)
            episode_id = str(info.get("episode_id") or "episode")
            self.current = OpenBag(self._new_writer(episode_id), start_ns=stamp, episode_id=episode_id)
            for topic, (cached_ns, cached_raw) in self.latched_cache.items():
                self.current.writer.write(topic, cached_ns, cached_raw)
            self.current.writer.write(EPISODE_TOPIC, receive_ns, raw)
            waiting, self.pending = list(self.pending), deque(maxlen=self.pending.maxlen)
            for topic, ns, message, message_stamp in waiting:
                if message_stamp is not None and message_stamp >= stamp and not self.topics[topic].latched:
                    self.current.writer.write(topic, ns, message)
        elif event == "end":
            episode_id = str(info.get("episode_id") or "episode")
            ended = [b for b in self.closing if b.episode_id == episode_id]
            if ended:  # its successor's start came first: the bag is already closing, fix its window
                ended[0].end_ns = stamp
                ended[0].writer.write(EPISODE_TOPIC, receive_ns, raw)
            elif self.current is not None:
                self.current.writer.write(EPISODE_TOPIC, receive_ns, raw)
                self._begin_closing(self.current, stamp, now_s)
                self.current = None

    def _begin_closing(self, bag: OpenBag, end_ns: int, now_s: float) -> None:
        bag.end_ns, bag.closing_at = end_ns, now_s + self.close_grace_s
        self.closing.append(bag)

    def expire(self, now_s: float) -> None:
        """Close bags whose grace period is over, and flush the open ones every ``flush_period_s`` (call
        periodically too, not only on messages)."""
        for bag in [b for b in self.closing if b.closing_at is not None and now_s >= b.closing_at]:
            self.closing.remove(bag)
            self._close(bag)
        if now_s - self.flushed_at >= self.flush_period_s:
            self.flushed_at = now_s
            for bag in self._open_bags():
                bag.writer.flush()

    def _close(self, bag: OpenBag) -> None:
        bag.writer.close()
        self.written.append(bag.writer.path)
        LOG.debug("bag closed: %s (%d messages)", bag.writer.path, sum(bag.writer.counts.values()))
        if self.on_bag_closed is not None:
            self.on_bag_closed(bag.writer.path, dict(bag.writer.counts))

    def close(self) -> None:
        """Close every open bag now (shutdown, SIGINT/SIGTERM): each keeps what it received and stays readable;
        an episode still open gets an end event marked interrupted (it did not end, so it is no demonstration)."""
        errors = []
        if self.split and self.current is not None:
            event = {"event": "end", "episode_id": self.current.episode_id, "interrupted": True,
                     "reason": "the recorder stopped before the episode ended"}
            try:
                self.current.writer.write(EPISODE_TOPIC, time.time_ns(), serialize_string(json.dumps(event)))
            except BagError as error:
                errors.append(str(error))
        for bag in self._open_bags():
            try:
                self._close(bag)
            except BagError as error:
                errors.append(str(error))
        self.current, self.closing = None, []
        if errors:
            raise BagError("; ".join(errors))
