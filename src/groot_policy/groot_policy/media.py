"""Episode media for a person to look at: an MP4 of the camera with the tracked masks overlaid, and a PNG strip.

Reads a bag recorded beside the closed loop (``/groot/rgbd/color`` + ``/groot/masks``, paired by stamp).
"""

from __future__ import annotations

from pathlib import Path
from typing import Dict, Tuple

import cv2
import numpy as np

from groot_common import topics
from groot_perception.annotation import palette_image
from groot_common.bags import deserialize, header_stamp_ns, iter_messages
from groot_common.messages import image_to_array

STRIP_FRAMES = 8
ALPHA = 0.45   # mask opacity over the camera image


#: Outline colours per mask id, chosen to stand out against red/green objects and a grey robot.
OUTLINES = [(255, 230, 0), (0, 230, 255), (255, 0, 255), (255, 140, 0), (120, 120, 255)]


def overlay(rgb: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The masks tinted (the annotation palette) and outlined in a contrasting colour per id."""
    colours = palette_image(labels)
    mixed = rgb.astype(np.float32)
    shown = labels > 0
    mixed[shown] = (1 - ALPHA) * mixed[shown] + ALPHA * colours[shown]
    out = np.ascontiguousarray(mixed.astype(np.uint8))
    for index, label in enumerate(i for i in np.unique(labels) if i):
        contours, _ = cv2.findContours((labels == label).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, OUTLINES[(int(label) - 1) % len(OUTLINES)], 1)
    return out


def episode_media(bag: Path, out_stem: Path, fps: float = 20.0) -> Tuple[Path, Path, int]:
    """``out_stem``.mp4 and ``out_stem``.png from one episode bag; returns (video, strip, frames)."""
    colors: Dict[int, np.ndarray] = {}
    masks: Dict[int, np.ndarray] = {}
    for topic, type_name, _, raw in iter_messages(bag, [topics.RGBD_COLOR.name, topics.MASKS.name]):
        array = image_to_array(deserialize(raw, type_name), source=f"{bag}:{topic}").copy()
        (colors if topic == topics.RGBD_COLOR.name else masks)[header_stamp_ns(raw)] = array
    stamps = sorted(set(colors) & set(masks))
    if not stamps:
        raise ValueError(f"bag {bag}: no {topics.RGBD_COLOR.name} frame with a {topics.MASKS.name} of the same stamp")
    frames = [overlay(colors[s], masks[s]) for s in stamps]
    height, width = frames[0].shape[:2]
    out_stem.parent.mkdir(parents=True, exist_ok=True)
    video = out_stem.with_suffix(".mp4")
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise ValueError(f"{video}: cannot open an MP4 writer")
    for frame in frames:
        writer.write(frame[:, :, ::-1])
    writer.release()
    picks = np.linspace(0, len(frames) - 1, min(STRIP_FRAMES, len(frames))).round().astype(int)
    strip = out_stem.with_suffix(".png")
    cv2.imwrite(str(strip), np.concatenate([frames[i] for i in picks], axis=1)[:, :, ::-1])
    return video, strip, len(frames)
