"""``groot_export``: episode bags → a LeRobot dataset (format v3.0), without lerobot installed.

    groot_export bags/collected/stack/* --out exports/stack --format lerobot
    groot_export BAGS... --out DIR --repo-id me/stack --vcodec h264 --width 224 --height 224

The layout LeRobot's ``LeRobotDataset`` reads (docs/training.md, "LeRobot"): ``data/chunk-000/file-000.parquet``
(one row per frame: ``observation.state`` = the 7 arm joints and 2 finger joints, ``observation.ee_pose`` = end
effector position and quaternion x, y, z, w in the robot base frame, ``action`` = the normalized 7-D OSC command,
``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``), ``videos/observation.images.<camera>/
chunk-000/file-000.mp4`` (every episode's colour frames one after another; an episode's frames start at its
``from_timestamp``), ``meta/info.json`` (features, fps, totals, path templates), ``meta/stats.json`` (min / max /
mean / std / count / quantiles per feature; video per channel in [0, 1]), ``meta/tasks.parquet`` (task string →
``task_index``) and ``meta/episodes/chunk-000/file-000.parquet`` (per episode: its tasks, length, frame range, video
time range, success, and its statistics as ``stats/<feature>/<stat>`` columns).

Episodes are the same control steps ``groot_bag2dataset`` trains on (:func:`groot_policy.dataset.episode_steps`:
streams aligned per frame, idle frames before the first motion left out), so a LeRobot policy and GROOT learn from
identical demonstrations. Failed and interrupted episodes are left out as there (``--keep-failed``,
``--keep-interrupted``). Depth is not exported: a v3 video is 8-bit colour, lossy for metric depth (GROOT's point
clouds come from the HDF5 set). The folder is written under a temporary name and renamed: a failed export never
leaves a half dataset under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
from tqdm import tqdm

from groot_common.bags import BagError
from groot_common.files import atomic_directory
from groot_common.osc import ARM_JOINT_NAMES, CONTROL_HZ, FINGER_JOINT_NAMES
from groot_common.tasks import TASKS
from groot_common.transforms import matrix_to_quaternion
from groot_policy.dataset import add_episode_options, episode_end, episode_steps, left_out

LOG = logging.getLogger("groot.export")
CODEBASE_VERSION = "v3.0"          # the LeRobot dataset format written
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
TASKS_PATH = "meta/tasks.parquet"
#: LeRobot's writer defaults (files per chunk, target file sizes in MB); this writer keeps one file of each.
CHUNKS_SIZE, DATA_FILE_MB, VIDEO_FILE_MB = 1000, 100, 200
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)   # LeRobot's stats: q01 q10 q50 q90 q99
#: Video encoders LeRobot's own encoder accepts (its default: AV1 through SVT-AV1), by its names.
VCODECS = {"libsvtav1": "libsvtav1", "h264": "libx264", "hevc": "libx265"}
ACTION_NAMES = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
EE_POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw"]
CAMERA_KEY = "observation.images.agentview"
INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass
class Episode:
    bag: Path
    task: str
    rgb: np.ndarray         # (T, H, W, 3) uint8
    state: np.ndarray       # (T, 9) float32: arm joints, finger joints
    ee_pose: np.ndarray     # (T, 7) float32
    action: np.ndarray      # (T, 7) float32
    success: Optional[bool]


def episode_from_bag(bag: Path, task: str = "", size: Optional[tuple] = None) -> Episode:
    """One bag's control steps; ``task``: the instruction (default: the stand-in task's, from its end event)."""
    end = episode_end(bag)
    frames, actions, stamps, _, _ = episode_steps(bag, size)
    if not task:
        spec = TASKS.get((end or {}).get("task", ""))
        if spec is None:
            raise ValueError(f"bag {bag}: no stand-in task in its episode end event to take the instruction from; "
                             "expected --task 'what the robot does' (LeRobot's per-frame task string)")
        task = spec.instruction
    ee = [frames[s]["ee"] for s in stamps]
    return Episode(
        bag=Path(bag), task=task, rgb=np.stack([frames[s]["rgb"] for s in stamps]),
        state=np.stack([np.concatenate([frames[s]["joints"], frames[s]["fingers"]])
                        for s in stamps]).astype(np.float32),
        ee_pose=np.stack([np.concatenate([m[:3, 3], matrix_to_quaternion(m[:3, :3])]) for m in ee]).astype(np.float32),
        action=np.stack([actions[s] for s in stamps]).astype(np.float32),
        success=None if end is None or "success" not in end else bool(end["success"]))


def feature_stats(values: np.ndarray, axis) -> Dict[str, list]:
    """LeRobot's statistics of one feature (its compute_stats keys), as JSON lists."""
    values = values.astype(np.float64)
    keep = axis != 0
    stats = {"min": values.min(axis=axis, keepdims=keep), "max": values.max(axis=axis, keepdims=keep),
             "mean": values.mean(axis=axis, keepdims=keep), "std": values.std(axis=axis, keepdims=keep),
             "count": np.array([values.shape[0]])}
    for q in QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.quantile(values, q, axis=axis, keepdims=keep)
    if keep:   # images: per channel, shape (3, 1, 1) as LeRobot keeps them
        stats = {k: (v.reshape(3, 1, 1) if k != "count" else v) for k, v in stats.items()}
    return {k: np.asarray(v).tolist() for k, v in stats.items()}


