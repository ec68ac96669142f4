"""The paper's generalization settings as named starting points for :class:`~groot_bridge.sim.Perturbation`.

Each setting is a set of magnitudes; any field can be overridden (``perturbation_for("camera-hard",
camera_yaw_deg=70)``), so a setting is never only a fixed preset.
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Dict

from groot_bridge.sim import Perturbation

CAMERA_EASY_YAW_DEG = 15.0
#: hard = 40° more than easy, as in the paper.
CAMERA_HARD_YAW_DEG = CAMERA_EASY_YAW_DEG + 40.0

#: One magnitude set per name of :data:`groot_common.tasks.SETTING_NAMES`, in its order (tested).
SETTINGS: Dict[str, Perturbation] = {
    "canonical": Perturbation(),
    "background-easy": Perturbation(table_rgba=(0.45, 0.55, 0.75, 1.0), floor_rgba=(0.55, 0.45, 0.35, 1.0),
                                    wall_rgba=(0.85, 0.75, 0.55, 1.0)),
    "background-hard": Perturbation(table_texture="wood-tiles", table_rgba=(0.9, 0.8, 0.7, 1.0),
                                    floor_texture="white-bricks", wall_texture="gray-felt",
                                    wall_rgba=(0.6, 0.7, 0.6, 1.0), light_scale=0.75,
                                    light_direction=(0.4, 0.3, -1.0), distractors=2),
    "camera-easy": Perturbation(camera_yaw_deg=CAMERA_EASY_YAW_DEG, camera_pitch_deg=5.0),
    "camera-hard": Perturbation(camera_yaw_deg=CAMERA_HARD_YAW_DEG, camera_pitch_deg=10.0),
    "new-object": Perturbation(object_scale=1.2, object_aspect=1.25,
                               object_rgba=((0.95, 0.6, 0.1, 1.0), (0.2, 0.4, 0.95, 1.0))),
}

def perturbation_for(setting: str, **overrides) -> Perturbation:
    if setting not in SETTINGS:
        raise ValueError(f"setting {setting!r}: expected one of {', '.join(SETTINGS)}")
    known = {f.name for f in fields(Perturbation)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"perturbation overrides {sorted(unknown)}: expected fields of Perturbation {sorted(known)}")
    return replace(SETTINGS[setting], **overrides)
