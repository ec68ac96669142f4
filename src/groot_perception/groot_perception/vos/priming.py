"""An episode's first frame for the tabletop tracker: primed on the annotation's colours, or — where an object's
colours are nowhere on the table (another instance of it: the orange box where the red cube was shown) — on the
correspondence model's shape match (:mod:`groot_perception.correspondence`).

The two fail in opposite places, so each decides where the other cannot. The colour search tells a cube from its
look-alike 20 CIELAB ΔE away (sizes within 20 %), which shape alone cannot (the correspondence model primes lift
look-alike clutter right in 6 of 10 episodes, the colour search in 10 of 10); shape finds a recoloured, resized
instance whose colours match nothing (stack new-object: first frames right 100 % against 50 %). An object's colour
match on the first frame (Bhattacharyya coefficient of its best candidate against the annotation) separates the
cases by a wide gap in the stand-ins' episodes: 0.09-0.12 for a new instance, 0.74-1.03 in every other setting
(``bench/vos_bench.py``), whence :data:`NEW_INSTANCE_COLOUR`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, List, Optional

import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_perception.correspondence import Correspondence, CorrespondenceResult
from groot_perception.vos.tabletop import TabletopVos

NEW_INSTANCE_COLOUR = 0.3   # an object whose best first-frame candidate matches its colours less is a new instance


@dataclass
class FirstFrame:
    """The first frame's mask and the tracker that made it (a new one when the correspondence primed it)."""
    vos: TabletopVos
    mask: np.ndarray
    new_instances: List[int]                          # ids whose colours were not on the table
    correspondence: Optional[CorrespondenceResult]    # set when it primed the tracker
    error: Optional[str] = None                       # why the correspondence could not (the colour search stands)

    @property
    def primed_by(self) -> str:
        return "correspondence" if self.correspondence is not None else "annotation"


def new_instances(vos: TabletopVos) -> List[int]:
    """After an episode's first frame: the ids of the objects no candidate of whose colours stood on the table."""
    return [obj.object_id for obj in vos.objects if obj.colour_match < NEW_INSTANCE_COLOUR]


def first_frame(vos: TabletopVos, correspondence: Optional[Callable[[], Correspondence]], frame: np.ndarray,
                depth_m: np.ndarray, intrinsics: CameraIntrinsics, *, T_base_camera: Optional[np.ndarray] = None,
                robot_pixels: Optional[np.ndarray] = None) -> FirstFrame:
    """Segment an episode's first frame with ``vos`` (primed on the annotation, positions forgotten); when an
    object's colours are not on the table and ``correspondence`` is given, prime a new tracker on the frame and the
    correspondence model's labels and segment the frame with that one. ``correspondence`` makes the model (called
    only then: most episodes never need it); a model it cannot make is reported in ``error`` like a failed match."""
    mask = vos.step(frame, depth_m, robot_pixels=robot_pixels)
    missing = new_instances(vos)
    if not missing or correspondence is None:
        return FirstFrame(vos, mask, missing, None)
    try:
        result = correspondence().find(frame, depth_m, intrinsics, T_base_camera=T_base_camera)
        primed = TabletopVos(robot_id=vos.robot_id_setting)
        primed.reset(frame, depth_m, result.labels, intrinsics=intrinsics)
    except ValueError as error:   # an unmeasurable annotation, fewer candidates than objects: keep the colour search's
        return FirstFrame(vos, mask, missing, None, str(error))
    return FirstFrame(primed, primed.step(frame, depth_m, robot_pixels=robot_pixels), missing, result)
