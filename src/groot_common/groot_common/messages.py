"""ROS message ⇄ numpy conversion: the only module that touches message bytes (docs/architecture.md).

Reads are duck-typed: they accept rclpy messages and the dataclasses a ``rosbags`` reader yields alike, so
the live graph and the offline bag tools share one conversion. Reads of image and cloud data are zero-copy
views of ``msg.data`` where the layout allows; writes always go through ``ndarray.tobytes()`` (assigning an
ndarray to ``msg.data`` converts element-wise, ~50 ms for a 640×480 image).

Every malformed message is rejected with a ``ValueError`` naming the message, the field and what was
expected; pass ``source`` (usually the topic) so the message says where it came from.
"""

from __future__ import annotations

import sys
from typing import Optional, Sequence, Tuple

import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_common.transforms import check_rigid, make_transform, matrix_to_quaternion

NATIVE_BIG_ENDIAN = sys.byteorder == "big"

#: encoding → (numpy dtype, channels). ``8UC1``/``mono16`` are the aliases drivers use for mono8/16UC1.
IMAGE_ENCODINGS = {
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "mono8": (np.dtype(np.uint8), 1),
    "8UC1": (np.dtype(np.uint8), 1),
    "16UC1": (np.dtype(np.uint16), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "32FC1": (np.dtype(np.float32), 1),
}

#: The ``/groot/object_points`` layout (docs/architecture.md): x, y, z float32 then the object id, padded to 16 bytes.
OBJECT_POINT_DTYPE = np.dtype({"names": ["x", "y", "z", "object"],
                               "formats": [np.float32, np.float32, np.float32, np.uint8],
                               "offsets": [0, 4, 8, 12], "itemsize": 16})

# sensor_msgs/PointField datatype codes.
POINT_FIELD_DTYPES = {1: np.int8, 2: np.uint8, 3: np.int16, 4: np.uint16, 5: np.int32, 6: np.uint32,
                      7: np.float32, 8: np.float64}
POINT_FIELD_CODES = {np.dtype(v): k for k, v in POINT_FIELD_DTYPES.items()}


def _where(kind: str, source: Optional[str]) -> str:
    return f"{kind} on {source}" if source else kind


# --- time and headers -----------------------------------------------------------------------------------

def episode_event(data: str) -> Optional[dict]:
    """A ``/groot/episode`` event (the JSON object in the String's ``data``); None for unreadable text."""
    import json
    try:
        info = json.loads(data)
    except ValueError:
        return None
    return info if isinstance(info, dict) else None


def new_episode_id(data: str, current: Optional[str]) -> Optional[str]:
    """The id of a ``/groot/episode`` "start" event (JSON in ``data``) for an episode other than ``current``;
    None for any other event, the same episode again (a latched re-delivery) or unreadable text."""
    info = episode_event(data)
    if info is None or info.get("event") != "start" or info.get("episode_id") == current:
        return None
    return info.get("episode_id")


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` (or anything with ``sec`` and ``nanosec``) → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"stamp: expected a non-negative time in nanoseconds, got {ns}")
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(stamp_ns: int, frame_id: str):
    from std_msgs.msg import Header
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


# --- sensor_msgs/Image ----------------------------------------------------------------------------------

def color_image_to_rgb(msg, *, source: Optional[str] = None) -> np.ndarray:
    """A color ``sensor_msgs/Image`` (rgb8 or bgr8) → (H, W, 3) uint8 RGB (a view; bgr8 reversed, not copied)."""
    color = image_to_array(msg, source=source, expected_encodings=("rgb8", "bgr8"))
    return color[:, :, ::-1] if msg.encoding == "bgr8" else color


def image_to_array(msg, *, source: Optional[str] = None, expected_encodings: Optional[Sequence[str]] = None
                   ) -> np.ndarray:
    """``sensor_msgs/Image`` → (H, W) or (H, W, C) array in native byte order.

    A zero-copy view of ``msg.data`` for native-endian data (padded rows become a strided view); a copy when
    the message is big-endian. Channels are returned as stored (a bgr8 image stays BGR).
    """
    what = _where("Image", source)
    encoding = msg.encoding
    if expected_encodings is not None and encoding not in expected_encodings:
        raise ValueError(f"{what}: expected encoding {' or '.join(expected_encodings)}, got {encoding!r}")
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f"{what}: unknown encoding {encoding!r}, expected one of {', '.join(IMAGE_ENCODINGS)}")
    dtype, channels = IMAGE_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ValueError(f"{what}: expected positive height and width, got {height}x{width}")
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ValueError(f"{what}: step {step} is shorter than a row: expected step >= width*channels*"
                         f"bytes = {row_bytes} for {encoding}")
    if step % dtype.itemsize:
        raise ValueError(f"{what}: step {step} is not a multiple of the {dtype.itemsize}-byte {encoding} "
                         f"element size")
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    if buffer.size != height * step:
        raise ValueError(f"{what}: data has {buffer.size} bytes, expected height*step = {height}*{step} = "
                         f"{height * step}")
    big_endian = bool(msg.is_bigendian) and dtype.itemsize > 1
    stored = dtype.newbyteorder(">" if big_endian else "<") if dtype.itemsize > 1 else dtype
    shape = (height, width, channels)
    strides = (step, channels * dtype.itemsize, dtype.itemsize)
    array = np.ndarray(shape=shape, dtype=stored, buffer=buffer, strides=strides)
    if stored.byteorder not in ("=", "|") and (stored.byteorder == ">") != NATIVE_BIG_ENDIAN:
        array = array.astype(dtype)  # swap to native order: one copy
    return array[:, :, 0] if channels == 1 else array


def array_to_image(array: np.ndarray, encoding: str, *, header=None, stamp_ns: int = 0, frame_id: str = ""):
    """(H, W) or (H, W, C) array → ``sensor_msgs/Image`` with a packed ``step`` and native byte order."""
    from sensor_msgs.msg import Image
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(f"image encoding {encoding!r}: expected one of {', '.join(IMAGE_ENCODINGS)}")
    dtype, channels = IMAGE_ENCODINGS[encoding]
    a = np.asarray(array)
    expected_shape = "(H, W)" if channels == 1 else f"(H, W, {channels})"
    if a.dtype != dtype:
        raise ValueError(f"image for {encoding}: expected dtype {dtype}, got {a.dtype}")
    if channels == 1 and a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if (channels == 1 and a.ndim != 2) or (channels > 1 and (a.ndim != 3 or a.shape[2] != channels)):
        raise ValueError(f"image for {encoding}: expected shape {expected_shape}, got {a.shape}")
    msg = Image()
    msg.header = header if header is not None else make_header(stamp_ns, frame_id)
    msg.height, msg.width = int(a.shape[0]), int(a.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = int(NATIVE_BIG_ENDIAN)
    msg.step = msg.width * channels * dtype.itemsize
    msg.data = np.ascontiguousarray(a).tobytes()
    return msg


def depth_to_metres(depth: np.ndarray, encoding: str, *, source: Optional[str] = None) -> np.ndarray:
    """Depth image → float32 metres with NaN for invalid pixels (16UC1 mm with 0 = invalid, or 32FC1 m)."""
    if encoding in ("16UC1", "mono16"):
        metres = depth.astype(np.float32) * np.float32(1e-3)
        metres[depth == 0] = np.nan
        return metres
    if encoding == "32FC1":
        metres = np.array(depth, dtype=np.float32, copy=True)
        metres[~np.isfinite(metres) | (metres <= 0)] = np.nan
        return metres
    raise ValueError(f"{_where('depth image', source)}: expected encoding 16UC1 or 32FC1, got {encoding!r}")


# --- sensor_msgs/CameraInfo -----------------------------------------------------------------------------

def camera_info_to_intrinsics(msg, *, source: Optional[str] = None) -> CameraIntrinsics:
    what = _where("CameraInfo", source)
    k = np.asarray(msg.k, dtype=np.float64)
    if k.size != 9:
        raise ValueError(f"{what}: k has {k.size} values, expected 9")
    try:
        return CameraIntrinsics(int(msg.width), int(msg.height), k.reshape(3, 3), msg.distortion_model,
                                tuple(float(x) for x in msg.d))
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from None


def intrinsics_to_camera_info(intrinsics: CameraIntrinsics, *, header=None, stamp_ns: int = 0,
                              frame_id: str = ""):
    from sensor_msgs.msg import CameraInfo
    msg = CameraInfo()
    msg.header = header if header is not None else make_header(stamp_ns, frame_id)
    msg.width, msg.height = intrinsics.width, intrinsics.height
    msg.distortion_model = intrinsics.distortion_model
    msg.d = [float(x) for x in intrinsics.d]
    msg.k = intrinsics.k.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    p = np.zeros((3, 4))
    p[:, :3] = intrinsics.k
    msg.p = p.reshape(-1).tolist()
    return msg


# --- geometry_msgs/TransformStamped ---------------------------------------------------------------------

def transform_to_matrix(msg, *, source: Optional[str] = None) -> Tuple[np.ndarray, str, str]:
    """``TransformStamped`` → (4×4 ``T_parent_child``, parent frame, child frame)."""
    what = _where("TransformStamped", source)
    t, r = msg.transform.translation, msg.transform.rotation
    if not msg.header.frame_id or not msg.child_frame_id:
        raise ValueError(f"{what}: expected header.frame_id (parent) and child_frame_id, got "
                         f"{msg.header.frame_id!r} and {msg.child_frame_id!r}")
    try:
        matrix = make_transform([t.x, t.y, t.z], [r.x, r.y, r.z, r.w], name="transform")
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from None
    return matrix, msg.header.frame_id, msg.child_frame_id


def matrix_to_transform(matrix: np.ndarray, parent_frame: str, child_frame: str, *, stamp_ns: int = 0):
    from geometry_msgs.msg import TransformStamped
    m = check_rigid(matrix, name=f"transform {parent_frame} -> {child_frame}")
    if not parent_frame or not child_frame:
        raise ValueError("transform: expected non-empty parent and child frame names")
    msg = TransformStamped()
    msg.header = make_header(stamp_ns, parent_frame)
    msg.child_frame_id = child_frame
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        float(v) for v in m[:3, 3])
    q = matrix_to_quaternion(m[:3, :3])
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    return msg


def pose_to_matrix(pose) -> np.ndarray:
    """``geometry_msgs/Pose`` → 4×4."""
    p, q = pose.position, pose.orientation
    return make_transform([p.x, p.y, p.z], [q.x, q.y, q.z, q.w], name="pose")


def matrix_to_pose(matrix: np.ndarray):
    from geometry_msgs.msg import Pose
    m = check_rigid(matrix, name="pose")
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in m[:3, 3])
    q = matrix_to_quaternion(m[:3, :3])
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
    return pose


# --- sensor_msgs/PointCloud2 ----------------------------------------------------------------------------

def cloud_to_array(msg, *, source: Optional[str] = None) -> np.ndarray:
    """``PointCloud2`` → structured array of shape (height*width,), one field per ``PointField``.

    A zero-copy view for native-endian clouds without row padding.
    """
    what = _where("PointCloud2", source)
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if int(f.datatype) not in POINT_FIELD_DTYPES:
            raise ValueError(f"{what}: field {f.name!r} has datatype {f.datatype}, expected one of "
                             f"{sorted(POINT_FIELD_DTYPES)}")
        base = np.dtype(POINT_FIELD_DTYPES[int(f.datatype)])
        if msg.is_bigendian and base.itemsize > 1:
            base = base.newbyteorder(">")
        count = int(f.count) if int(f.count) > 0 else 1
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
        if int(f.offset) + base.itemsize * count > point_step:
            raise ValueError(f"{what}: field {f.name!r} ends at byte {int(f.offset) + base.itemsize * count}, "
                             f"beyond point_step {point_step}")
    if not names:
        raise ValueError(f"{what}: expected at least one PointField")
    if row_step < width * point_step:
        raise ValueError(f"{what}: row_step {row_step}, expected >= width*point_step = {width * point_step}")
    buffer = np.frombuffer(msg.data, dtype=np.uint8)
    if buffer.size != height * row_step:
        raise ValueError(f"{what}: data has {buffer.size} bytes, expected height*row_step = {height}*{row_step}"
                         f" = {height * row_step}")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})
    if row_step == width * point_step:
        points = buffer.view(dtype) if buffer.size else np.zeros(0, dtype)
    else:
        rows = buffer.reshape(height, row_step)[:, : width * point_step]
        points = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    if msg.is_bigendian != NATIVE_BIG_ENDIAN and any(np.dtype(f).itemsize > 1 for f in formats):
        points = points.astype(points.dtype.newbyteorder("="))
    return points


def array_to_cloud(points: np.ndarray, *, header=None, stamp_ns: int = 0, frame_id: str = "",
                   is_dense: bool = True):
    """Structured array (N,) → unorganized ``PointCloud2`` (height 1) with the array's own layout."""
    from sensor_msgs.msg import PointCloud2, PointField
    a = np.ascontiguousarray(points)
    if a.dtype.names is None or a.ndim != 1:
        raise ValueError(f"point cloud: expected a 1-D structured array, got dtype {a.dtype} shape {a.shape}")
    msg = PointCloud2()
    msg.header = header if header is not None else make_header(stamp_ns, frame_id)
    msg.height, msg.width = 1, int(a.shape[0])
    fields = []
    for name in a.dtype.names:
        field_dtype, offset = a.dtype.fields[name][:2]
        base, count = (field_dtype.base, int(np.prod(field_dtype.shape))) if field_dtype.shape else (field_dtype, 1)
        code = POINT_FIELD_CODES.get(np.dtype(base).newbyteorder("="))
        if code is None:
            raise ValueError(f"point cloud field {name!r}: dtype {base} has no PointField datatype")
        fields.append(PointField(name=name, offset=int(offset), datatype=code, count=count))
    msg.fields = fields
    msg.is_bigendian = NATIVE_BIG_ENDIAN
    msg.point_step = a.dtype.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = bool(is_dense)
    msg.data = a.tobytes()
    return msg


def object_points_to_cloud(xyz: np.ndarray, object_ids: np.ndarray, **header_kwargs):
    """(N, 3) base-frame points + (N,) object ids → ``/groot/object_points`` cloud."""
    xyz = np.asarray(xyz)
    ids = np.asarray(object_ids)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or ids.shape != (xyz.shape[0],):
        raise ValueError(f"object points: expected xyz (N, 3) and ids (N,), got {xyz.shape} and {ids.shape}")
    if ids.size and (ids.min() < 0 or ids.max() > 255):
        raise ValueError("object points: object ids must fit uint8 (0..255)")
    points = np.empty(xyz.shape[0], OBJECT_POINT_DTYPE)
    points["x"], points["y"], points["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    points["object"] = ids
    return array_to_cloud(points, is_dense=bool(np.all(np.isfinite(xyz))), **header_kwargs)


def cloud_to_object_points(msg, *, source: Optional[str] = None) -> Tuple[np.ndarray, np.ndarray]:
    """``/groot/object_points`` cloud → (N, 3) float32 xyz and (N,) uint8 object ids."""
    points = cloud_to_array(msg, source=source)
    missing = [n for n in ("x", "y", "z", "object") if n not in points.dtype.names]
    if missing:
        raise ValueError(f"{_where('PointCloud2', source)}: missing fields {missing}, expected x, y, z, object")
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float32, copy=False)
    return xyz, points["object"].astype(np.uint8, copy=False)


# --- sensor_msgs/JointState -----------------------------------------------------------------------------

def joint_positions(msg, names: Sequence[str], *, source: Optional[str] = None) -> np.ndarray:
    """Positions of ``names`` (in that order) from a ``JointState`` that may list joints in any order."""
    what = _where("JointState", source)
    if len(msg.position) != len(msg.name):
        raise ValueError(f"{what}: {len(msg.name)} names but {len(msg.position)} positions, expected equal")
    index = {n: i for i, n in enumerate(msg.name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(f"{what}: missing joints {missing}, expected {list(names)}")
    values = np.asarray([msg.position[index[n]] for n in names], dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{what}: non-finite joint positions {values.tolist()}")
    return values


def make_joint_state(names: Sequence[str], positions, velocities=None, efforts=None, *, stamp_ns: int = 0,
                     frame_id: str = ""):
    from sensor_msgs.msg import JointState
    positions = [float(v) for v in positions]
    if len(positions) != len(names):
        raise ValueError(f"joint state: {len(names)} names but {len(positions)} positions")
    msg = JointState()
    msg.header = make_header(stamp_ns, frame_id)
    msg.name = list(names)
    msg.position = positions
    for field_name, values in (("velocity", velocities), ("effort", efforts)):
        if values is not None:
            values = [float(v) for v in values]
            if len(values) != len(names):
                raise ValueError(f"joint state: {len(names)} names but {len(values)} {field_name} values")
            setattr(msg, field_name, values)
    return msg
