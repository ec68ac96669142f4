"""rosbag2 (MCAP, ``metadata.yaml``) reading and writing through ``rosbags`` — no ``rosbag2_py`` on PyPI.

Messages stay serialized CDR bytes end to end (the recorder writes what DDS delivered, the player publishes
those bytes), so a recorded and replayed message is byte-identical. :func:`deserialize` gives ``rosbags``
dataclasses, which the conversions in :mod:`groot_common.messages` accept like rclpy messages.
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.storage_mcap import decompress, get_qos
from rosbags.rosbag2.writer import StoragePlugin
from rosbags.typesys import Stores, get_typestore

from groot_common.messages import episode_event

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_ZERO = QosTime(sec=0, nsec=0)


class BagError(RuntimeError):
    """A bag could not be written or read; the message names the bag and what went wrong."""


def bag_qos(reliable: bool, transient_local: bool = False, depth: int = 10) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=int(depth),
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               deadline=_ZERO, lifespan=_ZERO, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_ZERO, avoid_ros_namespace_conventions=False)


def qos_profile_from_bag(qos: Optional[Qos], default_depth: int = 10):
    """The rclpy ``QoSProfile`` a player offers for a recorded topic (reliability and durability mirrored)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if qos is None:
        return QoSProfile(depth=default_depth)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(int(qos.depth), 1) if qos.depth else default_depth,
        reliability=(ReliabilityPolicy.BEST_EFFORT if qos.reliability == QosReliability.BEST_EFFORT
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if qos.durability == QosDurability.TRANSIENT_LOCAL
                    else DurabilityPolicy.VOLATILE))


class BagWriter:
    """One rosbag2 MCAP bag. ``close()`` writes ``metadata.yaml``; a bag without it is not finished, and
    :func:`recover_bag` rebuilds it from what reached the file (:meth:`flush` puts everything written so far there:
    the MCAP writer otherwise keeps up to 1 MiB of messages in memory)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag {self.path}: already exists, refusing to overwrite")
        if not self.path.parent.is_dir():
            raise BagError(f"bag {self.path}: output folder {self.path.parent} does not exist")
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except (OSError, Exception) as error:  # rosbags raises its own WriterError as well as OSError
            raise BagError(f"bag {self.path}: cannot create ({error})") from error
        self._connections: Dict[str, object] = {}
        self.counts: Dict[str, int] = {}
        self.closed = False

    def add_topic(self, topic: str, type_name: str, qos: Qos) -> None:
        if topic in self._connections:
            return
        try:
            self._connections[topic] = self._writer.add_connection(topic, type_name, typestore=TYPESTORE,
                                                                   offered_qos_profiles=[qos])
        except Exception as error:
            raise BagError(f"bag {self.path}: cannot add topic {topic} of type {type_name} ({error})") from error
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, timestamp_ns: int, data) -> None:
        try:
            self._writer.write(self._connections[topic], int(timestamp_ns), data)
        except KeyError:
            raise BagError(f"bag {self.path}: topic {topic} was not added") from None
        except OSError as error:  # full disk, removed folder, ...
            raise BagError(f"bag {self.path}: write failed on {topic} ({error})") from error
        self.counts[topic] += 1

    def flush(self) -> None:
        """Everything written so far into the file (a complete MCAP chunk), so a killed process loses nothing
        before this call. Uses the pinned rosbags' MCAP storage writer (its chunk is otherwise flushed at 1 MiB)."""
        storage = getattr(self._writer, "storage", None)
        try:
            if storage is not None and storage.chunk.bio.tell():
                storage.close_chunk()
            if storage is not None:
                storage.bio.flush()
        except OSError as error:
            raise BagError(f"bag {self.path}: flushing failed ({error})") from error

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.close()
        except OSError as error:
            raise BagError(f"bag {self.path}: closing failed, metadata.yaml not written ({error})") from error


@dataclass(frozen=True)
class BagTopic:
    name: str
    type_name: str
    count: int
    qos: Optional[Qos]


def open_bag(path: Path) -> Reader:
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path}: not found")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError(f"bag {path}: no metadata.yaml (recording interrupted before the bag was closed?)")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as error:
        raise BagError(f"bag {path}: unreadable ({error})") from error
    return reader


