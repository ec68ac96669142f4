"""Hand-eye calibration from (end-effector pose, ChArUco board view) pairs (no ROS).

Eye-to-hand (the camera fixed in the cell, the board on the hand) gives ``T_base_camera``; eye-in-hand (the camera
on the hand, the board fixed) gives ``T_ee_camera``. Every OpenCV method (Tsai, Park, Horaud, Daniilidis,
Andreff) is solved; their agreement and each one's residual — how constant the board's pose comes out in the
frame it is fixed to — are reported, and the method with the smallest residual is kept.

Refused with a reason: too few poses with the board found, too little rotation, rotation about one axis only
(hand-eye is then unobservable), and a residual too large to trust.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from groot_common.camera import CameraIntrinsics
from groot_common.transforms import matrix_to_quaternion

METHODS = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
           "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS, "andreff": cv2.CALIB_HAND_EYE_ANDREFF}
SETUPS = ("eye_to_hand", "eye_in_hand")


class CalibrationError(ValueError):
    """The samples cannot give a trustworthy calibration; the message says why and what to do."""


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.02
    marker_m: float = 0.015
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3 or not 0 < self.marker_m < self.square_m:
            raise ValueError(f"ChArUco board {self.squares_x}x{self.squares_y}, squares {self.square_m} m, markers "
                             f"{self.marker_m} m: expected at least 3x3 squares and 0 < marker < square")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"ChArUco dictionary {self.dictionary!r}: not an OpenCV aruco dictionary")

    def board(self):
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    def image(self, pixels_per_square: int = 100, margin_squares: float = 0.5) -> np.ndarray:
        """The board to print (or to texture a simulated plate with), grey uint8, with a white margin."""
        margin = int(round(margin_squares * pixels_per_square))
        size = (self.squares_x * pixels_per_square + 2 * margin, self.squares_y * pixels_per_square + 2 * margin)
        return self.board().generateImage(size, marginSize=margin)


@dataclass(frozen=True)
class BoardView:
    T_camera_board: np.ndarray        # 4x4
    corners: int                      # ChArUco corners found
    reprojection_px: float            # RMS of the PnP fit
    image_points: np.ndarray          # (N, 2) for the intrinsics check
    object_points: np.ndarray         # (N, 3) board frame


def find_board(image: np.ndarray, intrinsics: CameraIntrinsics, spec: BoardSpec = BoardSpec(),
               min_corners: int = 6) -> Optional[BoardView]:
    """The board's pose in the camera, or None when fewer than ``min_corners`` corners are found."""
    board = spec.board()
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if corners is None or ids is None or len(ids) < min_corners:
        return None
    object_points = board.getChessboardCorners()[ids.ravel()].astype(np.float64)
    image_points = corners.reshape(-1, 2).astype(np.float64)
    k, d = intrinsics.k, np.asarray(intrinsics.d or (0.0,) * 5, np.float64)
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, k, d, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, k, d)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - image_points) ** 2, axis=1))))
    return BoardView(to_matrix(rvec, tvec), int(len(ids)), rms, image_points, object_points)


def render_board_view(T_camera_board: np.ndarray, intrinsics: CameraIntrinsics, spec: BoardSpec = BoardSpec(),
                      pixels_per_square: int = 60, background: int = 90) -> np.ndarray:
    """A synthetic grey view of the board at ``T_camera_board`` through a pinhole camera (no distortion). The
    board frame is OpenCV's: origin at the outer corner, x along a row, y down the columns, z into the board (a
    camera reading it looks along +z)."""
    image = spec.image(pixels_per_square, margin_squares=0.5)
    scale, margin = spec.square_m / pixels_per_square, 0.5 * spec.square_m
    h, w = image.shape
    corners_px = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)
    corners_board = np.column_stack([corners_px * scale - margin, np.zeros(4)])
    projected, _ = cv2.projectPoints(corners_board, cv2.Rodrigues(T_camera_board[:3, :3])[0], T_camera_board[:3, 3],
                                     intrinsics.k, None)
    H = cv2.getPerspectiveTransform(corners_px.astype(np.float32), projected.reshape(4, 2).astype(np.float32))
    return cv2.warpPerspective(image, H, (intrinsics.width, intrinsics.height), borderValue=background)


