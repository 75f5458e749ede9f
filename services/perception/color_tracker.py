"""HSV colour tracking of blocks in an RGB-D frame (thesis §5.2.1), located in the base frame.

Per colour: threshold in HSV (OpenCV's 0-180 hue scale; several ranges per colour, because
red wraps around hue 0), clean the mask with a morphological close (fills stud highlights)
and optionally an open (drops speckles; off by default, because a block 1.2 m from a 480x360
camera is only ~8 px across its short side), find the outer contours, keep the largest blob(s) above a
minimum area. For each blob:

* centroid (contour moments) and area in pixels;
* the blob's pixels with a valid depth (finite, inside ``[min_depth, max_depth]``) are
  back-projected with the intrinsics (:func:`protocol.cameras.backproject`) and moved to
  the base frame with the camera pose; pixels whose depth is far from the blob's median
  (``depth_tolerance``: edge pixels that hit the table behind, sensor noise) are dropped.
  Too few valid pixels (``min_valid_fraction``): no detection, never a guess;
* the camera sees the block's **top surface** and, at the head camera's oblique view, its
  front and side faces. The points of a side face lie on the block's outline in the table
  plane, so x, y are the centre of the minimum-area rectangle around all points' x, y (the
  footprint; a plain centroid of the pixels would be pulled towards the camera by the
  front face). z is the height of the top face (:func:`top_height`: the most populated
  height, so neither the studs above it nor the side faces below it bias it). With
  ``ColorSpec.block_height`` > 0 the reported position is the block's **centre**: half a
  block height below that top surface, along base z (the table plane is horizontal in the
  base frame); studs are not part of the height. With 0 it is the top surface;
* yaw about base z from the same rectangle, in the table plane (not in the image, where
  perspective skews angles), of the long side, in (-pi/2, pi/2] (a rectangle's yaw is only
  defined modulo pi). Unreliable when the blob is only a few pixels across or cut by the
  image border (then the centre is biased too: the footprint is incomplete; such a
  detection is flagged ``clipped`` and its confidence halved).

Pure: arrays in, dataclasses out; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from protocol.cameras import Intrinsics, backproject, from_camera
from services.perception.grasps import fold_pi

# One HSV box: (h_lo, s_lo, v_lo, h_hi, s_hi, v_hi), inclusive, H in 0-180, S and V in 0-255.
HsvRange = tuple[int, int, int, int, int, int]

# Named colours. Red is the thesis' H 160-180, S 100-255, V 100-255 plus its wrap-around
# 0-10: rendered (and many real) reds sit at hue 0. Blue accepts darker pixels (V >= 50)
# because the shaded faces of a blue block fall to V ~ 90.
COLOR_PRESETS: dict[str, tuple[HsvRange, ...]] = {
    "red": ((160, 100, 100, 180, 255, 255), (0, 100, 100, 10, 255, 255)),
    "blue": ((100, 100, 50, 130, 255, 255),),
    "green": ((40, 80, 50, 85, 255, 255),),
    "yellow": ((20, 100, 100, 35, 255, 255),),
}


def _check_range(r: Sequence[int], where: str) -> None:
    if len(r) != 6:
        raise ValueError(f"{where}: an HSV range needs 6 values (h_lo, s_lo, v_lo, h_hi, s_hi, "
                         f"v_hi), got {list(r)!r}")
    h_lo, s_lo, v_lo, h_hi, s_hi, v_hi = r
    if not (0 <= h_lo <= h_hi <= 180 and 0 <= s_lo <= s_hi <= 255 and 0 <= v_lo <= v_hi <= 255):
        raise ValueError(f"{where}: HSV range {list(r)!r} out of order or out of bounds "
                         "(H 0-180, S and V 0-255, lo <= hi)")


@dataclass(frozen=True)
class ColorSpec:
    """What to look for: objects called ``label`` of one colour (one or more HSV boxes)."""

    label: str
    ranges: tuple[HsvRange, ...]
    max_objects: int = 1  # the largest blobs kept, largest first
    min_area_px: float = 8.0  # smaller blobs are noise
    block_height: float = 0.0  # m; > 0: report the centre, half this below the seen top
    depth_tolerance: float | None = None  # m; this label's, instead of the tracker's (an object seen end-on over more depth than a block: the obstacle wall)

    def __post_init__(self) -> None:
        if not self.label:
            raise ValueError("ColorSpec.label must not be empty")
        if not self.ranges:
            raise ValueError(f"ColorSpec {self.label!r}: needs at least one HSV range")
        object.__setattr__(self, "ranges", tuple(tuple(int(v) for v in r) for r in self.ranges))
        for r in self.ranges:
            _check_range(r, f"ColorSpec {self.label!r}")
        if self.max_objects < 1 or self.min_area_px < 1:
            raise ValueError(f"ColorSpec {self.label!r}: max_objects and min_area_px must be >= 1")
        if not (math.isfinite(self.block_height) and 0.0 <= self.block_height < 1.0):
            raise ValueError(f"ColorSpec {self.label!r}: block_height must be in [0, 1) m")
        if self.depth_tolerance is not None and not (
                math.isfinite(self.depth_tolerance) and self.depth_tolerance > 0.0):
            raise ValueError(f"ColorSpec {self.label!r}: depth_tolerance must be > 0 m")

    @classmethod
    def preset(cls, label: str, color: str, **kw: float) -> ColorSpec:
        """A spec from a named colour of :data:`COLOR_PRESETS`."""
        if color not in COLOR_PRESETS:
            raise ValueError(f"unknown colour {color!r}; presets: {', '.join(COLOR_PRESETS)}")
        return cls(label, COLOR_PRESETS[color], **kw)


@dataclass(frozen=True)
class TrackerConfig:
    """Mask cleanup and depth validity; every field is checked in ``__post_init__``."""

    close_px: int = 3  # morphological close kernel (px): fills small holes; <= 1 = off
    open_px: int = 0  # morphological open kernel (px): drops speckles; <= 1 = off (blocks at
    # 1.2 m are only ~5 px wide at 320x240, so opening would eat them)
    min_depth: float = 0.05  # m; nearer depth readings are invalid
    max_depth: float = 8.0  # m; farther readings are invalid (a renderer's far plane, no return)
    # 0.05 m: an edge pixel whose depth is the table 5-10 cm behind a block is dropped (at
    # 0.15 m one such pixel stretched B to 74 mm and put it 7 mm off: eval seed 2019). A
    # larger object gets its own (ColorSpec.depth_tolerance).
    depth_tolerance: float = 0.05  # m; blob pixels farther than this from the median depth drop
    min_valid_fraction: float = 0.5  # of a blob's pixels need valid depth, else no detection
    min_valid_px: int = 4  # and at least this many
    height_bin: float = 0.003  # m; histogram bin for finding the top face's height

    def __post_init__(self) -> None:
        if not 0.0 < self.min_depth < self.max_depth or not math.isfinite(self.max_depth):
            raise ValueError("need 0 < min_depth < max_depth (finite)")
        if not (self.depth_tolerance > 0.0 and self.height_bin > 0.0):
            raise ValueError("depth_tolerance and height_bin must be positive")
        if not 0.0 < self.min_valid_fraction <= 1.0 or self.min_valid_px < 3:
            raise ValueError("min_valid_fraction must be in (0, 1] and min_valid_px >= 3")


@dataclass(frozen=True)
class Blob:
    """A connected region of one colour in the image."""

    contour: np.ndarray  # (N, 1, 2) int32, OpenCV contour
    centroid: tuple[float, float]  # (u, v) pixels, of the filled contour
    area_px: float  # mask pixels inside the contour
    rows: np.ndarray  # (area_px,) row (v) of each of those pixels
    cols: np.ndarray  # (area_px,) column (u)
    clipped: bool  # touches the image border: part of the object may be outside the view


@dataclass(frozen=True)
class Detection:
    """One object located in the base frame."""

    label: str
    position: np.ndarray  # (3,) m, base frame: the block centre, or its top with height 0
    pixel: tuple[float, float]  # (u, v) blob centroid
    yaw: float  # rad about base z, in (-pi/2, pi/2]
    area_px: float
    confidence: float  # fraction of the blob's pixels with usable depth, halved when clipped
    clipped: bool = False  # cut by the image border: centre and yaw are biased
    top_points: int = 0  # how many points the top-face height rests on
    extra: dict[str, float] = field(default_factory=dict)


def color_mask(hsv: np.ndarray, spec: ColorSpec, config: TrackerConfig) -> np.ndarray:
    """uint8 mask (0/255) of the pixels in any of the spec's HSV boxes, cleaned up."""
    mask = np.zeros(hsv.shape[:2], np.uint8)
    for h_lo, s_lo, v_lo, h_hi, s_hi, v_hi in spec.ranges:
        mask |= cv2.inRange(hsv, (h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi))
    if config.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_px,) * 2, np.uint8))
    if config.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_px,) * 2, np.uint8))
    return mask