def bag_topics(path: Path) -> List[BagTopic]:
    reader = open_bag(path)
    try:
        return [BagTopic(c.topic, c.msgtype, c.msgcount,
                         c.ext.offered_qos_profiles[0] if getattr(c.ext, "offered_qos_profiles", None) else None)
                for c in reader.connections]
    finally:
        reader.close()


def iter_messages(path: Path, topics: Optional[Sequence[str]] = None) -> Iterator[Tuple[str, str, int, bytes]]:
    """(topic, type name, bag timestamp ns, raw CDR bytes) in timestamp order; a truncated bag raises BagError."""
    reader = open_bag(path)
    try:
        connections = [c for c in reader.connections if topics is None or c.topic in topics]
        try:
            for connection, timestamp, raw in reader.messages(connections=connections):
                yield connection.topic, connection.msgtype, timestamp, raw
        except Exception as error:
            raise BagError(f"bag {path}: corrupt or truncated ({type(error).__name__}: {error})") from error
    finally:
        reader.close()


def deserialize(raw: bytes, type_name: str):
    return TYPESTORE.deserialize_cdr(raw, type_name)


def serialize_string(text: str) -> bytes:
    """A ``std_msgs/String`` as CDR bytes (what the recorder writes for an event it adds itself)."""
    return bytes(TYPESTORE.serialize_cdr(TYPESTORE.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))


@dataclass
class Recovery:
    bag: Path
    messages: int
    topics: Dict[str, int]
    lost_bytes: int          # a record cut off by the crash, at the end of the file
    partial: Path            # the original file, kept beside the rebuilt bag
    marked_interrupted: bool  # an episode that started and never ended got an end event marked interrupted


def _mcap_records(data: bytes, start: int):
    """(opcode, payload) of each complete MCAP record from ``start``; stops at the first one cut off."""
    position = start
    while position + 9 <= len(data):
        opcode = data[position]
        length = int.from_bytes(data[position + 1:position + 9], "little")
        end = position + 9 + length
        if end > len(data):
            return
        yield opcode, data[position + 9:end]
        position = end
    return