def episode_stats(episode: Episode, episode_index: int, frame_index: np.ndarray, index: np.ndarray,
                  task_index: int) -> Dict:
    length = len(episode.action)
    # video statistics from up to 100 frames spread over the episode, in [0, 1], per channel (LeRobot samples too)
    sample = episode.rgb[np.unique(np.round(np.linspace(0, length - 1, min(length, 100))).astype(int))]
    columns = {"observation.state": episode.state, "observation.ee_pose": episode.ee_pose, "action": episode.action,
               "timestamp": (frame_index / CONTROL_HZ)[:, None], "frame_index": frame_index[:, None],
               "episode_index": np.full((length, 1), episode_index), "index": index[:, None],
               "task_index": np.full((length, 1), task_index)}
    stats = {k: feature_stats(v, 0) for k, v in columns.items()}
    stats[CAMERA_KEY] = feature_stats(sample.transpose(0, 3, 1, 2) / 255.0, (0, 2, 3))
    return stats


def merged_stats(per_episode: List[Dict], lengths: List[int]) -> Dict:
    """Dataset statistics from the episodes' (LeRobot's aggregate_stats: min of mins, max of maxes, weighted mean,
    pooled variance, count summed, quantiles as the weighted mean of the episodes')."""
    weights = np.asarray(lengths, np.float64)
    out = {}
    for key in per_episode[0]:
        each = [{k: np.asarray(v, np.float64) for k, v in e[key].items()} for e in per_episode]
        counts = np.array([float(e["count"][0]) for e in each])
        w = (counts if key != CAMERA_KEY else weights)[(...,) + (None,) * each[0]["mean"].ndim]
        mean = (w * np.stack([e["mean"] for e in each])).sum(0) / w.sum()
        variance = (w * (np.stack([e["std"] for e in each]) ** 2
                         + (np.stack([e["mean"] for e in each]) - mean) ** 2)).sum(0) / w.sum()
        merged = {"min": np.min([e["min"] for e in each], axis=0), "max": np.max([e["max"] for e in each], axis=0),
                  "mean": mean, "std": np.sqrt(variance), "count": np.array([int(counts.sum())])}
        for q in QUANTILES:
            name = f"q{round(q * 100):02d}"
            merged[name] = (w * np.stack([e[name] for e in each])).sum(0) / w.sum()
        out[key] = {k: np.asarray(v).tolist() for k, v in merged.items()}
    return out


