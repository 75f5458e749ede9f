"""Object recognition from a top-down wrist-camera image (thesis §3.3.1; pure: arrays in, arrays out).

Pipeline:

1. **Extraction.** Object pixels are those that differ from an image of the empty workbench
   taken from the same pose (background difference); without one, those far in colour from
   the bench grey. The mask is opened (drops speckles) and closed (fills stud highlights).
2. **Boxes.** Each outer contour's smallest rotated rectangle (``cv2.minAreaRect``): centre
   and size in pixels, angle of the long side in the image, folded modulo pi (a box looks
   the same turned half a turn).
3. **Crop.** The box is cut out turned upright (long side horizontal) and scaled so its long
   side is ``crop_long_px``, together with its part of the mask.
4. **Feature.** SIFT descriptors of the crop quantised on a k-means visual vocabulary into a
   bag-of-words histogram (L1-normalised), followed by an HSV colour histogram of the object
   pixels (L1-normalised); the two are weighted by ``colour_weight``.
5. **Classification.** k nearest neighbours (Euclidean) among the training features. A
   prediction ranks every class: by neighbour votes, then by the distance of the class's
   nearest training sample, so the runner-up is there when the best guess turns out wrong.

:class:`Recogniser` fits and saves/loads the vocabulary and the training features.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from sklearn.cluster import KMeans
from sklearn.neighbors import KNeighborsClassifier

from services.perception.grasps import fold_pi
from services.runtime.files import atomic_write

MODEL_FORMAT = "lfd-recogniser"
MODEL_VERSION = 1
JSON_NAME = "recogniser.json"
NPZ_NAME = "recogniser.npz"


@dataclass(frozen=True)
class RecogniserConfig:
    """Extraction, feature and classifier settings; every field is checked in ``__post_init__``."""

    vocabulary_size: int = 50  # visual words (k-means clusters of SIFT descriptors); the thesis gives no number
    colour_bins: tuple[int, int, int] = (18, 4, 4)  # HSV histogram bins for H (0-180), S, V
    colour_weight: float = 0.5  # share of the colour histogram in the feature (1 - it: bag of words)
    k_neighbours: int = 3  # neighbours that vote in the kNN classifier
    diff_threshold: int = 25  # background difference: object where a channel differs by more (0-255)
    colour_distance: float = 40.0  # fallback without a background: object where RGB is this far from the bench
    bench_rgb: tuple[int, int, int] | None = None  # the bench colour for the fallback; None: the image median
    open_px: int = 3  # morphological open kernel (px), drops speckles; <= 1 = off
    close_px: int = 5  # morphological close kernel (px), fills highlights and stud edges; <= 1 = off
    min_area_px: int = 40  # smaller blobs are noise
    max_area_fraction: float = 0.25  # larger blobs (of the image) are not an object (a moved camera, a hand)
    crop_long_px: int = 96  # crops are scaled so the box's long side has this many pixels
    crop_margin_px: int = 4  # context kept around the box in the crop (px, after scaling)
    sift_contrast: float = 0.02  # SIFT contrastThreshold; lower than OpenCV's 0.04: small crops
    min_keypoints: int = 4  # fewer detected keypoints: descriptors on a dense grid instead
    dense_step_px: int = 12  # spacing (and keypoint size) of that grid in the crop
    max_training_descriptors: int = 20000  # k-means sees at most this many (random subset)
    seed: int = 0  # k-means initialisation and descriptor subsampling

    def __post_init__(self) -> None:
        ints = {"vocabulary_size": 2, "k_neighbours": 1, "diff_threshold": 1, "min_area_px": 1,
                "crop_long_px": 16, "crop_margin_px": 0, "min_keypoints": 0, "dense_step_px": 2,
                "max_training_descriptors": 2, "open_px": 0, "close_px": 0}
        for name, low in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                raise ValueError(f"RecogniserConfig.{name} must be an integer >= {low}, got {v!r}")
        if self.diff_threshold > 254:
            raise ValueError(f"RecogniserConfig.diff_threshold must be <= 254, got {self.diff_threshold}")
        if not isinstance(self.seed, int | np.integer) or isinstance(self.seed, bool):
            raise ValueError(f"RecogniserConfig.seed must be an integer, got {self.seed!r}")
        bins = tuple(self.colour_bins)
        if len(bins) != 3 or not all(isinstance(b, int | np.integer) and 1 <= b <= 64 for b in bins):
            raise ValueError(f"RecogniserConfig.colour_bins must be 3 integers in 1-64, got {self.colour_bins!r}")
        object.__setattr__(self, "colour_bins", tuple(int(b) for b in bins))
        if not (math.isfinite(self.colour_weight) and 0.0 <= self.colour_weight <= 1.0):
            raise ValueError(f"RecogniserConfig.colour_weight must be in [0, 1], got {self.colour_weight!r}")
        if not (math.isfinite(self.colour_distance) and self.colour_distance > 0):
            raise ValueError(f"RecogniserConfig.colour_distance must be > 0, got {self.colour_distance!r}")
        if not (math.isfinite(self.max_area_fraction) and 0.0 < self.max_area_fraction <= 1.0):
            raise ValueError("RecogniserConfig.max_area_fraction must be in (0, 1], got "
                             f"{self.max_area_fraction!r}")
        if not (math.isfinite(self.sift_contrast) and self.sift_contrast > 0):
            raise ValueError(f"RecogniserConfig.sift_contrast must be > 0, got {self.sift_contrast!r}")
        if self.bench_rgb is not None:
            rgb = tuple(self.bench_rgb)
            if len(rgb) != 3 or not all(isinstance(c, int | np.integer) and 0 <= c <= 255 for c in rgb):
                raise ValueError(f"RecogniserConfig.bench_rgb must be 3 integers in 0-255 or None, "
                                 f"got {self.bench_rgb!r}")
            object.__setattr__(self, "bench_rgb", tuple(int(c) for c in rgb))

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, obj: object) -> RecogniserConfig:
        if not isinstance(obj, dict):
            raise ValueError("recogniser config must be a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(obj) - names)
        if unknown:
            raise ValueError(f"recogniser config has unknown fields {unknown}")
        kw = dict(obj)
        for key in ("colour_bins", "bench_rgb"):
            if isinstance(kw.get(key), list):
                kw[key] = tuple(kw[key])
        return cls(**kw)


DEFAULT_CONFIG = RecogniserConfig()


# --------------------------------------------------------------------------- input checks


def check_image(image: object, what: str = "image") -> np.ndarray:
    """``image`` as an (H, W, 3) uint8 array, else a ValueError saying what is wrong."""
    a = np.asarray(image)
    if a.size == 0:
        raise ValueError(f"{what} is empty (shape {a.shape})")
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what} must be (H, W, 3) RGB, got shape {a.shape}")
    if a.dtype != np.uint8:
        raise ValueError(f"{what} must be uint8, got {a.dtype}")
    return a


def _check_mask(mask: object, shape: tuple[int, int], what: str = "mask") -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {m.shape}")
    if m.dtype == bool:
        return m.astype(np.uint8) * 255
    if m.dtype != np.uint8:
        raise ValueError(f"{what} must be uint8 or bool, got {m.dtype}")
    return m


# --------------------------------------------------------------------------- extraction


@dataclass(frozen=True)
class Box:
    """The smallest rotated rectangle around one object's pixels."""

    centre: tuple[float, float]  # (u, v) px
    size: tuple[float, float]  # (long, short) side lengths, px
    angle: float  # rad, of the long side from +u towards +v (image), in (-pi/2, pi/2]
    area_px: float  # object pixels inside the contour
    clipped: bool  # touches the image border: part of the object may be outside
    contour: np.ndarray  # (N, 1, 2) int32, OpenCV contour

    def corners(self) -> np.ndarray:
        """(4, 2) corner pixels, in order round the box."""
        (u, v), (length, width) = self.centre, self.size
        along = np.array([math.cos(self.angle), math.sin(self.angle)]) * length / 2
        across = np.array([-math.sin(self.angle), math.cos(self.angle)]) * width / 2
        c = np.array([u, v])
        return np.array([c + along + across, c - along + across, c - along - across,
                         c + along - across])


