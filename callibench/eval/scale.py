"""The scale card: what each image metric's values mean on a split.

clDice sits at 0.996-1.000 in nearly every committed row, so a number alone does not say
whether a method is good. For each split this module scores known predictions against the
split's own reference images and reports every image metric's mean (with the leaderboard's
bootstrap interval) for:

* ``blank``: a prediction with no ink (the floor);
* ``reference``: the reference ink itself (the ceiling);
* damaged references: ``shift 2/4/8 px`` (moved right, paper fills the gap), ``erode 2/4 px``
  and ``dilate 2/4 px`` (grey erosion / dilation of the coverage by a disc of that radius),
  ``largest component removed`` (the largest 8-connected ink region, with its anti-aliased
  rim, set to paper), ``one stroke removed`` (where the split's strokes are known: the
  clean renders of the synthetic Clerical set, ``clerical-clean``, whose strokes are filled
  one by one (not its scans, ``clerical``, which the appearance jitter moves); the stroke of median area is
  left out), ``other character`` (the next sample's reference, cyclically).

A damage "moves" a metric when its mean goes at least :data:`MOVE_FRACTION` of the way
from the reference's value towards the blank prediction's (see :func:`move_fraction`).
Only image metrics apply: the damages are images, with no trajectory.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
from scipy import ndimage
from skimage.morphology import disk

from ..canvas import Canvas

__all__ = [
    "CONDITIONS",
    "SHIFT_LADDER_PX",
    "MOVE_FRACTION",
    "ScaleSample",
    "ScaleCard",
    "shift_right",
    "erode",
    "dilate",
    "remove_largest_component",
    "remove_one_stroke",
    "damaged",
    "score_card",
    "move_fraction",
    "shift_ladder_monotone",
    "clerical_strokes",
    "to_markdown",
    "to_csv",
    "committed_splits",
    "split_samples",
    "build_cards",
    "write_scale",
    "run_scale_command",
]

#: Shift ladder in pixels (the 0 step is the reference itself).
SHIFT_LADDER_PX: tuple[int, ...] = (2, 4, 8)
#: A damage moves a metric when it goes this fraction of the way from reference to blank.
MOVE_FRACTION = 0.05
#: Every condition of the card, in table order.
CONDITIONS: tuple[str, ...] = (
    "blank", "reference", *(f"shift {d} px" for d in SHIFT_LADDER_PX),
    "erode 2 px", "erode 4 px", "dilate 2 px", "dilate 4 px",
    "largest component removed", "one stroke removed", "other character",
)
_THRESHOLD = 0.5  # the binarization of IoU / clDice / boundary-F, for the component labelling


@dataclass(frozen=True)
class ScaleSample:
    """One reference image of a split.

    Attributes:
        sample_id: the split's id.
        image: float32 (H, W) coverage in [0, 1], 1 = ink.
        canvas: the Canvas of ``image`` (mm per pixel for the width metric).
        strokes: float32 (S, H, W) per-stroke coverage whose per-pixel max is ``image``, or
            None where the split's strokes are not known.
    """

    sample_id: str
    image: np.ndarray
    canvas: Canvas
    strokes: np.ndarray | None = None


def shift_right(image: np.ndarray, d_px: int) -> np.ndarray:
    """``image`` moved ``d_px`` pixels to the right (+x); the vacated columns are paper.

    Not wrapped: ink pushed past the right edge is lost, as it would be off the cell."""
    out = np.zeros_like(image)
    if d_px == 0:
        return image.copy()
    out[:, d_px:] = image[:, :-d_px]
    return out


def erode(image: np.ndarray, r_px: int) -> np.ndarray:
    """Grey erosion (a min filter) of the coverage by a disc of radius ``r_px`` px: every
    stroke edge moves ``r_px`` inwards, strokes thinner than 2 r_px + 1 vanish."""
    return ndimage.grey_erosion(image, footprint=disk(r_px), mode="constant", cval=0.0)


def dilate(image: np.ndarray, r_px: int) -> np.ndarray:
    """Grey dilation (a max filter) of the coverage by a disc of radius ``r_px`` px."""
    return ndimage.grey_dilation(image, footprint=disk(r_px), mode="constant", cval=0.0)


def remove_largest_component(image: np.ndarray) -> np.ndarray:
    """``image`` with its largest 8-connected ink region (coverage >= 0.5) set to paper.

    The region's anti-aliased rim (pixels below 0.5 within 1 px of it) goes with it, except
    where that rim belongs to another region. An image without ink is returned unchanged."""
    ink = image >= image.dtype.type(_THRESHOLD)
    labels, n = ndimage.label(ink, structure=np.ones((3, 3), bool))
    if n == 0:
        return image.copy()
    sizes = np.bincount(labels.ravel())[1:]
    big = labels == (int(np.argmax(sizes)) + 1)
    others = ink & ~big
    gone = ndimage.binary_dilation(big, structure=np.ones((3, 3), bool)) & ~others
    out = image.copy()
    out[gone] = 0.0
    return out


def remove_one_stroke(strokes: np.ndarray) -> np.ndarray:
    """The per-pixel max of all strokes but one: the stroke of median ink area (the
    lower median for an even count), so neither a dot nor the dominant stroke. (S, H, W) ->
    (H, W); a one-stroke character becomes blank."""
    areas = (strokes >= _THRESHOLD).reshape(len(strokes), -1).sum(axis=1)
    k = int(np.argsort(areas, kind="stable")[(len(strokes) - 1) // 2])
    rest = np.delete(strokes, k, axis=0)
    return rest.max(axis=0) if len(rest) else np.zeros(strokes.shape[1:], strokes.dtype)


def damaged(sample: ScaleSample, other: ScaleSample | None) -> dict[str, np.ndarray | None]:
    """Every condition's prediction image for ``sample`` (None where it does not apply)."""
    im = sample.image.astype(np.float32, copy=False)
    out: dict[str, np.ndarray | None] = {"blank": np.zeros_like(im), "reference": im.copy()}
    for d in SHIFT_LADDER_PX:
        out[f"shift {d} px"] = shift_right(im, d)
    for r in (2, 4):
        out[f"erode {r} px"] = erode(im, r)
    for r in (2, 4):
        out[f"dilate {r} px"] = dilate(im, r)
    out["largest component removed"] = remove_largest_component(im)
    # min with the reference: the strokes' max may differ from the stored image by rounding
    # (the set's PNGs are 8-bit), and only the removed stroke's own pixels should change.
    out["one stroke removed"] = (np.minimum(im, remove_one_stroke(sample.strokes.astype(np.float32)))
                                 if sample.strokes is not None and len(sample.strokes) else None)
    out["other character"] = (other.image.astype(np.float32, copy=False)
                              if other is not None and other.image.shape == im.shape else None)
    return {c: out[c] for c in CONDITIONS}