def recover_bag(path: Path, episode_topic: str = "/groot/episode") -> Recovery:
    """Rebuild a bag whose writer died before closing it (no ``metadata.yaml``, no MCAP summary): every complete
    message record in the file is written into a new, closed bag at ``path``; the original file is kept as
    ``<name>.mcap.partial``. An episode whose start event (on ``episode_topic``) is there and whose end event is
    not gets an end event marked ``interrupted``. Refuses a bag that is complete already or holds no MCAP file."""
    path = Path(path)
    if (path / "metadata.yaml").is_file():
        raise BagError(f"bag {path}: complete already (it has metadata.yaml); nothing to recover")
    files = sorted(path.glob("*.mcap")) if path.is_dir() else []
    if not files:
        raise BagError(f"bag {path}: no .mcap file to recover from")
    data = files[0].read_bytes()
    magic = b"\x89MCAP0\r\n"
    if not data.startswith(magic):
        raise BagError(f"bag {path}: {files[0].name} is not an MCAP file")
    schemas: Dict[int, str] = {}
    channels: Dict[int, Tuple[str, str, bytes]] = {}    # id -> (topic, type name, metadata)
    messages: List[Tuple[int, int, bytes]] = []         # (channel, log time, data)
    last_end = len(magic)

    def read_string(stream) -> str:
        return stream.read(int.from_bytes(stream.read(4), "little")).decode()

    def visit(records) -> None:
        for opcode, payload in records:
            stream = io.BytesIO(payload)
            if opcode == 0x03:    # schema
                key = int.from_bytes(stream.read(2), "little")
                schemas[key] = read_string(stream)
            elif opcode == 0x04:  # channel
                key = int.from_bytes(stream.read(2), "little")
                schema = int.from_bytes(stream.read(2), "little")
                topic, _encoding = read_string(stream), read_string(stream)
                metadata = stream.read(int.from_bytes(stream.read(4), "little"))
                channels[key] = (topic, schemas.get(schema, ""), metadata)
            elif opcode == 0x05:  # message
                channel = int.from_bytes(payload[0:2], "little")
                messages.append((channel, int.from_bytes(payload[6:14], "little"), payload[22:]))
            elif opcode == 0x06:  # chunk
                uncompressed = int.from_bytes(payload[16:24], "little")
                crc = int.from_bytes(payload[24:28], "little")
                stream.seek(28)
                compression = read_string(stream)
                size = int.from_bytes(stream.read(8), "little")
                body = decompress(stream.read(size), compression, uncompressed, crc)
                visit(_mcap_records(body, 0))

    header = next(_mcap_records(data, len(magic)), None)
    if header is None or header[0] != 0x01:
        raise BagError(f"bag {path}: {files[0].name} has no MCAP header record")
    position = len(magic) + 9 + len(header[1])
    for opcode, payload in _mcap_records(data, position):
        visit([(opcode, payload)])
        position += 9 + len(payload)
        last_end = position
    partial = files[0].with_suffix(".mcap.partial")
    files[0].rename(partial)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    temporary = staging / path.name   # the same name, so metadata.yaml names the file it will have
    writer = BagWriter(temporary)
    counts: Dict[str, int] = {}
    try:
        for channel, (topic, type_name, metadata) in channels.items():
            qos = get_qos(metadata) if metadata else []
            writer.add_topic(topic, type_name, qos[0] if qos else bag_qos(True))
        events = []
        for channel, stamp, raw in sorted(messages, key=lambda m: m[1]):
            if channel in channels:
                topic = channels[channel][0]
                writer.write(topic, stamp, raw)
                counts[topic] = counts.get(topic, 0) + 1
                if topic == episode_topic:
                    events.append(episode_event(deserialize(raw, "std_msgs/msg/String").data) or {})
        starts = [e for e in events if e.get("event") == "start"]
        marked = bool(starts) and not any(e.get("event") == "end" for e in events)
        if marked:
            end = {"event": "end", "episode_id": starts[-1].get("episode_id", ""), "interrupted": True,
                   "reason": "recovered after the recorder died before the episode ended"}
            last = max((m[1] for m in messages), default=0)
            writer.write(episode_topic, last + 1, serialize_string(json.dumps(end)))
        writer.close()
    except BaseException:
        partial.rename(files[0])
        shutil.rmtree(staging, ignore_errors=True)
        raise
    for rebuilt in temporary.iterdir():
        rebuilt.rename(path / rebuilt.name)
    shutil.rmtree(staging)
    return Recovery(path, sum(counts.values()), counts, len(data) - last_end, partial, marked)



def has_header(type_name: str) -> bool:
    """Whether a message type starts with a ``std_msgs/Header`` (then :func:`header_stamp_ns` applies)."""
    try:
        first = TYPESTORE.fielddefs[type_name][1][0]
    except (KeyError, IndexError):
        return False
    return first[0] == "header" and first[1][1] == "std_msgs/msg/Header"


def header_stamp_ns(raw) -> int:
    """``header.stamp`` of a serialized message whose first field is a Header, without deserializing it.

    CDR: a 4-byte encapsulation (byte 1 = 0 big / 1 little endian), then ``int32 sec``, ``uint32 nanosec``.
    """
    data = memoryview(raw)
    if len(data) < 12:
        raise BagError(f"serialized message of {len(data)} bytes: too short for a header stamp")
    order = "little" if data[1] & 1 else "big"
    sec = int.from_bytes(data[4:8], order, signed=True)
    nanosec = int.from_bytes(data[8:12], order)
    return sec * 1_000_000_000 + nanosec


def with_header_stamp(raw, stamp_ns: int) -> bytes:
    """A copy of a serialized message whose first field is a Header, with ``header.stamp`` set to ``stamp_ns``
    (the same CDR layout as :func:`header_stamp_ns`; the rest of the bytes are untouched)."""
    data = bytearray(raw)
    if len(data) < 12:
        raise BagError(f"serialized message of {len(data)} bytes: too short for a header stamp")
    if stamp_ns < 0:
        raise BagError(f"stamp {stamp_ns} ns: a header stamp must not be negative")
    order = "little" if data[1] & 1 else "big"
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    data[4:8] = sec.to_bytes(4, order, signed=True)
    data[8:12] = nanosec.to_bytes(4, order)
    return bytes(data)
