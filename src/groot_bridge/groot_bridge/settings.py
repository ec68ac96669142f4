"""The paper's generalization settings as named starting points for :class:`~groot_bridge.sim.Perturbation`.

Each setting is a set of magnitudes; any field can be overridden (``perturbation_for("camera-hard",
camera_yaw_deg=70)``), so a setting is never only a fixed preset. Each simulator has its own set: a background is
made of the materials and objects the scene has (robosuite's arena, LIBERO's kitchen and living room).
"""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Dict

from groot_bridge.sim import Perturbation
from groot_common.tasks import task_settings, task_spec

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
    # Beyond the paper: background-hard's two boxes and four copies of the task objects' boxes (their material,
    # colour ΔE 20 away, size ×0.8–1.2) standing 7–15 cm from the object each copies.
    "lookalike-clutter": Perturbation(distractors=2, lookalikes=4, lookalike_delta_e=20.0,
                                      lookalike_size_spread=0.2, lookalike_clearance_m=0.07),
}

#: The LIBERO scenes' settings (docs/libero.md): the same recolouring and camera moves; background-hard retextures
#: the table, floor and walls with LIBERO's own textures (compiled into the scene when it is built), dims and turns
#: the light and stands LIBERO objects near the task objects.
LIBERO_SCENE_SETTINGS: Dict[str, Perturbation] = {
    "canonical": SETTINGS["canonical"],
    # Saturated: LIBERO's materials are textured, and a colour multiplies the texture.
    "background-easy": Perturbation(table_rgba=(0.35, 0.5, 0.85, 1.0), floor_rgba=(0.55, 0.45, 0.35, 1.0),
                                    wall_rgba=(0.9, 0.6, 0.3, 1.0)),
    "background-hard": Perturbation(table_texture="white_marble_floor", floor_texture="dark_floor_texture",
                                    wall_texture="dark_green_plaster_wall", light_scale=0.75,
                                    light_direction=(0.4, 0.3, -1.0), distractors=3),
    "camera-easy": SETTINGS["camera-easy"],
    "camera-hard": SETTINGS["camera-hard"],
}
SETTINGS_BY_BACKEND: Dict[str, Dict[str, Perturbation]] = {"robosuite": SETTINGS, "libero": LIBERO_SCENE_SETTINGS}


def perturbation_for(setting: str, backend: str = "robosuite", **overrides) -> Perturbation:
    """The magnitudes of ``setting`` in the ``backend`` simulator's scenes, with ``overrides`` on top."""
    if backend not in SETTINGS_BY_BACKEND:
        raise ValueError(f"simulator {backend!r}: expected one of {', '.join(SETTINGS_BY_BACKEND)}")
    settings = SETTINGS_BY_BACKEND[backend]
    if setting not in settings:
        raise ValueError(f"setting {setting!r}: the {backend} stand-in has {', '.join(settings)}")
    known = {f.name for f in fields(Perturbation)}
    unknown = set(overrides) - known
    if unknown:
        raise ValueError(f"perturbation overrides {sorted(unknown)}: expected fields of Perturbation {sorted(known)}")
    return replace(settings[setting], **overrides)


def perturbation_for_task(task: str, setting: str, **overrides) -> Perturbation:
    """The magnitudes of ``setting`` in ``task``'s scene (its simulator's set; a LIBERO new-object builds the first
    object from the task's other object of that kind), with ``overrides`` on top; a setting the task lacks is
    refused with those it has."""
    spec = task_spec(task)
    if setting not in task_settings(task):
        raise ValueError(f"setting {setting!r}: the {task} stand-in has {', '.join(task_settings(task))}")
    if spec.backend == "libero" and setting == "new-object":
        return replace(Perturbation(object_category=spec.new_object), **overrides)
    return perturbation_for(setting, spec.backend, **overrides)