@dataclass
class ScaleCard:
    """The card of one split.

    Attributes:
        split: label, e.g. ``"fonts/regular"``.
        n: number of reference images.
        metrics: metric names, in table order.
        stats: {condition: {metric: (mean, low, high, n)}}; a condition that applies to no
            sample is absent.
        values: {condition: {metric: per-sample values}} (the stats' inputs).
        errors: {metric: first error message} for metrics that could not be computed.
        note: free text (e.g. why strokes are not known).
    """

    split: str
    n: int
    metrics: list[str]
    stats: dict[str, dict[str, tuple[float, float, float, int]]] = field(default_factory=dict)
    values: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    note: str = ""


def score_card(split: str, samples: Sequence[ScaleSample], *, metrics: Sequence[Any] | None = None,
               n_boot: int = 2000, seed: int = 0, note: str = "",
               progress: Callable[[int, int], None] | None = None) -> ScaleCard:
    """Score every condition of :func:`damaged` against each sample's reference.

    Args:
        split: the card's label.
        samples: the split's references, in split order ("other character" is the next one).
        metrics: :class:`~callibench.metrics.MetricSpec` objects (default: every registered
            image metric, extras included).
        n_boot, seed: the leaderboard's bootstrap (:func:`callibench.leaderboard.bootstrap_ci`).
        note: recorded on the card.
        progress: called with (done, total) after each sample.

    Returns: the :class:`ScaleCard`. A metric that raises (e.g. Enc without its weights) is
    left out of the values and its first message kept in ``errors``.
    """
    from ..leaderboard import bootstrap_ci
    from ..metrics import metrics_of_kind

    specs = list(metrics) if metrics is not None else metrics_of_kind("image")
    if not samples:
        raise ValueError(f"{split}: no reference images to build a scale card from")
    card = ScaleCard(split, len(samples), [s.name for s in specs], note=note)
    for i, s in enumerate(samples):
        other = samples[(i + 1) % len(samples)] if len(samples) > 1 else None
        ref = s.image.astype(np.float32, copy=False)
        for cond, pred in damaged(s, other).items():
            if pred is None:
                continue
            row = card.values.setdefault(cond, {})
            for spec in specs:
                if spec.name in card.errors:
                    continue
                try:
                    kw = {"canvas": s.canvas} if getattr(spec, "takes_canvas", False) else {}
                    v = spec(pred, ref, **kw)
                except Exception as e:  # one metric failing keeps the others
                    card.errors[spec.name] = f"{type(e).__name__}: {e}"
                    continue
                if v is not None and math.isfinite(v):
                    row.setdefault(spec.name, []).append(float(v))
        if progress is not None:
            progress(i + 1, len(samples))
    for cond, row in card.values.items():
        card.stats[cond] = {}
        for name, vals in row.items():
            if name in card.errors:
                continue
            m, lo, hi = bootstrap_ci(vals, n_boot=n_boot, seed=seed)
            card.stats[cond][name] = (m, lo, hi, len(vals))
    card.metrics = [m for m in card.metrics if m not in card.errors]
    return card