def object_mask(image: np.ndarray, background: np.ndarray | None = None,
                config: RecogniserConfig = DEFAULT_CONFIG) -> np.ndarray:
    """uint8 mask (0/255) of object pixels: the background difference, or without a
    background the pixels far in colour from the bench."""
    img = check_image(image)
    if background is not None:
        bg = check_image(background, "background")
        if bg.shape != img.shape:
            raise ValueError(f"background shape {bg.shape} differs from the image's {img.shape}")
        diff = cv2.absdiff(img, bg).max(axis=2)
        mask = np.where(diff > config.diff_threshold, 255, 0).astype(np.uint8)
    else:
        if config.bench_rgb is not None:
            bench = np.array(config.bench_rgb, dtype=np.float32)
        else:
            # Looking down on the bench, most of the image is bench.
            bench = np.median(img.reshape(-1, 3), axis=0).astype(np.float32)
        dist = np.linalg.norm(img.astype(np.float32) - bench, axis=2)
        mask = np.where(dist > config.colour_distance, 255, 0).astype(np.uint8)
    if config.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_px,) * 2, np.uint8))
    if config.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_px,) * 2, np.uint8))
    return mask


def boxes_from_mask(mask: np.ndarray, config: RecogniserConfig = DEFAULT_CONFIG) -> list[Box]:
    """One :class:`Box` per outer contour of plausible size, largest first."""
    m = np.asarray(mask)
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"mask must be a non-empty 2-D array, got shape {m.shape}")
    m = _check_mask(m, m.shape)
    height, width = m.shape
    max_area = config.max_area_fraction * height * width
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < config.min_area_px:
            continue
        region = np.zeros((h, w), np.uint8)
        cv2.drawContours(region, [c], -1, 255, cv2.FILLED, offset=(-x, -y))
        area = float(np.count_nonzero(region & m[y:y + h, x:x + w]))
        if not config.min_area_px <= area <= max_area:
            continue
        rect = cv2.minAreaRect(c)
        pts = cv2.boxPoints(rect)
        # The long side's direction from the corners, whatever minAreaRect's angle convention.
        e0, e1 = pts[1] - pts[0], pts[2] - pts[1]
        long_edge, length, short = ((e0, np.hypot(*e0), np.hypot(*e1)) if np.hypot(*e0) >= np.hypot(*e1)
                                    else (e1, np.hypot(*e1), np.hypot(*e0)))
        angle = fold_pi(math.atan2(float(long_edge[1]), float(long_edge[0])))
        clipped = x == 0 or y == 0 or x + w == width or y + h == height
        out.append(Box((float(rect[0][0]), float(rect[0][1])), (float(length), float(short)),
                       angle, area, clipped, c))
    out.sort(key=lambda b: -b.area_px)
    return out


