"""KITTI calibration: the LiDAR <-> rectified camera transform, read and written.

Two spellings exist for the same matrices: the object devkit writes ``R0_rect:`` and
``Tr_velo_to_cam:`` (with colons), the tracking devkit ``R_rect`` and ``Tr_velo_cam``
(often without). Both are accepted, with or without the colon; other keys (P0, P1, P3,
Tr_imu_velo, ...) are ignored.

Also here: the box conversion between KITTI's camera-frame labels (bottom centre, h w l,
rotation_y about camera y) and our LiDAR-frame boxes (centre, w l h, yaw about z).

A LiDAR point p (x forward, y left, z up) maps to the rectified camera frame (x right,
y down, z forward), metres, as ``R_rect @ (Tr_velo_to_cam @ [p; 1])``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autolabel.atomic_file import write_atomic
from autolabel.errors import InputError
from autolabel.geometry import box_corners, wrap_angle

_KEY_ALIASES: dict[str, str] = {
    "R_rect": "R_rect",
    "R0_rect": "R_rect",
    "Tr_velo_cam": "Tr_velo_to_cam",
    "Tr_velo_to_cam": "Tr_velo_to_cam",
    "P2": "P2",
}
_KEY_SIZES: dict[str, int] = {"R_rect": 9, "Tr_velo_to_cam": 12, "P2": 12}


@dataclass(frozen=True)
class Calib:
    """One sequence's calibration, float64.

    R_rect: (3, 3) rectifying rotation of the reference camera.
    Tr_velo_to_cam: (3, 4) LiDAR -> (unrectified) camera 0 rigid transform.
    P2: optional (3, 4) projection of rectified camera coordinates into image 2 (pixels).
    """

    R_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    P2: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.R_rect.shape != (3, 3):
            raise ValueError(f"R_rect must be (3, 3), got {self.R_rect.shape}")
        if self.Tr_velo_to_cam.shape != (3, 4):
            raise ValueError(f"Tr_velo_to_cam must be (3, 4), got {self.Tr_velo_to_cam.shape}")
        if self.P2 is not None and self.P2.shape != (3, 4):
            raise ValueError(f"P2 must be (3, 4), got {self.P2.shape}")

    def lidar_to_camera_matrix(self) -> np.ndarray:
        """(4, 4) homogeneous LiDAR -> rectified camera transform."""
        rect = np.eye(4)
        rect[:3, :3] = self.R_rect
        velo_to_cam = np.eye(4)
        velo_to_cam[:3, :] = self.Tr_velo_to_cam
        return rect @ velo_to_cam

    def lidar_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) LiDAR-frame points -> (N, 3) float64 rectified camera coordinates."""
        m = self.lidar_to_camera_matrix()
        return np.asarray(points, dtype=np.float64)[:, :3] @ m[:3, :3].T + m[:3, 3]

    def camera_to_lidar(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera coordinates -> (N, 3) float64 LiDAR-frame points."""
        # The exact inverse (not a transpose): KITTI's rotations are only nearly orthonormal,
        # and the label round trip must be exact.
        m = np.linalg.inv(self.lidar_to_camera_matrix())
        return np.asarray(points, dtype=np.float64)[:, :3] @ m[:3, :3].T + m[:3, 3]

    def project_to_image(self, camera_points: np.ndarray) -> np.ndarray:
        """(N, 3) rectified camera coordinates -> (N, 2) pixel coordinates in image 2.

        Raises ValueError when this calibration has no P2.
        """
        if self.P2 is None:
            raise ValueError("this calibration has no P2 projection matrix")
        cam = np.asarray(camera_points, dtype=np.float64)
        uvw = cam @ self.P2[:, :3].T + self.P2[:, 3]
        return uvw[:, :2] / uvw[:, 2:3]


def camera_to_lidar_boxes(
    hwl: np.ndarray, location: np.ndarray, rotation_y: np.ndarray, calib: Calib
) -> np.ndarray:
    """KITTI label boxes -> (N, 7) float64 LiDAR boxes ``(x, y, z, w, l, h, yaw)``.

    hwl: (N, 3) height, width, length; location: (N, 3) bottom centre in the rectified camera
    frame; rotation_y: (N,) radians about camera y (0 = heading along camera +x).
    """
    hwl = np.asarray(hwl, dtype=np.float64).reshape(-1, 3)
    bottom = calib.camera_to_lidar(np.asarray(location, dtype=np.float64).reshape(-1, 3))
    # The centre is half a height above the bottom centre, along LiDAR z (as OpenPCDet does).
    centre = bottom + np.stack([np.zeros(len(hwl)), np.zeros(len(hwl)), hwl[:, 0] / 2], axis=1)
    # Camera heading +x is LiDAR -y, and rotation_y turns the other way round: yaw = -ry - pi/2.
    yaw = wrap_angle(-np.asarray(rotation_y, dtype=np.float64).reshape(-1) - np.pi / 2)
    return np.column_stack([centre, hwl[:, 1], hwl[:, 2], hwl[:, 0], yaw])


def lidar_to_camera_boxes(boxes: np.ndarray, calib: Calib) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 7) LiDAR boxes -> KITTI ``(hwl (N, 3), location (N, 3), rotation_y (N,))``.

    The exact inverse of camera_to_lidar_boxes.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    bottom = boxes[:, :3] - np.stack([np.zeros(len(boxes)), np.zeros(len(boxes)), boxes[:, 5] / 2], 1)
    location = calib.lidar_to_camera(bottom)
    rotation_y = wrap_angle(-boxes[:, 6] - np.pi / 2)
    hwl = boxes[:, [5, 3, 4]]
    return hwl, location, rotation_y


def observation_angle(location: np.ndarray, rotation_y: np.ndarray) -> np.ndarray:
    """KITTI alpha (N,): rotation_y minus the camera ray's angle to the object, wrapped."""
    location = np.asarray(location, dtype=np.float64).reshape(-1, 3)
    return wrap_angle(np.asarray(rotation_y) - np.arctan2(location[:, 0], location[:, 2]))


def image_boxes(boxes: np.ndarray, calib: Calib) -> np.ndarray:
    """(N, 7) LiDAR boxes -> (N, 4) ``left, top, right, bottom`` pixels in image 2.

    The bounding rectangle of the 8 projected corners, not clipped to an image size (the
    calibration does not know it). Rows are -1 where the calib has no P2 or a corner lies
    less than 0.1 m in front of the camera (the projection is meaningless there).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = np.full((len(boxes), 4), -1.0)
    if calib.P2 is None or len(boxes) == 0:
        return out
    corners = calib.lidar_to_camera(box_corners(boxes).reshape(-1, 3)).reshape(-1, 8, 3)
    in_front = np.all(corners[:, :, 2] > 0.1, axis=1)
    if np.any(in_front):
        uv = calib.project_to_image(corners[in_front].reshape(-1, 3)).reshape(-1, 8, 2)
        out[in_front] = np.column_stack([uv.min(1), uv.max(1)])
    return out


def default_calib() -> Calib:
    """A KITTI-like calibration for synthetic data.

    Same structure as KITTI's (camera ~0.27 m in front of and 0.08 m below the LiDAR, looking
    along LiDAR +x; image 2 of about 1242 x 375 pixels with a ~720 px focal length), but
    idealised: no rectifying rotation, exact axis alignment.
    """
    # LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd).
    axes = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    tr = np.hstack([axes, np.array([[0.0], [-0.08], [-0.27]])])
    p2 = np.array([[720.0, 0.0, 610.0, 45.0], [0.0, 720.0, 173.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    return Calib(R_rect=np.eye(3), Tr_velo_to_cam=tr, P2=p2)


def read_calib(path: str | Path) -> Calib:
    """Read a KITTI calib file in either devkit spelling.

    Raises InputError (naming the file, and the line where there is one) when the file is
    missing, a needed line is malformed, a key repeats, or R_rect / Tr_velo_to_cam are absent.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read calibration: {exc}") from exc
    found: dict[str, np.ndarray] = {}
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, _, rest = line.strip().partition(" ")
        if key.endswith(":"):
            key = key[:-1]
        else:
            rest = rest.lstrip().removeprefix(":")
        name = _KEY_ALIASES.get(key)
        if name is None:
            continue
        if name in found:
            raise InputError(path, f"{key}: {name} given twice", line=line_no)
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise InputError(path, f"{key}: non-numeric value ({exc})", line=line_no) from exc
        if values.size != _KEY_SIZES[name]:
            raise InputError(
                path, f"{key}: expected {_KEY_SIZES[name]} numbers, got {values.size}", line=line_no
            )
        if not np.all(np.isfinite(values)):
            raise InputError(path, f"{key}: non-finite value", line=line_no)
        found[name] = values
    missing = [k for k in ("R_rect", "Tr_velo_to_cam") if k not in found]
    if missing:
        raise InputError(
            path, f"missing {' and '.join(missing)} (looked for R0_rect/R_rect, Tr_velo_to_cam/Tr_velo_cam)"
        )
    calib = Calib(
        R_rect=found["R_rect"].reshape(3, 3),
        Tr_velo_to_cam=found["Tr_velo_to_cam"].reshape(3, 4),
        P2=found["P2"].reshape(3, 4) if "P2" in found else None,
    )
    if abs(np.linalg.det(calib.lidar_to_camera_matrix())) < 1e-6:
        raise InputError(path, "R_rect / Tr_velo_to_cam is singular")
    return calib


def write_calib(path: str | Path, calib: Calib) -> None:
    """Write ``calib`` in the object-devkit spelling (``P2:``, ``R0_rect:``, ``Tr_velo_to_cam:``).

    Written to a temporary file then renamed, so a reader never sees half a file.
    """
    lines = []
    if calib.P2 is not None:
        lines.append(_format_line("P2", calib.P2))
    lines.append(_format_line("R0_rect", calib.R_rect))
    lines.append(_format_line("Tr_velo_to_cam", calib.Tr_velo_to_cam))
    write_text_atomic(Path(path), "".join(lines))


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and os.replace."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (autolabel.atomic_file's policy)."""
    write_atomic(path, data)


def _format_line(key: str, matrix: np.ndarray) -> str:
    # %.12e keeps float64 exact enough that write -> read reproduces boxes to ~1e-12.
    return f"{key}: " + " ".join(f"{v:.12e}" for v in np.ravel(matrix)) + "\n"