def move_fraction(card: ScaleCard, condition: str, metric: str) -> float | None:
    """How far ``condition`` moves ``metric``: (reference mean - condition mean) /
    (reference mean - blank mean). 0 = not at all, 1 = as far as a blank prediction; above 1
    is worse than blank, below 0 better than the reference. None when undefined (a condition
    or metric missing, or reference and blank equal)."""
    try:
        ref = card.stats["reference"][metric][0]
        blank = card.stats["blank"][metric][0]
        v = card.stats[condition][metric][0]
    except KeyError:
        return None
    if ref == blank:
        return None
    return (ref - v) / (ref - blank)


def _better(metric: str) -> bool:
    from ..metrics import get_metric

    return get_metric(metric).higher_is_better


def shift_ladder_monotone(card: ScaleCard, metric: str) -> bool:
    """True when the metric's mean never improves along reference, shift 2, 4, 8 px."""
    seq = [card.stats[c][metric][0] for c in ("reference", *(f"shift {d} px" for d in SHIFT_LADDER_PX))]
    sign = 1.0 if _better(metric) else -1.0
    return all(sign * (b - a) <= 0.0 for a, b in zip(seq, seq[1:]))


def clerical_strokes(char: str, canvas: Canvas, data: Any = None) -> np.ndarray:
    """The synthetic Clerical set's strokes of ``char``: (S, H, W) float32 coverage, filled one
    by one exactly as :func:`callibench.data.fontdata.clerical.render_clerical` fills them
    (their per-pixel max is the set's image)."""
    from ..data.fontdata.clerical import Y_SCALE, clerical_outlines
    from ..data.fontdata.fit import FILL, fit_contours_mm
    from ..data.fontdata.raster import fill_contours_mm

    groups, _ = clerical_outlines(char, data)
    fitted, _, _ = fit_contours_mm([c for g in groups for c in g], canvas, FILL, y_scale=Y_SCALE)
    out, k = [], 0
    for g in groups:
        out.append(fill_contours_mm(fitted[k:k + len(g)], canvas))
        k += len(g)
    return np.stack(out).astype(np.float32) if out else np.zeros((0,) + canvas.shape, np.float32)


def _fmt(v: float) -> str:
    return f"{v:.3f}" if abs(v) < 1000 else f"{v:.0f}"


def _moves_lines(card: ScaleCard) -> list[str]:
    lines = []
    for cond in CONDITIONS:
        if cond in ("blank", "reference") or cond not in card.stats:
            continue
        moved, still = [], []
        for m in card.metrics:
            f = move_fraction(card, cond, m)
            if f is None:
                continue
            (moved if abs(f) >= MOVE_FRACTION else still).append(f"{m} {f:+.2f}")
        lines.append(f"- **{cond}**: moves {', '.join(moved) or 'none'}; does not move {', '.join(still) or 'none'}")
    return lines