def to_matrix(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return T


def rotation_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def pose_difference(a: np.ndarray, b: np.ndarray) -> Tuple[float, float]:
    """(translation m, rotation deg) between two 4x4 poses."""
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), rotation_angle_deg(a[:3, :3].T @ b[:3, :3])


def check_motion(ee_poses: Sequence[np.ndarray], min_rotation_deg: float = 20.0) -> None:
    """Hand-eye needs rotations about at least two different axes; raises CalibrationError otherwise."""
    axes, largest = [], 0.0
    for i in range(len(ee_poses)):
        for j in range(i + 1, len(ee_poses)):
            R = ee_poses[i][:3, :3].T @ ee_poses[j][:3, :3]
            angle = rotation_angle_deg(R)
            largest = max(largest, angle)
            if angle > 5.0:
                rvec = cv2.Rodrigues(R)[0].ravel()
                axes.append(rvec / np.linalg.norm(rvec))
    if largest < min_rotation_deg:
        raise CalibrationError(f"degenerate motion: the end effector rotated at most {largest:.1f}° between poses; "
                               f"rotate it by at least {min_rotation_deg:g}° about two different axes")
    singular = np.linalg.svd(np.asarray(axes), compute_uv=False)
    if singular[1] < 0.2 * singular[0]:
        raise CalibrationError("degenerate motion: every rotation between poses is about one axis; tilt the hand "
                               "about a second axis too (hand-eye is unobservable otherwise)")


@dataclass
class HandEyeResult:
    setup: str
    transform: np.ndarray                 # eye_to_hand: T_base_camera; eye_in_hand: T_ee_camera
    method: str
    poses_used: int
    poses_total: int
    per_method: Dict[str, Dict[str, float]] = field(default_factory=dict)   # residuals and distance to the chosen
    reprojection_px: float = 0.0

    def summary_rows(self) -> List[str]:
        rows = ["| method | residual mm | residual ° | from chosen mm | from chosen ° |", "|---|---|---|---|---|"]
        for name, r in self.per_method.items():
            rows.append(f"| {name}{' (chosen)' if name == self.method else ''} | {r['residual_mm']:.2f} | "
                        f"{r['residual_deg']:.3f} | {r['from_chosen_mm']:.2f} | {r['from_chosen_deg']:.3f} |")
        return rows


def solve_hand_eye(ee_poses: Sequence[np.ndarray], views: Sequence[Optional[BoardView]], setup: str = "eye_to_hand",
                   *, min_poses: int = 15, min_rotation_deg: float = 20.0,
                   max_residual_mm: float = 10.0) -> HandEyeResult:
    """``ee_poses``: T_base_ee per sample; ``views``: the board seen in that sample (None = not found)."""
    if setup not in SETUPS:
        raise ValueError(f"hand-eye setup {setup!r}: expected one of {SETUPS}")
    if len(ee_poses) != len(views):
        raise ValueError(f"{len(ee_poses)} end-effector poses and {len(views)} board views: expected one each")
    used = [(np.asarray(T, np.float64), v) for T, v in zip(ee_poses, views) if v is not None]
    if len(used) < min_poses:
        raise CalibrationError(f"{len(used)} poses with the board found (of {len(views)}): need at least {min_poses}; "
                               "keep the whole board in view and well lit")
    ee = [T for T, _ in used]
    check_motion(ee, min_rotation_deg)
    boards = [v.T_camera_board for _, v in used]
    # OpenCV solves the eye-in-hand form (gripper→base, target→camera → camera→gripper). Eye-to-hand is the same
    # problem with base→gripper in place of gripper→base, and its answer is camera→base.
    moving = ee if setup == "eye_in_hand" else [np.linalg.inv(T) for T in ee]
    solutions = {}
    for name, flag in METHODS.items():
        R, t = cv2.calibrateHandEye([T[:3, :3] for T in moving], [T[:3, 3] for T in moving],
                                    [T[:3, :3] for T in boards], [T[:3, 3] for T in boards], method=flag)
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = R, t.ravel()
        if np.all(np.isfinite(X)):
            solutions[name] = X
    if not solutions:
        raise CalibrationError("no hand-eye method converged")
    residuals = {name: _residual(setup, ee, boards, X) for name, X in solutions.items()}
    method = min(residuals, key=lambda n: residuals[n][0])
    chosen = solutions[method]
    per_method = {}
    for name, X in solutions.items():
        dt, dr = pose_difference(X, chosen)
        per_method[name] = {"residual_mm": residuals[name][0] * 1e3, "residual_deg": residuals[name][1],
                            "from_chosen_mm": dt * 1e3, "from_chosen_deg": dr}
    if residuals[method][0] * 1e3 > max_residual_mm:
        raise CalibrationError(f"the best method ({method}) leaves the board moving by {residuals[method][0] * 1e3:.1f} mm "
                               f"between poses (limit {max_residual_mm:g} mm): wrong setup ({setup}), a board that "
                               "slipped, or end-effector poses and images that do not belong together")
    return HandEyeResult(setup, chosen, method, len(used), len(views), per_method,
                         float(np.mean([v.reprojection_px for _, v in used])))


