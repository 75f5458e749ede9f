"""Recogniser: boxes of synthetic rectangles with known answers, features, kNN ranking,
bad input and a save/load round trip."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from services.perception import recogniser as rec
from services.perception.grasps import fold_pi

BENCH = (128, 131, 134)
H, W = 240, 320


def blank() -> np.ndarray:
    return np.full((H, W, 3), BENCH, np.uint8)


def rect_corners(centre: tuple[float, float], size: tuple[float, float], angle: float) -> np.ndarray:
    (u, v), (length, width) = centre, size
    a = np.array([math.cos(angle), math.sin(angle)]) * length / 2
    b = np.array([-math.sin(angle), math.cos(angle)]) * width / 2
    c = np.array([u, v])
    return np.array([c + a + b, c - a + b, c - a - b, c + a - b])


def draw(img: np.ndarray, centre, size, angle, colour, pattern: str = "") -> np.ndarray:
    """A filled rotated rectangle, optionally textured (texture gives SIFT its keypoints)."""
    pts = rect_corners(centre, size, angle)
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], colour, cv2.LINE_AA, shift=4)
    if pattern:
        mask = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 255)
        mask = cv2.erode(mask, np.ones((5, 5), np.uint8))
        tex = img.copy()
        length, width = size
        d = np.array([math.cos(angle), math.sin(angle)])
        n = np.array([-d[1], d[0]])
        c = np.array(centre)
        dark = tuple(int(x * 0.35) for x in colour)
        if pattern == "stripes":
            for s in np.arange(-length / 2 + 4, length / 2, 8):
                p0, p1 = c + d * s - n * width, c + d * s + n * width
                cv2.line(tex, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), dark, 2)
        elif pattern == "dots":
            for s in np.arange(-length / 2 + 5, length / 2 - 3, 9):
                for t in (-width / 4, width / 4):
                    cv2.circle(tex, tuple(np.round(c + d * s + n * t).astype(int)), 2, dark, -1)
        elif pattern == "cross":
            for s in (-length / 4, length / 4):
                p = c + d * s
                for e in (d, n):
                    q0, q1 = p - e * width / 3, p + e * width / 3
                    cv2.line(tex, tuple(np.round(q0).astype(int)), tuple(np.round(q1).astype(int)), dark, 2)
        img[mask > 0] = tex[mask > 0]
    return img


# --------------------------------------------------------------------------- boxes

CASES = [((70.0, 50.0), (60.0, 14.0), 0.3), ((260.5, 60.0), (48.0, 20.0), -1.1),
         ((160.0, 150.0), (80.0, 64.0), 1.4), ((50.0, 190.0), (40.0, 10.0), math.pi / 2)]


@pytest.mark.parametrize("use_background", [True, False])
def test_boxes_of_known_rectangles_within_a_pixel_and_a_degree(use_background: bool) -> None:
    img = blank()
    colours = [(220, 20, 20), (240, 200, 30), (20, 50, 220), (30, 200, 60)]
    for (centre, size, angle), colour in zip(CASES, colours, strict=True):
        draw(img, centre, size, angle, colour)
    boxes, mask = rec.find_objects(img, blank() if use_background else None)
    assert mask.dtype == np.uint8 and mask.shape == (H, W)
    assert len(boxes) == len(CASES)
    for centre, size, angle in CASES:
        b = min(boxes, key=lambda b: math.dist(b.centre, centre))
        assert math.dist(b.centre, centre) < 1.0, (b.centre, centre)
        assert abs(b.size[0] - size[0]) < 2.5 and abs(b.size[1] - size[1]) < 2.5, (b.size, size)
        assert abs(math.degrees(fold_pi(b.angle - angle))) < 1.0, (b.angle, angle)
        assert -math.pi / 2 < b.angle <= math.pi / 2
        assert not b.clipped
        np.testing.assert_allclose(b.corners().mean(axis=0), b.centre, atol=1e-9)


def test_a_rectangle_cut_by_the_border_is_flagged_and_specks_are_dropped() -> None:
    img = blank()
    draw(img, (5.0, 100.0), (40.0, 12.0), 0.0, (220, 20, 20))
    img[200:202, 200:202] = (0, 0, 0)  # 4 px: noise, below min_area_px and opened away
    boxes, _ = rec.find_objects(img, blank())
    assert len(boxes) == 1 and boxes[0].clipped


def test_background_difference_ignores_what_was_there_before() -> None:
    """A dark fixture in both images is not an object; the colour fallback would take it."""
    bg = blank()
    bg[10:40, 10:60] = (40, 40, 40)
    img = bg.copy()
    draw(img, (200.0, 120.0), (50.0, 12.0), 0.5, (240, 200, 30))
    assert len(rec.find_objects(img, bg)[0]) == 1
    assert len(rec.find_objects(img, None)[0]) == 2


def test_crop_is_upright_and_scaled_to_the_configured_length() -> None:
    cfg = rec.RecogniserConfig(crop_long_px=64, crop_margin_px=3)
    img = draw(blank(), (150.0, 110.0), (80.0, 20.0), 0.7, (220, 20, 20))
    boxes, mask = rec.find_objects(img, blank(), cfg)
    crop = rec.crop_object(img, mask, boxes[0], cfg)
    assert crop.rgb.shape[1] == 64 + 6 and crop.rgb.dtype == np.uint8
    assert crop.mask.shape == crop.rgb.shape[:2]
    # Upright: the object fills the crop's middle row end to end, and its top and bottom rows
    # are background.
    rows = np.flatnonzero(crop.mask.any(axis=1))
    assert crop.mask[crop.mask.shape[0] // 2, 5:-5].all()
    assert 14 <= len(rows) <= 20  # 20 px * 64/80 = 16 px wide


# --------------------------------------------------------------------------- features, kNN

CLASSES = {"red_stripes": ((220, 30, 30), "stripes"), "yellow_dots": ((240, 200, 30), "dots"),
           "blue_cross": ((30, 60, 220), "cross")}
SMALL = rec.RecogniserConfig(vocabulary_size=12, k_neighbours=3)


def samples(n_per_class: int, seed: int) -> tuple[list[rec.ObjectCrop], list[str]]:
    """Objects drawn at random places, sizes and angles, cut out by the real pipeline."""
    rng = np.random.default_rng(seed)
    crops, labels = [], []
    for label, (colour, pattern) in CLASSES.items():
        for _ in range(n_per_class):
            size = (rng.uniform(70, 90), rng.uniform(24, 32))
            img = draw(blank(), (rng.uniform(90, 230), rng.uniform(70, 170)), size,
                       rng.uniform(-math.pi / 2, math.pi / 2), colour, pattern)
            boxes, mask = rec.find_objects(img, blank(), SMALL)
            assert len(boxes) == 1
            crops.append(rec.crop_object(img, mask, boxes[0], SMALL))
            labels.append(label)
    return crops, labels


@pytest.fixture(scope="module")
def trained() -> tuple[rec.Recogniser, list[rec.ObjectCrop], list[str]]:
    crops, labels = samples(6, seed=1)
    test_crops, test_labels = samples(3, seed=2)
    return rec.Recogniser(SMALL).fit(crops, labels), test_crops, test_labels


def test_features_are_the_weighted_bag_of_words_then_the_colour_histogram(trained) -> None:
    model, crops, _ = trained
    f = model.features_of(crops[:4])
    n_colour = int(np.prod(SMALL.colour_bins))
    assert f.shape == (4, SMALL.vocabulary_size + n_colour)
    w = SMALL.colour_weight
    # Each part is an L1-normalised histogram scaled by its weight (a crop always has
    # descriptors: the dense grid stands in when SIFT detects too few).
    np.testing.assert_allclose(f[:, :SMALL.vocabulary_size].sum(1), 1 - w, atol=1e-9)
    np.testing.assert_allclose(f[:, SMALL.vocabulary_size:].sum(1), w, atol=1e-9)
    assert (f >= 0).all()
    assert model.vocabulary.shape == (SMALL.vocabulary_size, 128)


def test_knn_ranks_the_true_class_first_and_every_class_after(trained) -> None:
    model, crops, labels = trained
    preds = model.predict_many(crops)
    assert [p.label for p in preds] == labels
    for p in preds:
        assert sorted(s.label for s in p.ranking) == sorted(CLASSES)
        assert sum(s.votes for s in p.ranking) == SMALL.k_neighbours
        votes = [s.votes for s in p.ranking]
        assert votes == sorted(votes, reverse=True)
        # Among classes with equal votes, the nearer one first.
        for a, b in zip(p.ranking, p.ranking[1:], strict=False):
            assert a.votes > b.votes or a.distance <= b.distance
    assert model.predict(crops[0]).label == labels[0]


def test_a_plain_image_is_taken_whole_as_one_object(trained) -> None:
    model, crops, labels = trained
    assert model.predict(crops[-1].rgb).label in CLASSES  # no mask: every pixel is object


def test_recognise_finds_and_classifies_every_object_of_an_image(trained) -> None:
    model, _, _ = trained
    img = draw(blank(), (90.0, 80.0), (80.0, 28.0), 0.2, *CLASSES["yellow_dots"])
    draw(img, (230.0, 160.0), (80.0, 28.0), -0.9, *CLASSES["blue_cross"])
    found = model.recognise(img, blank())
    labels = {p.label for _, p in found}
    assert labels == {"yellow_dots", "blue_cross"}


def test_colour_weight_zero_still_separates_textures_and_one_ignores_them() -> None:
    crops, labels = samples(5, seed=3)
    f0 = rec.Recogniser(rec.RecogniserConfig(vocabulary_size=12, colour_weight=0.0)).fit(
        crops, labels).features_of(crops[:2])
    f1 = rec.Recogniser(rec.RecogniserConfig(vocabulary_size=12, colour_weight=1.0)).fit(
        crops, labels).features_of(crops[:2])
    assert (f0[:, 12:] == 0).all() and (f1[:, :12] == 0).all()


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("image, match", [
    (np.zeros((0, 0, 3), np.uint8), "empty"),
    (np.zeros((10, 10), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((10, 10, 4), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((10, 10, 3), np.float32), "uint8"),
])
def test_bad_images_are_refused_with_the_reason(image: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        rec.find_objects(image)


def test_a_background_of_another_size_is_refused() -> None:
    with pytest.raises(ValueError, match="background shape"):
        rec.find_objects(blank(), np.zeros((10, 10, 3), np.uint8))


@pytest.mark.parametrize("field, value", [
    ("vocabulary_size", 1), ("vocabulary_size", 2.5), ("k_neighbours", 0), ("colour_weight", 1.5),
    ("colour_weight", math.nan), ("colour_bins", (8, 4)), ("colour_bins", (0, 4, 4)),
    ("diff_threshold", 300), ("max_area_fraction", 0.0), ("bench_rgb", (1, 2, 300)),
    ("sift_contrast", -1.0), ("crop_long_px", 4),
])
def test_config_errors_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"RecogniserConfig.{field}"):
        rec.RecogniserConfig(**{field: value})


def test_fit_and_predict_refuse_what_they_cannot_use(trained) -> None:
    model, crops, labels = trained
    with pytest.raises(ValueError, match="not trained"):
        rec.Recogniser().predict(crops[0])
    with pytest.raises(ValueError, match="no training objects"):
        rec.Recogniser(SMALL).fit([], [])
    with pytest.raises(ValueError, match="labels"):
        rec.Recogniser(SMALL).fit(crops[:4], labels[:3])
    with pytest.raises(ValueError, match="k_neighbours"):
        rec.Recogniser(SMALL).fit(crops[:2], labels[:2])
    with pytest.raises(ValueError, match="vocabulary_size"):
        rec.Recogniser(rec.RecogniserConfig(vocabulary_size=5000)).fit(crops, labels)
    with pytest.raises(ValueError, match="no object pixels"):
        model.predict(rec.ObjectCrop(crops[0].rgb, np.zeros_like(crops[0].mask)))
    with pytest.raises(ValueError, match="no objects"):
        model.recognise(blank(), blank())


def test_evaluate_scores_and_refuses_unknown_labels() -> None:
    ev = rec.evaluate(["a", "a", "b", "b"], ["a", "b", "b", "b"], ["a", "b"])
    assert ev.accuracy == 0.75 and ev.per_class == {"a": 0.5, "b": 1.0}
    assert ev.matrix.tolist() == [[1, 1], [0, 2]]
    assert "a" in ev.table() and "50.0%" in ev.table()
    with pytest.raises(ValueError, match="not among the classes"):
        rec.evaluate(["a", "c"], ["a", "a"], ["a", "b"])
    with pytest.raises(ValueError, match="no labels"):
        rec.evaluate([], [])


# --------------------------------------------------------------------------- save / load


def test_save_load_round_trip_gives_the_same_predictions(trained, tmp_path) -> None:
    model, crops, _ = trained
    model.save(tmp_path / "m", meta={"note": "test"})
    back = rec.Recogniser.load(tmp_path / "m")
    assert back.config == model.config and back.classes == model.classes
    a, b = model.predict_many(crops), back.predict_many(crops)
    assert [p.label for p in a] == [p.label for p in b]
    for pa, pb in zip(a, b, strict=True):
        assert [(s.label, s.votes) for s in pa.ranking] == [(s.label, s.votes) for s in pb.ranking]
        np.testing.assert_allclose([s.distance for s in pa.ranking],
                                   [s.distance for s in pb.ranking], rtol=1e-6)
    assert not list((tmp_path / "m").glob(".*.tmp"))  # no temp files left behind


def test_load_refuses_a_missing_mismatched_or_foreign_model(trained, tmp_path) -> None:
    model, _, _ = trained
    with pytest.raises(ValueError, match="cannot read"):
        rec.Recogniser.load(tmp_path / "nothing")
    d = model.save(tmp_path / "m")
    npz = d / rec.NPZ_NAME
    npz.write_bytes(npz.read_bytes() + b"x")  # a half-replaced pair
    with pytest.raises(ValueError, match="digest"):
        rec.Recogniser.load(d)
    d = model.save(tmp_path / "m2")
    doc = json.loads((d / rec.JSON_NAME).read_text())
    doc["format"] = "something-else"
    (d / rec.JSON_NAME).write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="not a recogniser"):
        rec.Recogniser.load(d)