def to_markdown(cards: Iterable[ScaleCard], *, preamble: str = "") -> str:
    """The cards as one Markdown document: per split, a table (rows = conditions, columns =
    metrics, mean [95% interval]), the shift-ladder check, and which metrics each damage moves."""
    from ..metrics import get_metric

    out = [preamble.rstrip() + "\n"] if preamble else []
    for card in cards:
        out.append(f"## {card.split} (n = {card.n})\n")
        if card.note:
            out.append(card.note.rstrip() + "\n")
        heads = []
        for m in card.metrics:
            s = get_metric(m)
            heads.append(f"{m}{' (' + s.unit + ')' if s.unit else ''} {'↑' if s.higher_is_better else '↓'}")
        out.append("| condition | " + " | ".join(heads) + " |")
        out.append("|---|" + "---|" * len(heads))
        for cond in CONDITIONS:
            if cond not in card.stats:
                out.append(f"| {cond} | " + " | ".join("n/a" for _ in heads) + " |")
                continue
            cells = []
            for m in card.metrics:
                st = card.stats[cond].get(m)
                cells.append("–" if st is None else f"{_fmt(st[0])} [{_fmt(st[1])}, {_fmt(st[2])}]")
            out.append(f"| {cond} | " + " | ".join(cells) + " |")
        out.append("")
        mono = [m for m in card.metrics if shift_ladder_monotone(card, m)]
        non = [m for m in card.metrics if m not in mono]
        out.append(f"Shift ladder (0, 2, 4, 8 px) monotone: {', '.join(mono) or 'none'}"
                   + (f"; **not monotone**: {', '.join(non)}" if non else "") + ".\n")
        out.append(f"Which metrics each damage moves (fraction of the way from the reference's value to the "
                   f"blank prediction's; moves when |fraction| >= {MOVE_FRACTION}):\n")
        out.extend(_moves_lines(card))
        if card.errors:
            out.append("")
            out.extend(f"- {m} not scored: {e}" for m, e in sorted(card.errors.items()))
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def to_csv(cards: Iterable[ScaleCard]) -> str:
    """One line per (split, condition, metric): mean, low, high, n, move_fraction."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["split", "n_split", "condition", "metric", "mean", "low", "high", "n", "move_fraction"])
    for card in cards:
        for cond in CONDITIONS:
            for m in card.metrics:
                st = card.stats.get(cond, {}).get(m)
                if st is None:
                    continue
                f = move_fraction(card, cond, m)
                w.writerow([card.split, card.n, cond, m, repr(st[0]), repr(st[1]), repr(st[2]), st[3],
                            "" if f is None else repr(f)])
    return buf.getvalue()


# --- the committed splits' cards (callibench leaderboard --scale) ------------------------------

PREAMBLE = """# Scale card: what the image metrics' values mean on each split

Every image metric (the paper's mIoU (`iou`), clDice, PSNR, Enc, and the extras `boundary_f`,
`width_profile`; docs/metrics.md) scored on known predictions against each split's own
reference images: a blank prediction, the reference itself, and damaged references. Mean over
the split's samples [percentile bootstrap 95% interval, the leaderboard's]. Damages: `shift d
px` moves the ink d px right (paper fills the gap); `erode`/`dilate r px` is a grey min/max
filter with a disc of radius r (256 px cell: 1 px = 0.3125 mm); `largest component removed`
sets the largest 8-connected ink region (coverage >= 0.5) and its rim to paper; `one stroke
removed` leaves out the stroke of median area where strokes are known (the clean renders of
the synthetic Clerical set, `clerical-clean`, filled stroke by stroke; n/a elsewhere: font
glyphs, simulated ink and the scans of the script sets, which the appearance jitter moves off
the stroke masks, carry no stroke segmentation); `other character` scores the next sample's reference. The "moves" lines give, per
metric, the fraction of the way from the reference's value to the blank prediction's.
`boundary_f` (2 px tolerance) cannot see an edge moved by 2 px or less, and along the shift
ladder it can rise again once the shift nears the stroke width (a shifted edge then lands on
the other edge of the same stroke); each card says where its ladder is not monotone.
Rebuilt by `callibench leaderboard --scale` (callibench/eval/scale.py).
"""


def committed_splits(rows: Iterable[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The distinct (dataset, split, dataset_hash) of result rows, sorted."""
    return sorted({(str(r.get("dataset")), str(r.get("split")), str(r.get("dataset_hash"))) for r in rows})


