"""Pinhole camera maths shared by the simulator and perception (pure numpy, no MuJoCo).

Conventions
-----------
* Intrinsics ``(fx, fy, cx, cy)`` in pixels, OpenCV style: pixel ``(u, v)`` = (column, row),
  row 0 at the top, pixel centres at integer coordinates (so the image centre of a W x H
  image is ``((W - 1) / 2, (H - 1) / 2)``).
* Camera poses are given in the **optical frame**: x right, y down, z forward (out of the
  lens), as in OpenCV and ROS ``*_optical_frame``. MuJoCo cameras look along their local -z
  with y up; :func:`optical_from_mujoco` converts.
* Quaternions are ``(w, x, y, z)``, as in MuJoCo.
* Depth is the z coordinate in the optical frame (distance along the optical axis, not the
  ray length), in metres, as a depth camera (Kinect) reports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# MuJoCo camera frame (x right, y up, z backward) -> optical frame (x right, y down, z forward).
_MJ_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a ``width`` x ``height`` image (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> Intrinsics:
    """Intrinsics of a MuJoCo-style camera: ``fovy`` is the full vertical field of view and
    pixels are square (MuJoCo derives the horizontal FOV from the aspect ratio)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    return Intrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = np.array([0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s])
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array([(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s])
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def optical_from_mujoco(r_mj: np.ndarray) -> np.ndarray:
    """Optical-frame rotation (x right, y down, z forward) from a MuJoCo camera rotation
    (x right, y up, looking along -z); both map camera axes into the parent frame."""
    return np.asarray(r_mj, dtype=float).reshape(3, 3) @ _MJ_TO_OPTICAL


def _pose(position: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(position, dtype=float).reshape(3), quat_to_matrix(quat)


def to_camera(points: np.ndarray, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Points (N, 3) from the parent (base) frame into the optical frame of a camera whose
    optical-frame pose in that parent is ``position``, ``quat``."""
    p, r = _pose(position, quat)
    return (np.atleast_2d(np.asarray(points, dtype=float)) - p) @ r


def from_camera(points_cam: np.ndarray, position: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Points (N, 3) from the optical frame into the parent (base) frame."""
    p, r = _pose(position, quat)
    return np.atleast_2d(np.asarray(points_cam, dtype=float)) @ r.T + p


def project(points: np.ndarray, intr: Intrinsics, position: np.ndarray | None = None,
            quat: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) as (u, v) and depths (N,) of 3D points.

    With ``position``/``quat`` (the optical-frame camera pose) the points are in that parent
    (base) frame, otherwise already in the optical frame. Points behind the camera get NaN
    pixels (their depth is still returned, <= 0)."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if position is not None or quat is not None:
        if position is None or quat is None:
            raise ValueError("give both position and quat, or neither")
        pts = to_camera(pts, position, quat)
    z = pts[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, intr.fx * pts[:, 0] / z + intr.cx, np.nan)
        v = np.where(z > 0, intr.fy * pts[:, 1] / z + intr.cy, np.nan)
    return np.stack([u, v], axis=1), z


def backproject(u: np.ndarray, v: np.ndarray, depth: np.ndarray, intr: Intrinsics,
                position: np.ndarray | None = None, quat: np.ndarray | None = None) -> np.ndarray:
    """3D points (N, 3) from pixel coordinates and depths (optical-axis z, metres).

    Returned in the optical frame, or in the parent (base) frame when the camera pose is
    given. Inverse of :func:`project`."""
    u = np.asarray(u, dtype=float).ravel()
    v = np.asarray(v, dtype=float).ravel()
    z = np.asarray(depth, dtype=float).ravel()
    pts = np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=1)
    if position is not None or quat is not None:
        if position is None or quat is None:
            raise ValueError("give both position and quat, or neither")
        pts = from_camera(pts, position, quat)
    return pts


def depth_to_points(depth: np.ndarray, intr: Intrinsics, stride: int = 1) -> np.ndarray:
    """Point cloud (H', W', 3) in the optical frame from a depth image (H, W) in metres;
    ``stride`` subsamples rows and columns. Pixels with depth <= 0 or NaN give NaN points."""
    d = np.asarray(depth, dtype=float)[::stride, ::stride]
    rows, cols = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    d = np.where(d > 0, d, np.nan)
    return np.stack([(cols - intr.cx) * d / intr.fx, (rows - intr.cy) * d / intr.fy, d], axis=-1)


def depth_from_reversed_z(zbuf: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Metric depth (float32, metres along the optical axis) from an OpenGL depth buffer
    rendered with reversed Z (MuJoCo's ``mjDEPTH_ZEROFAR``: 1 at the near plane, 0 at the
    far plane) and a perspective projection with clip planes ``znear``, ``zfar``.

    Inverting the projection: z_window = n (f - d) / (d (f - n))  =>  d = f n / (z (f - n) + n).
    Computed in float64, because the buffer resolution is finest near 0 (far away)."""
    z = np.asarray(zbuf, dtype=np.float64)
    n, f = float(znear), float(zfar)
    return (f * n / (z * (f - n) + n)).astype(np.float32)