def find_objects(image: np.ndarray, background: np.ndarray | None = None,
                 config: RecogniserConfig = DEFAULT_CONFIG) -> tuple[list[Box], np.ndarray]:
    """The objects' boxes in ``image`` (largest first; empty when there are none) and the mask."""
    mask = object_mask(image, background, config)
    return boxes_from_mask(mask, config), mask


@dataclass(frozen=True)
class ObjectCrop:
    """An object cut out upright: RGB (h, w, 3) uint8 and its mask (h, w) uint8 0/255."""

    rgb: np.ndarray
    mask: np.ndarray


def crop_object(image: np.ndarray, mask: np.ndarray | None, box: Box,
                config: RecogniserConfig = DEFAULT_CONFIG) -> ObjectCrop:
    """The box cut out with its long side horizontal, scaled to ``crop_long_px``."""
    img = check_image(image)
    m = (np.full(img.shape[:2], 255, np.uint8) if mask is None
         else _check_mask(mask, img.shape[:2]))
    length, width = box.size
    if not (length > 0 and math.isfinite(length) and math.isfinite(width)):
        raise ValueError(f"box size must be positive and finite, got {box.size}")
    scale = config.crop_long_px / length
    margin = config.crop_margin_px
    out_w = config.crop_long_px + 2 * margin
    out_h = max(int(round(width * scale)), 4) + 2 * margin
    # Image -> crop: rotate the long side onto +u about the box centre, scale, then move the
    # centre to the crop's centre.
    c, s = math.cos(box.angle) * scale, math.sin(box.angle) * scale
    u0, v0 = box.centre
    cu, cv = (out_w - 1) / 2.0, (out_h - 1) / 2.0
    warp = np.array([[c, s, cu - c * u0 - s * v0], [-s, c, cv + s * u0 - c * v0]])
    rgb = cv2.warpAffine(img, warp, (out_w, out_h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    cm = cv2.warpAffine(m, warp, (out_w, out_h), flags=cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return ObjectCrop(rgb, cm)


def extract_objects(image: np.ndarray, background: np.ndarray | None = None,
                    config: RecogniserConfig = DEFAULT_CONFIG, include_clipped: bool = False
                    ) -> list[tuple[Box, ObjectCrop]]:
    """Every object of an image (largest first) with its upright crop; boxes cut by the image
    border are left out unless ``include_clipped`` (their centre and angle are off)."""
    boxes, mask = find_objects(image, background, config)
    return [(b, crop_object(image, mask, b, config)) for b in boxes
            if include_clipped or not b.clipped]


def as_crop(item: ObjectCrop | np.ndarray, what: str = "crop") -> ObjectCrop:
    """An :class:`ObjectCrop`, or a plain RGB image taken whole as one object."""
    if isinstance(item, ObjectCrop):
        rgb = check_image(item.rgb, f"{what}.rgb")
        return ObjectCrop(rgb, _check_mask(item.mask, rgb.shape[:2], f"{what}.mask"))
    rgb = check_image(item, what)
    return ObjectCrop(rgb, np.full(rgb.shape[:2], 255, np.uint8))


# --------------------------------------------------------------------------- features

_SIFT: dict[float, cv2.SIFT] = {}


def _sift(contrast: float) -> cv2.SIFT:
    if contrast not in _SIFT:
        _SIFT[contrast] = cv2.SIFT_create(contrastThreshold=contrast)
    return _SIFT[contrast]


def sift_descriptors(crop: ObjectCrop, config: RecogniserConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(n, 128) float32 SIFT descriptors of the crop's object (on a dense grid when fewer than
    ``min_keypoints`` are detected: a small plain object has few corners)."""
    grey = cv2.cvtColor(crop.rgb, cv2.COLOR_RGB2GRAY)
    # The object plus a rim: keypoints on its outline belong to it.
    near = cv2.dilate(crop.mask, np.ones((5, 5), np.uint8))
    sift = _sift(config.sift_contrast)
    keypoints, desc = sift.detectAndCompute(grey, near)
    if desc is None or len(keypoints) < config.min_keypoints:
        step = config.dense_step_px
        h, w = grey.shape
        grid = [cv2.KeyPoint(float(x), float(y), float(step))
                for y in range(step // 2, h, step) for x in range(step // 2, w, step)
                if near[y, x]]
        if not grid:  # a sliver thinner than the grid: one keypoint at the centre
            grid = [cv2.KeyPoint((w - 1) / 2.0, (h - 1) / 2.0, float(step))]
        _, desc = sift.compute(grey, grid)
    if desc is None:
        return np.empty((0, 128), np.float32)
    return desc.astype(np.float32)


def colour_histogram(crop: ObjectCrop, bins: tuple[int, int, int]) -> np.ndarray:
    """L1-normalised HSV histogram (prod(bins),) of the crop's object pixels."""
    if not crop.mask.any():
        raise ValueError("crop has no object pixels (empty mask)")
    hsv = cv2.cvtColor(crop.rgb, cv2.COLOR_RGB2HSV)
    hist = cv2.calcHist([hsv], [0, 1, 2], crop.mask, list(bins), [0, 180, 0, 256, 0, 256])
    hist = hist.ravel().astype(np.float64)
    return hist / hist.sum()


def quantise(descriptors: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """L1-normalised bag-of-words histogram (K,) of descriptors on a (K, 128) vocabulary
    (zeros when there are no descriptors)."""
    k = vocabulary.shape[0]
    if len(descriptors) == 0:
        return np.zeros(k)
    d = descriptors.astype(np.float64)
    v = vocabulary.astype(np.float64)
    # Squared distances without the (n, K, 128) temporary.
    d2 = (d * d).sum(1)[:, None] - 2.0 * d @ v.T + (v * v).sum(1)[None, :]
    words = np.argmin(d2, axis=1)
    hist = np.bincount(words, minlength=k).astype(np.float64)
    return hist / hist.sum()


def combine(bow: np.ndarray, colour: np.ndarray, colour_weight: float) -> np.ndarray:
    """The augmented feature: weighted bag of words followed by the weighted colour histogram."""
    return np.concatenate([(1.0 - colour_weight) * bow, colour_weight * colour])


# --------------------------------------------------------------------------- classifier


@dataclass(frozen=True)
class ClassScore:
    """One class in a prediction's ranking."""

    label: str
    votes: int  # among the k nearest training samples
    distance: float  # to this class's nearest training sample (feature units)


@dataclass(frozen=True)
class Prediction:
    """Every known class, best first: most votes, then nearest sample."""

    ranking: tuple[ClassScore, ...]

    @property
    def label(self) -> str:
        return self.ranking[0].label

    @property
    def votes(self) -> int:
        return self.ranking[0].votes


class Recogniser:
    """Visual vocabulary + kNN over augmented features. ``fit`` then ``predict``; ``save`` and
    ``load`` keep both in a directory."""

    def __init__(self, config: RecogniserConfig | None = None) -> None:
        self.config = config or RecogniserConfig()
        self.vocabulary: np.ndarray | None = None  # (K, 128) float32 word centres
        self.features: np.ndarray | None = None  # (n, K + colour dims) training features
        self.labels: np.ndarray | None = None  # (n,) str
        self._knn: KNeighborsClassifier | None = None

    @property
    def fitted(self) -> bool:
        return self._knn is not None

    @property
    def classes(self) -> list[str]:
        return [] if self.labels is None else sorted(set(self.labels.tolist()))

    @staticmethod
    def _crops(crops: Sequence[ObjectCrop | np.ndarray]) -> list[ObjectCrop]:
        return [as_crop(c, f"crop {i}") for i, c in enumerate(crops)]

    def fit(self, crops: Sequence[ObjectCrop | np.ndarray], labels: Sequence[str]) -> Recogniser:
        """Learn the vocabulary from the crops' SIFT descriptors, then the kNN on their features.
        Crops are :class:`ObjectCrop` or RGB images (taken whole)."""
        cfg = self.config
        items = self._crops(list(crops))
        labels = [str(x) for x in labels]
        if not items:
            raise ValueError("no training objects: fit needs at least one crop")
        if len(labels) != len(items):
            raise ValueError(f"{len(items)} crops but {len(labels)} labels")
        if any(not x for x in labels):
            raise ValueError("labels must be non-empty strings")
        if len(items) < cfg.k_neighbours:
            raise ValueError(f"{len(items)} training objects, fewer than "
                             f"RecogniserConfig.k_neighbours={cfg.k_neighbours}")
        descs = [sift_descriptors(c, cfg) for c in items]
        pool = np.concatenate(descs)
        if len(pool) < cfg.vocabulary_size:
            raise ValueError(f"the training crops gave {len(pool)} SIFT descriptors, fewer than "
                             f"RecogniserConfig.vocabulary_size={cfg.vocabulary_size}")
        rng = np.random.default_rng(cfg.seed)
        if len(pool) > cfg.max_training_descriptors:
            pool = pool[rng.choice(len(pool), cfg.max_training_descriptors, replace=False)]
        km = KMeans(n_clusters=cfg.vocabulary_size, n_init=3, random_state=cfg.seed).fit(pool)
        self.vocabulary = km.cluster_centers_.astype(np.float32)
        self.features = np.stack([self._feature(c, d) for c, d in zip(items, descs, strict=True)])
        self.labels = np.array(labels)
        self._fit_knn()
        return self

    def _fit_knn(self) -> None:
        assert self.features is not None and self.labels is not None
        self._knn = KNeighborsClassifier(n_neighbors=self.config.k_neighbours).fit(
            self.features, self.labels)

    def _feature(self, crop: ObjectCrop, desc: np.ndarray | None = None) -> np.ndarray:
        assert self.vocabulary is not None
        cfg = self.config
        d = sift_descriptors(crop, cfg) if desc is None else desc
        return combine(quantise(d, self.vocabulary), colour_histogram(crop, cfg.colour_bins),
                       cfg.colour_weight)

    def _need_fit(self) -> None:
        if not self.fitted:
            raise ValueError("recogniser is not trained: call fit() or load() first")

    def features_of(self, crops: Sequence[ObjectCrop | np.ndarray]) -> np.ndarray:
        """(n, vocabulary_size + prod(colour_bins)) features of crops."""
        self._need_fit()
        items = self._crops(crops)
        if not items:
            raise ValueError("no crops given")
        return np.stack([self._feature(c) for c in items])

    def predict(self, crop: ObjectCrop | np.ndarray) -> Prediction:
        """The ranked classes of one object."""
        return self.predict_many([crop])[0]

    def predict_many(self, crops: Sequence[ObjectCrop | np.ndarray]) -> list[Prediction]:
        """The ranked classes of several objects."""
        feats = self.features_of(crops)
        assert self._knn is not None and self.features is not None and self.labels is not None
        dist, idx = self._knn.kneighbors(feats, n_neighbors=self.config.k_neighbours)
        classes = self.classes
        # Distance of each query to every training sample, for each class's nearest one.
        all_d = np.sqrt(np.maximum(
            (feats * feats).sum(1)[:, None] - 2.0 * feats @ self.features.T
            + (self.features * self.features).sum(1)[None, :], 0.0))
        out = []
        for row in range(len(feats)):
            votes = dict.fromkeys(classes, 0)
            for j in idx[row]:
                votes[str(self.labels[j])] += 1
            nearest = {c: float(all_d[row, self.labels == c].min()) for c in classes}
            ranking = sorted(classes, key=lambda c: (-votes[c], nearest[c], c))
            out.append(Prediction(tuple(ClassScore(c, votes[c], nearest[c]) for c in ranking)))
        return out

    def recognise(self, image: np.ndarray, background: np.ndarray | None = None,
                  include_clipped: bool = False) -> list[tuple[Box, Prediction]]:
        """Extract every object of an image and classify it; ValueError when there is none."""
        self._need_fit()
        found = extract_objects(image, background, self.config, include_clipped)
        if not found:
            raise ValueError("no objects found in the image")
        return list(zip([b for b, _ in found], self.predict_many([c for _, c in found]),
                        strict=True))

    # ----------------------------------------------------------------------- persistence

    def save(self, directory: str | Path, meta: dict | None = None) -> Path:
        """Write ``recogniser.npz`` (vocabulary, features, labels) and ``recogniser.json``
        (config, classes, the npz's digest, ``meta``) into ``directory``, each atomically;
        the digest lets ``load`` refuse a pair from two different saves."""
        self._need_fit()
        assert self.vocabulary is not None and self.features is not None and self.labels is not None
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, vocabulary=self.vocabulary, features=self.features,
                 labels=self.labels.astype(str))
        blob = buf.getvalue()
        doc = {"format": MODEL_FORMAT, "version": MODEL_VERSION,
               "config": self.config.to_json(), "classes": self.classes,
               "samples": {c: int((self.labels == c).sum()) for c in self.classes},
               "npz_sha256": hashlib.sha256(blob).hexdigest(), "meta": meta or {}}
        text = json.dumps(doc, indent=1).encode()  # before any write: a bad meta fails here
        atomic_write(d / NPZ_NAME, blob)
        atomic_write(d / JSON_NAME, text + b"\n")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> Recogniser:
        """A recogniser saved by :meth:`save`; ValueError naming the file and the problem."""
        d = Path(directory)
        jpath, npath = d / JSON_NAME, d / NPZ_NAME
        try:
            doc = json.loads(jpath.read_text())
            blob = npath.read_bytes()
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{d}: cannot read the recogniser: {err}") from None
        if not isinstance(doc, dict) or doc.get("format") != MODEL_FORMAT:
            raise ValueError(f"{jpath}: not a recogniser file (format {doc.get('format') if isinstance(doc, dict) else None!r})")
        if doc.get("version") != MODEL_VERSION:
            raise ValueError(f"{jpath}: version {doc.get('version')!r}, expected {MODEL_VERSION}")
        if hashlib.sha256(blob).hexdigest() != doc.get("npz_sha256"):
            raise ValueError(f"{npath} does not match {jpath} (digest differs: from another save?)")
        rec = cls(RecogniserConfig.from_json(doc.get("config")))
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            rec.vocabulary = z["vocabulary"].astype(np.float32)
            rec.features = z["features"].astype(np.float64)
            rec.labels = z["labels"].astype(str)
        cfg = rec.config
        n_feat = cfg.vocabulary_size + int(np.prod(cfg.colour_bins))
        if (rec.vocabulary.shape != (cfg.vocabulary_size, 128) or rec.features.ndim != 2
                or rec.features.shape[1] != n_feat or len(rec.labels) != len(rec.features)
                or len(rec.labels) < cfg.k_neighbours):
            raise ValueError(f"{npath}: array shapes do not fit the config "
                             f"(vocabulary {rec.vocabulary.shape}, features {rec.features.shape}, "
                             f"labels {rec.labels.shape})")
        rec._fit_knn()
        return rec


# --------------------------------------------------------------------------- scoring


@dataclass(frozen=True)
class Evaluation:
    """Accuracy of predictions against the truth, overall, per class and as a confusion table."""

    classes: tuple[str, ...]
    matrix: np.ndarray  # (n, n) int: rows = true class, columns = predicted class
    accuracy: float
    per_class: dict[str, float]  # recall of each true class (nan when it never occurs)

    def table(self) -> str:
        """The confusion table as text, true classes down, predicted across."""
        w = max([len(c) for c in self.classes] + [10])
        head = " " * (w + 2) + " ".join(f"{c[:w]:>{w}s}" for c in self.classes) + "  accuracy"
        rows = [head]
        for i, c in enumerate(self.classes):
            acc = self.per_class[c]
            rows.append(f"{c:>{w}s}  " + " ".join(f"{n:>{w}d}" for n in self.matrix[i])
                        + (f"  {acc:8.1%}" if math.isfinite(acc) else "         -"))
        return "\n".join(rows)


def evaluate(truth: Sequence[str], predicted: Sequence[str],
             classes: Sequence[str] | None = None) -> Evaluation:
    """Score ``predicted`` labels against ``truth`` (same length, at least one)."""
    if len(truth) != len(predicted):
        raise ValueError(f"{len(truth)} true labels but {len(predicted)} predictions")
    if not truth:
        raise ValueError("nothing to evaluate: no labels")
    names = tuple(sorted(set(truth) | set(predicted))) if classes is None else tuple(classes)
    index = {c: i for i, c in enumerate(names)}
    unknown = sorted((set(truth) | set(predicted)) - set(index))
    if unknown:
        raise ValueError(f"labels {unknown} are not among the classes {list(names)}")
    m = np.zeros((len(names), len(names)), dtype=int)
    for t, p in zip(truth, predicted, strict=True):
        m[index[t], index[p]] += 1
    rows = m.sum(1)
    per = {c: (float(m[i, i] / rows[i]) if rows[i] else math.nan) for i, c in enumerate(names)}
    return Evaluation(names, m, float(np.trace(m) / m.sum()), per)