class VideoWriter:
    """One camera's frames, every episode after the other, at the control rate: frame i at i / fps seconds."""

    def __init__(self, path: Path, width: int, height: int, vcodec: str) -> None:
        os.environ.setdefault("SVT_LOG", "1")   # SVT-AV1's banner and notices on stderr: errors only
        import av
        self.container = av.open(str(path), mode="w")
        self.stream = self.container.add_stream(VCODECS[vcodec], rate=int(CONTROL_HZ))
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, "yuv420p"
        # LeRobot's encoder options: a keyframe every 2 frames (fast random access), constant quality 30
        self.stream.options = {"g": "2", "crf": "30"}
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        import av
        for image in rgb:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self.stream.encode(frame):
                self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def video_info(path: Path) -> Dict:
    """The ``info`` of a video feature as LeRobot's get_video_info reads it from the file."""
    import av
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {"video.height": stream.height, "video.width": stream.width,
                "video.codec": stream.codec_context.codec.canonical_name, "video.pix_fmt": stream.pix_fmt,
                "video.is_depth_map": False, "video.fps": int(stream.base_rate), "video.channels": 3,
                "has_audio": False}


def features(width: int, height: int, video: Dict) -> Dict:
    return {
        CAMERA_KEY: {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                     "info": video},
        "observation.state": {"dtype": "float32", "shape": [9], "names": list(ARM_JOINT_NAMES + FINGER_JOINT_NAMES)},
        "observation.ee_pose": {"dtype": "float32", "shape": [7], "names": EE_POSE_NAMES},
        "action": {"dtype": "float32", "shape": [7], "names": ACTION_NAMES},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def tasks_table(tasks: List[str]):
    """meta/tasks.parquet as pandas writes LeRobot's ``DataFrame({"task_index": ...}, index=tasks)``: the task
    strings are the (unnamed) index, so ``pandas.read_parquet`` gives LeRobot its frame back."""
    import pyarrow as pa
    table = pa.table({"task_index": pa.array(np.arange(len(tasks), dtype=np.int64)),
                      "__index_level_0__": pa.array(tasks, pa.string())})
    pandas_metadata = {"index_columns": ["__index_level_0__"], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None},
        {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
         "metadata": None}], "creator": {"library": "pyarrow", "version": pa.__version__}}
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_metadata).encode()})