def split_samples(dataset: str, split: str, dataset_hash: str,
                  roots: dict[str, str | Path]) -> tuple[list[ScaleSample], str]:
    """The reference images of one committed split, and a note for its card.

    ``fonts`` splits come from the font data (``callibench data prepare``), with Clerical's
    strokes; ``callibench-demo`` from the built-in demo root unless ``roots`` names one; any
    other dataset from ``roots[dataset]``. Raises FileNotFoundError (no root / not built) or
    ValueError (the data found is not the data the rows were scored on: content hash differs).
    """
    from .splits import demo_data_root, load_split

    root: Any = roots.get(dataset)
    if dataset != "fonts" and root is None:
        if dataset != "callibench-demo":
            raise FileNotFoundError(f"{dataset}/{split}: no root given; pass --scale-root {dataset}=PATH")
        root = demo_data_root()
    src = load_split(split, root)
    if src.content_hash != dataset_hash:
        raise ValueError(f"{dataset}/{split}: the data found ({root or 'font data'}) has content hash "
                         f"{src.content_hash}, the committed rows were scored on {dataset_hash}")
    out, note = [], f"Dataset `{dataset}`{' (synthetic)' if src.synthetic else ''}, split `{split}`, content hash {dataset_hash}."
    for sid in src.ids:
        smp = src.load(sid)
        if smp.image is None:
            continue
        strokes = None
        if dataset == "fonts" and split == "clerical-clean":
            # The clean render's strokes; the scans (split "clerical") are jittered by up to 2.6 px,
            # so these masks do not line up with them and their strokes count as unknown.
            strokes = clerical_strokes(smp.meta["character"], smp.canvas)
        out.append(ScaleSample(sid, smp.image.astype(np.float32), smp.canvas, strokes))
    return out, note


def build_cards(rows: Iterable[dict[str, Any]], roots: dict[str, str | Path] | None = None, *, n_boot: int = 2000,
                seed: int = 0, log: Callable[[str], None] = print) -> tuple[list[ScaleCard], list[str]]:
    """A card for every committed split of ``rows``; (cards, problems) where each problem names
    a split that could not be carded and why (it is also stated in the Markdown)."""
    cards, problems = [], []
    for ds, sp, h in committed_splits(rows):
        try:
            samples, note = split_samples(ds, sp, h, roots or {})
        except (FileNotFoundError, ValueError) as e:
            problems.append(str(e))
            log(f"scale card: skipped: {e}")
            continue
        log(f"scale card: {ds}/{sp}, {len(samples)} samples")
        cards.append(score_card(f"{ds}/{sp}", samples, n_boot=n_boot, seed=seed, note=note))
    return cards, problems


def write_scale(cards: Sequence[ScaleCard], out_dir: str | Path, problems: Sequence[str] = ()) -> list[Path]:
    """Write ``scale.md`` and ``scale.csv`` into ``out_dir`` atomically; returns their paths."""
    from ..atomic import atomic_write_text

    pre = PREAMBLE
    if problems:
        pre += "\nNot on this card:\n\n" + "\n".join(f"- {p}" for p in problems) + "\n"
    out = Path(out_dir)
    md, cs = out / "scale.md", out / "scale.csv"
    atomic_write_text(md, to_markdown(cards, preamble=pre))
    atomic_write_text(cs, to_csv(cards))
    return [md, cs]


def run_scale_command(rows: Sequence[dict[str, Any]], out_dir: str | Path, root_specs: Sequence[str], *,
                      n_boot: int = 2000, seed: int = 0) -> int:
    """``callibench leaderboard --scale``: cards for the committed splits of ``rows`` into
    ``out_dir``. ``root_specs``: ``DATASET=PATH`` strings. Splits that cannot be carded are
    named on stderr and in scale.md; the exit status stays 0 for them."""
    import sys

    from ..errors import CliError

    roots: dict[str, str | Path] = {}
    for spec in root_specs:
        name, sep, p = spec.partition("=")
        if not sep or not name or not p:
            raise CliError(f"--scale-root {spec!r}: expected DATASET=PATH, e.g. "
                           "--scale-root callitraj-synth-n1000-seed0-v1.0=/data/synth-n1000")
        roots[name] = p
    cards, problems = build_cards(rows, roots, n_boot=n_boot, seed=seed,
                                  log=lambda m: print(m, file=sys.stderr))
    for p in write_scale(cards, out_dir, problems):
        print(f"wrote {p}")
    return 0
