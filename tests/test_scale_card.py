"""The scale card: damages checked against other libraries, every image metric monotone
along the shift ladder on a fixed set of images, and the card's statements."""

from __future__ import annotations

import csv
import io

import cv2
import numpy as np
import pytest
from skimage.measure import label
from skimage.morphology import disk

from callibench.canvas import DEFAULT_CANVAS
from callibench.eval.scale import (
    CONDITIONS,
    MOVE_FRACTION,
    ScaleCard,
    ScaleSample,
    damaged,
    dilate,
    erode,
    move_fraction,
    remove_largest_component,
    remove_one_stroke,
    score_card,
    shift_ladder_monotone,
    shift_right,
    to_csv,
    to_markdown,
)
from callibench.metrics import metrics_of_kind


def _strokes(seed: int) -> np.ndarray:
    """A fixed, seeded 'character': 3-6 anti-aliased brush-like strokes on the 256 px cell,
    (S, H, W) float32 coverage."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(int(rng.integers(3, 7))):
        canvas = np.zeros((256 * 4, 256 * 4), np.uint8)  # 4x supersampled, then area-averaged
        pts = (rng.uniform(40, 216, size=(int(rng.integers(2, 5)), 2)) * 4).astype(np.int32)
        cv2.polylines(canvas, [pts], False, 255, thickness=int(rng.integers(6, 16)) * 4, lineType=cv2.LINE_8)
        out.append(cv2.resize(canvas, (256, 256), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0)
    return np.stack(out)


FIXED = [ScaleSample(f"fixed-{k}", s.max(axis=0), DEFAULT_CANVAS, s) for k, s in enumerate(_strokes(k) for k in range(6))]


# --- damages against independent implementations ---------------------------------------------


def test_shift_right_matches_integer_translation() -> None:
    im = FIXED[0].image
    for d in (2, 4, 8):
        want = cv2.warpAffine(im, np.float32([[1, 0, d], [0, 1, 0]]), (256, 256), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        np.testing.assert_array_equal(shift_right(im, d), want)


@pytest.mark.parametrize("r", [2, 4])
def test_erode_dilate_match_opencv(r: int) -> None:
    im = FIXED[1].image
    k = disk(r).astype(np.uint8)
    np.testing.assert_array_equal(erode(im, r), cv2.erode(im, k, borderType=cv2.BORDER_CONSTANT, borderValue=0))
    np.testing.assert_array_equal(dilate(im, r), cv2.dilate(im, k, borderType=cv2.BORDER_CONSTANT, borderValue=0))


def test_remove_largest_component_against_skimage_label() -> None:
    im = np.zeros((40, 40), np.float32)
    im[2:6, 2:30] = 1.0      # 112 px
    im[10:30, 10:14] = 1.0   # 80 px
    im[20:30, 25:35] = 0.8   # 100 px
    im[6, 2:30] = 0.3        # the big one's soft rim
    lab = label(im >= 0.5, connectivity=2)
    sizes = np.bincount(lab.ravel())[1:]
    assert int(np.argmax(sizes)) + 1 == lab[3, 3]
    out = remove_largest_component(im)
    assert not (out[2:7, 2:30] > 0).any()  # the region and its rim are gone
    np.testing.assert_array_equal(out[8:], im[8:])  # the others untouched
    assert (remove_largest_component(np.zeros((5, 5), np.float32)) == 0).all()


def test_remove_one_stroke_removes_the_median_area_stroke() -> None:
    s = np.zeros((3, 10, 10), np.float32)
    s[0, 0, :] = 1      # area 10
    s[1, 2:5, :] = 1    # area 30  <- median
    s[2, 6:10, :] = 1   # area 40
    out = remove_one_stroke(s)
    np.testing.assert_array_equal(out, np.maximum(s[0], s[2]))
    assert (remove_one_stroke(s[:1]) == 0).all()


def test_damaged_conditions() -> None:
    d = damaged(FIXED[0], FIXED[1])
    assert list(d) == list(CONDITIONS)
    assert (d["blank"] == 0).all() and np.array_equal(d["reference"], FIXED[0].image)
    assert np.array_equal(d["other character"], FIXED[1].image)
    assert d["one stroke removed"] is not None and (d["one stroke removed"] <= FIXED[0].image).all()
    no_strokes = ScaleSample("x", FIXED[0].image, DEFAULT_CANVAS)
    assert damaged(no_strokes, None)["one stroke removed"] is None
    assert damaged(no_strokes, None)["other character"] is None


# --- the card on a fixed set of images --------------------------------------------------------


@pytest.fixture(scope="module")
def card() -> ScaleCard:
    return score_card("fixed", FIXED, n_boot=200)


def test_every_image_metric_is_scored(card: ScaleCard) -> None:
    assert card.metrics == [s.name for s in metrics_of_kind("image")] and not card.errors
    for spec in metrics_of_kind("image"):
        assert card.stats["reference"][spec.name][0] == pytest.approx(spec.best)


def test_every_image_metric_monotone_along_the_shift_ladder(card: ScaleCard) -> None:
    for m in card.metrics:
        assert shift_ladder_monotone(card, m), m
        # and 8 px is strictly worse than the reference
        assert move_fraction(card, "shift 8 px", m) > 0, m


def test_monotone_on_font_sets_when_built() -> None:
    fontdata = pytest.importorskip("callibench.data.fontdata")
    try:
        images = fontdata.load_script_set("regular")[:6]
    except Exception as e:  # data not prepared on this machine
        pytest.skip(f"regular set not built: {e}")
    c = score_card("fonts/regular", [ScaleSample(i, im, DEFAULT_CANVAS) for i, _, im in images], n_boot=100)
    assert [m for m in c.metrics if not shift_ladder_monotone(c, m)] == []


def test_move_fraction_golden() -> None:
    c = ScaleCard("x", 1, ["iou"])
    c.stats = {"reference": {"iou": (1.0, 1.0, 1.0, 1)}, "blank": {"iou": (0.0, 0.0, 0.0, 1)},
               "shift 2 px": {"iou": (0.75, 0.7, 0.8, 1)}}
    assert move_fraction(c, "shift 2 px", "iou") == pytest.approx(0.25)
    assert move_fraction(c, "erode 2 px", "iou") is None


def test_card_states_what_moves(card: ScaleCard) -> None:
    md = to_markdown([card])
    for cond in CONDITIONS[2:]:
        line = next(ln for ln in md.splitlines() if ln.startswith(f"- **{cond}**"))
        assert "moves" in line and "does not move" in line
        for m in card.metrics:
            f = move_fraction(card, cond, m)
            part = line.split("; does not move")[0 if abs(f) >= MOVE_FRACTION else 1]
            assert f"{m} {f:+.2f}" in part
    # a wrong character moves every metric; the table has one line per condition
    assert all(abs(move_fraction(card, "other character", m)) >= MOVE_FRACTION for m in card.metrics)
    assert sum(ln.startswith("| ") for ln in md.splitlines()) == len(CONDITIONS) + 1


def test_csv_round_trip(card: ScaleCard) -> None:
    rows = list(csv.DictReader(io.StringIO(to_csv([card]))))
    got = {(r["condition"], r["metric"]): float(r["mean"]) for r in rows}
    for cond, per in card.stats.items():
        for m, st in per.items():
            assert got[(cond, m)] == st[0]


def test_committed_split_cards_check_the_content_hash(tmp_path) -> None:
    from callibench.errors import CliError
    from callibench.eval.scale import build_cards, committed_splits, run_scale_command, write_scale
    from callibench.eval.splits import demo_data_root, load_split

    good = load_split("collected", demo_data_root()).content_hash
    rows = [{"dataset": "callibench-demo", "split": "collected", "dataset_hash": good, "sample_id": str(i)}
            for i in range(3)]
    rows += [{"dataset": "callibench-demo", "split": "collected", "dataset_hash": "0" * 16},
             {"dataset": "callitraj-other", "split": "collected", "dataset_hash": "x"}]
    assert len(committed_splits(rows)) == 3
    cards, problems = build_cards(rows, n_boot=50, log=lambda m: None)
    assert [c.split for c in cards] == ["callibench-demo/collected"] and cards[0].n == len(load_split(
        "collected", demo_data_root()).ids)
    assert len(problems) == 2
    assert any("0000000000000000" in p and good in p for p in problems)
    assert any("--scale-root callitraj-other=PATH" in p for p in problems)
    md, cs = write_scale(cards, tmp_path, problems)
    text = md.read_text()
    assert "Not on this card" in text and "## callibench-demo/collected" in text and cs.read_text().count("\n") > 50
    with pytest.raises(CliError, match="DATASET=PATH"):
        run_scale_command(rows, tmp_path, ["nopath"])