def write_lerobot(out: Path, episodes: List[Episode], *, robot_type: str = "panda", vcodec: str = "libsvtav1") -> Dict:
    """The episodes as a LeRobot v3.0 dataset in ``out`` (created under a temporary name, then renamed);
    returns its info.json."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    if vcodec not in VCODECS:
        raise ValueError(f"--vcodec {vcodec!r}: expected one of {', '.join(VCODECS)} (LeRobot's encoders)")
    if not episodes:
        raise ValueError("no episode to export")
    height, width = episodes[0].rgb.shape[1:3]
    for episode in episodes:
        if episode.rgb.shape[1:3] != (height, width):
            raise ValueError(f"bag {episode.bag}: frames {episode.rgb.shape[2]}x{episode.rgb.shape[1]}, the first "
                             f"episode's {width}x{height}: expected one size (export with --width/--height)")
    if width % 2 or height % 2:
        raise ValueError(f"frames {width}x{height}: yuv420p video needs an even width and height "
                         "(export with --width/--height)")
    with atomic_directory(Path(out)) as work:
        tasks = list(dict.fromkeys(e.task for e in episodes))
        data_path = work / DATA_PATH.format(chunk_index=0, file_index=0)
        video_path = work / VIDEO_PATH.format(video_key=CAMERA_KEY, chunk_index=0, file_index=0)
        episodes_path = work / EPISODES_PATH.format(chunk_index=0, file_index=0)
        for path in (data_path, video_path, episodes_path):
            path.parent.mkdir(parents=True, exist_ok=True)
        video = VideoWriter(video_path, width, height, vcodec)
        tables, rows, per_episode, start = [], [], [], 0
        for e, episode in enumerate(tqdm(episodes, desc="episodes -> LeRobot", unit="episode")):
            length = len(episode.action)
            frame_index = np.arange(length, dtype=np.int64)
            index = start + frame_index
            task_index = tasks.index(episode.task)
            tables.append(pa.table({
                "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(episode.state.ravel()), 9),
                "observation.ee_pose": pa.FixedSizeListArray.from_arrays(pa.array(episode.ee_pose.ravel()), 7),
                "action": pa.FixedSizeListArray.from_arrays(pa.array(episode.action.ravel()), 7),
                "timestamp": pa.array((frame_index / CONTROL_HZ).astype(np.float32)),
                "frame_index": pa.array(frame_index), "episode_index": pa.array(np.full(length, e, np.int64)),
                "index": pa.array(index), "task_index": pa.array(np.full(length, task_index, np.int64))}))
            from_s = video.frames / CONTROL_HZ
            video.write(episode.rgb)
            stats = episode_stats(episode, e, frame_index, index, task_index)
            per_episode.append(stats)
            row = {"episode_index": e, "tasks": [episode.task], "length": length,
                   "data/chunk_index": 0, "data/file_index": 0,
                   "dataset_from_index": int(start), "dataset_to_index": int(start + length),
                   f"videos/{CAMERA_KEY}/chunk_index": 0, f"videos/{CAMERA_KEY}/file_index": 0,
                   f"videos/{CAMERA_KEY}/from_timestamp": from_s,
                   f"videos/{CAMERA_KEY}/to_timestamp": video.frames / CONTROL_HZ,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                   "success": episode.success, "source_bag": episode.bag.name}
            row.update({f"stats/{key}/{name}": value for key, s in stats.items() for name, value in s.items()})
            rows.append(row)
            start += length
        video.close()
        pq.write_table(pa.concat_tables(tables), data_path, compression="snappy")
        pq.write_table(pa.Table.from_pylist(rows), episodes_path)
        pq.write_table(tasks_table(tasks), work / TASKS_PATH)
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
                "total_episodes": len(episodes), "total_frames": int(start), "total_tasks": len(tasks),
                "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
                "video_files_size_in_mb": VIDEO_FILE_MB, "fps": int(CONTROL_HZ),
                "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
                "features": features(width, height, video_info(video_path))}
        (work / "meta/info.json").write_text(json.dumps(info, indent=4))
        (work / "meta/stats.json").write_text(json.dumps(merged_stats(per_episode, [len(e.action) for e in episodes]),
                                                         indent=4))
    return info


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_export", description=__doc__.split("\n")[0])
    parser.add_argument("bags", nargs="+", type=Path, help="episode bags (rosbag2 folders)")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to create (LeRobot's root)")
    parser.add_argument("--format", choices=["lerobot"], default="lerobot", help="the dataset format written")
    parser.add_argument("--task", default="", help="the instruction every frame's task is (default: the stand-in "
                        "task's, from each bag's episode end event; needed for a real robot's bags)")
    parser.add_argument("--robot-type", default="panda", help="info.json robot_type")
    parser.add_argument("--vcodec", choices=list(VCODECS), default="libsvtav1",
                        help="video codec (LeRobot's encoders; its default AV1)")
    add_episode_options(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
    if bool(args.width) != bool(args.height):
        sys.exit(f"groot_export: --width {args.width} --height {args.height}: expected both or neither")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    started, episodes, skipped = time.monotonic(), [], []
    try:
        for bag in tqdm(args.bags, desc="bags", unit="bag"):
            try:
                reason = left_out(episode_end(bag), args.keep_failed, args.keep_interrupted)
                if reason is not None:
                    skipped.append((bag, reason))
                    continue
                episodes.append(episode_from_bag(bag, args.task, (args.width, args.height) if args.width else None))
            except (BagError, ValueError) as error:
                if not args.skip_bad:
                    sys.exit(f"groot_export: {error} (or --skip-bad to leave the bag out)")
                skipped.append((bag, str(error)))
        if not episodes:
            sys.exit("groot_export: no usable episode")
        info = write_lerobot(args.out, episodes, robot_type=args.robot_type, vcodec=args.vcodec)
    except ValueError as error:
        sys.exit(f"groot_export: {error}")
    except KeyboardInterrupt:
        sys.exit(f"groot_export: interrupted; {args.out} not written")
    wall = time.monotonic() - started
    print(f"\n| episodes | frames | tasks | bags skipped | wall s |\n|---|---|---|---|---|\n"
          f"| {info['total_episodes']} | {info['total_frames']} | {info['total_tasks']} | {len(skipped)} | "
          f"{wall:.1f} |")
    for bag, reason in skipped:
        print(f"skipped {bag}: {reason}")
    print(f"LeRobot {CODEBASE_VERSION} dataset written to {args.out}")


if __name__ == "__main__":
    main()