def find_blobs(mask: np.ndarray, min_area_px: float, max_blobs: int) -> list[Blob]:
    """The largest outer contours of a mask with their pixels, largest first."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    height, width = mask.shape
    blobs = []
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area_px:  # cheap reject of speckles before filling
            continue
        # Fill the contour inside its bounding box only; count mask pixels, not the polygon
        # area (which misses half the boundary pixels and is 0 for a one-pixel line).
        region = np.zeros((h, w), np.uint8)
        cv2.drawContours(region, [c], -1, 255, cv2.FILLED, offset=(-x, -y))
        r, k = np.nonzero(region & mask[y:y + h, x:x + w])
        if r.size < min_area_px:
            continue
        m = cv2.moments(region, binaryImage=True)
        centroid = (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])
        clipped = x == 0 or y == 0 or x + w == width or y + h == height
        blobs.append(Blob(c, centroid, float(r.size), r + y, k + x, clipped))
    blobs.sort(key=lambda b: -b.area_px)
    return blobs[:max_blobs]


def _rect_yaw(xy: np.ndarray) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Centre, yaw of the long side in (-pi/2, pi/2] and (long, short) size of the
    minimum-area rectangle around 2D points."""
    (cx, cy), (w, h), angle = cv2.minAreaRect(xy.astype(np.float32))
    yaw = math.radians(angle)
    if h > w:  # make the angle that of the long side
        yaw += math.pi / 2
        w, h = h, w
    return np.array([cx, cy]), fold_pi(yaw), (w, h)


