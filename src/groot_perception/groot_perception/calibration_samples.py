"""A hand-eye calibration samples folder: ``camera.yaml`` (size, K, distortion, frame) and ``samples.yaml`` (per
sample: the image file and ``T_base_ee`` as translation + quaternion x, y, z, w), so a capture can be solved again
with other settings. Written by ``groot_calibrate capture``, read by ``groot_calibrate solve``."""

from __future__ import annotations

from pathlib import Path
from typing import List

import cv2
import numpy as np
import yaml

from groot_common.camera import CameraIntrinsics
from groot_common.config_files import read_yaml
from groot_common.transforms import make_transform, matrix_to_quaternion


def save_samples(folder: Path, intrinsics: CameraIntrinsics, frame_id: str, images: List[np.ndarray],
                 poses: List[np.ndarray]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (image, pose) in enumerate(zip(images, poses)):
        name = f"sample_{i:03d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        entries.append({"image": name, "translation": [float(v) for v in pose[:3, 3]],
                        "rotation": [float(v) for v in matrix_to_quaternion(pose[:3, :3])]})
    (folder / "camera.yaml").write_text(yaml.safe_dump({
        "width": intrinsics.width, "height": intrinsics.height, "k": intrinsics.k.tolist(),
        "distortion_model": intrinsics.distortion_model, "d": list(intrinsics.d), "frame_id": frame_id}))
    (folder / "samples.yaml").write_text(yaml.safe_dump({"samples": entries}))


def load_samples(folder: Path):
    camera = read_yaml(folder / "camera.yaml", "calibration samples camera")
    listing = read_yaml(folder / "samples.yaml", "calibration samples")
    try:
        intrinsics = CameraIntrinsics(camera["width"], camera["height"], np.asarray(camera["k"], float),
                                      camera.get("distortion_model", "plumb_bob"), tuple(camera.get("d") or ()))
        entries = listing["samples"]
    except (KeyError, TypeError) as error:
        raise ValueError(f"calibration samples {folder}: missing {error} (expected camera.yaml with width, height, k "
                         "and samples.yaml with samples: [{image, translation, rotation}])") from None
    images, poses = [], []
    for i, entry in enumerate(entries):
        image = cv2.imread(str(folder / entry["image"]), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"calibration samples {folder}: sample {i} image {entry['image']} unreadable")
        images.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        poses.append(make_transform(entry["translation"], entry["rotation"], name=f"{folder} sample {i}"))
    return intrinsics, str(camera.get("frame_id") or "camera_color_optical_frame"), images, poses