def _residual(setup: str, ee: List[np.ndarray], boards: List[np.ndarray], X: np.ndarray) -> Tuple[float, float]:
    """How much the board's pose, in the frame it is fixed to, varies across samples (RMS m, RMS deg)."""
    if setup == "eye_to_hand":   # the board rides on the hand: T_ee_board = T_ee_base T_base_camera T_camera_board
        fixed = [np.linalg.inv(T) @ X @ B for T, B in zip(ee, boards)]
    else:                        # the board stands in the cell: T_base_board = T_base_ee T_ee_camera T_camera_board
        fixed = [T @ X @ B for T, B in zip(ee, boards)]
    mean_t = np.mean([F[:3, 3] for F in fixed], axis=0)
    reference = fixed[0]
    dt = [np.linalg.norm(F[:3, 3] - mean_t) for F in fixed]
    dr = [rotation_angle_deg(reference[:3, :3].T @ F[:3, :3]) for F in fixed]
    return float(np.sqrt(np.mean(np.square(dt)))), float(np.sqrt(np.mean(np.square(dr))))


def check_intrinsics(views: Sequence[Optional[BoardView]], intrinsics: CameraIntrinsics) -> Dict[str, float]:
    """Calibrate the camera from the same detections and compare with the intrinsics in use (relative errors)."""
    seen = [v for v in views if v is not None and v.corners >= 8]
    if len(seen) < 5:
        raise CalibrationError(f"{len(seen)} views with at least 8 corners: need 5 to check the intrinsics")
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    rms, k, _, _, _ = cv2.calibrateCamera([v.object_points.astype(np.float32) for v in seen],
                                          [v.image_points.astype(np.float32) for v in seen],
                                          (intrinsics.width, intrinsics.height), intrinsics.k.copy(), None,
                                          flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    given = intrinsics.k
    return {"rms_px": float(rms), "fx_rel": float(k[0, 0] / given[0, 0] - 1), "fy_rel": float(k[1, 1] / given[1, 1] - 1),
            "cx_px": float(k[0, 2] - given[0, 2]), "cy_px": float(k[1, 2] - given[1, 2])}


def write_calibration(path: Path, T_base_camera: np.ndarray, parent_frame: str, child_frame: str,
                      result: Optional[HandEyeResult] = None) -> None:
    """The YAML ``rgbd_node``'s ``calibration_file`` reads (translation + quaternion), written atomically."""
    q = matrix_to_quaternion(T_base_camera[:3, :3])
    lines = []
    if result is not None:
        lines += [f"# groot_calibrate: {result.setup}, {result.method}, {result.poses_used} of {result.poses_total} "
                  f"poses, residual {result.per_method[result.method]['residual_mm']:.2f} mm / "
                  f"{result.per_method[result.method]['residual_deg']:.3f} deg, PnP {result.reprojection_px:.2f} px"]
    lines += [f"parent_frame: {parent_frame}", f"child_frame: {child_frame}",
              "translation: [" + ", ".join(f"{v:.6f}" for v in T_base_camera[:3, 3]) + "]",
              "rotation: [" + ", ".join(f"{v:.8f}" for v in q) + "]"]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(path.name + ".partial")
    staging.write_text("\n".join(lines) + "\n")
    staging.replace(path)