def top_height(z: np.ndarray, bin_width: float) -> tuple[float, int]:
    """Height of the top face and how many points lie on it.

    A horizontal face puts all its points at one height while the side faces the oblique
    camera sees spread theirs over the block's height: the most populated height bin is the
    top face (studs cover less of it than the slab between them). Refined as the median of
    the points within one bin of that bin's centre; ties go to the higher bin."""
    lo = float(z.min())
    idx = np.floor((z - lo) / bin_width).astype(np.int64)
    counts = np.bincount(idx)
    best = len(counts) - 1 - int(np.argmax(counts[::-1]))
    centre = lo + (best + 0.5) * bin_width
    near = np.abs(z - centre) <= bin_width
    return float(np.median(z[near])), int(near.sum())


def locate_blob(blob: Blob, depth: np.ndarray, intr: Intrinsics, cam_position: np.ndarray,
                cam_quat: np.ndarray, spec: ColorSpec, config: TrackerConfig) -> Detection | None:
    """The blob in the base frame, or None when its depth is unusable."""
    rows, cols = blob.rows, blob.cols
    d = depth[rows, cols].astype(np.float64)
    valid = np.isfinite(d) & (d >= config.min_depth) & (d <= config.max_depth)
    if valid.sum() < max(config.min_valid_px, config.min_valid_fraction * rows.size):
        return None
    med = float(np.median(d[valid]))
    tolerance = spec.depth_tolerance if spec.depth_tolerance is not None else config.depth_tolerance
    valid &= np.abs(d - med) <= tolerance
    n_valid = int(valid.sum())
    if n_valid < max(config.min_valid_px, config.min_valid_fraction * rows.size):
        return None
    pts_cam = backproject(cols[valid], rows[valid], d[valid], intr)
    pts = from_camera(pts_cam, cam_position, cam_quat)
    # Every visible point of a box lies above its footprint, the side faces' points on its
    # edges: the rectangle around all points' x, y is the footprint, centre and yaw.
    centre_xy, yaw, (length, width) = _rect_yaw(pts[:, :2])
    top_z, n_top = top_height(pts[:, 2], config.height_bin)
    position = np.array([centre_xy[0], centre_xy[1], top_z - spec.block_height / 2.0])
    if not np.all(np.isfinite(position)):
        return None
    confidence = n_valid / rows.size * (0.5 if blob.clipped else 1.0)
    return Detection(spec.label, position, blob.centroid, yaw, blob.area_px, confidence,
                     blob.clipped, n_top,
                     {"top_z": top_z, "length": float(length), "width": float(width)})


def track(rgb: np.ndarray, depth: np.ndarray, intr: Intrinsics, cam_position: np.ndarray,
          cam_quat: np.ndarray, specs: Sequence[ColorSpec],
          config: TrackerConfig | None = None) -> list[Detection]:
    """Detect every spec's objects in an RGB (H, W, 3) uint8 image with its registered depth
    (H, W) in metres along the optical axis; ``cam_position``/``cam_quat`` (w, x, y, z) are
    the optical-frame camera pose in the base frame. Objects whose depth is unusable are
    left out."""
    cfg = config or TrackerConfig()
    rgb = np.asarray(rgb)
    depth = np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth {depth.shape} does not match the image {rgb.shape[:2]}")
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    out: list[Detection] = []
    for spec in specs:
        mask = color_mask(hsv, spec, cfg)
        for blob in find_blobs(mask, spec.min_area_px, spec.max_objects):
            det = locate_blob(blob, depth, intr, np.asarray(cam_position),
                              np.asarray(cam_quat), spec, cfg)
            if det is not None:
                out.append(det)
    return out
