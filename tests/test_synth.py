"""CalliTraj-synth: determinism, labelling, the Fig. 1 tip offset, width tracking, gestures,
scripts, clock and calligrapher identity. Small brushes throughout so the file stays fast;
characters are hand-made Centerlines unless the stroke data is installed."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from callibench.canvas import DEFAULT_CANVAS
from callibench.data.mcap_io import read_meta, read_sample, write_sample
from callibench.data.synth import (
    CALLIGRAPHERS,
    GENERATOR,
    SampleSpec,
    SynthConfig,
    build_dataset,
    distance_to_polyline,
    calibrate,
    calligrapher,
    centerline_strokes,
    draw_habits,
    plan_character,
    plan_dataset,
    synth_sample,
    write_character,
    WorldRender,
    world_setup,
)
from callibench.data.synth.world.ink import draw_ink_params
from callibench.data.synth.writer import PHASE_AIR, PHASE_DRAW
from callibench.geometry import quat_to_matrix
from callibench.sim import BrushParams
from callibench.trajectory import Centerline, segment_strokes

SMALL = BrushParams(n_bristles=120, n_particles=20, n_kinematic=2)
# The default world (footprint brush, world ink, measurement); the particle sizes only
# matter for the control settings.
SMALL_CFG = SynthConfig(seed=3, passes=1, world_bristles=120, world_particles=20)


def _centerline(strokes: list[list[tuple[float, float]]], widths: list[tuple[float, float]]) -> Centerline:
    pts, ws = [], []
    for poly, (w0, w1) in zip(strokes, widths):
        p = np.asarray(poly, float)
        n = max(2, int(np.ceil(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)) / 0.5)) + 1)
        seg = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        s = np.linspace(0, seg[-1], n)
        xy = np.stack([np.interp(s, seg, p[:, 0]), np.interp(s, seg, p[:, 1])], -1)
        pts.append(xy)
        ws.append(np.linspace(w0, w1, n))
    return Centerline(pts, ws)


# A three-stroke character whose second stroke starts next to the first one's end (so
# Running joins them) and a third stroke far away.
CHAR = _centerline(
    [[(12, 60), (40, 60)], [(43, 57), (43, 40), (30, 30)], [(15, 20), (65, 20)]],
    [(4.0, 3.0), (4.5, 2.5), (3.5, 3.5)],
)


def _font_char(cl: Centerline) -> SimpleNamespace:
    """A stand-in for FontCharacter: the centerline and a mask drawn from it."""
    import cv2

    c = DEFAULT_CANVAS
    img = np.zeros(c.shape, np.uint8)
    for xy, w in cl:
        uv = c.mm_to_px(xy)
        for (u, v), wi in zip(uv, w):
            cv2.circle(img, (int(u), int(v)), max(1, int(round(wi / 2 / c.mm_per_px))), 255, -1)
    return SimpleNamespace(centerline=cl, ink=img.astype(np.float32) / 255.0)


def _bytes(sample) -> bytes:
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = write_sample(Path(d) / "s.mcap", sample)
        return p.read_bytes()


@pytest.fixture(scope="module")
def small_sample():
    spec = SampleSpec(0, "synth-run01", "口")
    return synth_sample(spec, SMALL_CFG, font_char=_font_char(CHAR))


def test_same_seed_same_bytes(small_sample):
    spec = SampleSpec(0, "synth-run01", "口")
    again, _ = synth_sample(spec, SMALL_CFG, font_char=_font_char(CHAR))
    assert _bytes(small_sample[0]) == _bytes(again)
    other, _ = synth_sample(spec, dataclasses.replace(SMALL_CFG, seed=4), font_char=_font_char(CHAR))
    assert _bytes(other) != _bytes(again)


def test_metadata_labelled_synthetic(small_sample, tmp_path):
    p = write_sample(tmp_path / "x.mcap", small_sample[0])
    meta = read_meta(p)
    assert meta.synthetic is True
    assert meta.generator == GENERATOR and GENERATOR.startswith("callibench.synth ")
    assert meta.extra["dataset"] == "CalliTraj-synth"
    assert meta.script == "running" and meta.calligrapher == "synth-run01"
    back = read_sample(p)
    # Contact segmentation of the written trajectory recovers the intended pen-down segments.
    assert len(segment_strokes(back.trajectory)) == meta.n_segments


def _plan(style_name: str, seed: int = 0, **override):
    style = calligrapher(style_name)
    h = dataclasses.replace(draw_habits(style, np.random.default_rng(seed)), **override)
    strokes = centerline_strokes(CHAR, h)
    # One calibration per style (as the builder does), so the cache serves every seed.
    cal = calibrate(SMALL, math.radians(style.tilt_deg.mean))
    depths = [cal.depth_for_width(s.width) for s in strokes]
    return plan_character(strokes, h, cal, depths), strokes


def _tip_distance(plan, strokes, ks, margin_mm: float = 3.0) -> np.ndarray:
    """Tip-to-median distances over drawing frames of strokes ``ks`` away from the ends
    (the tip leads the ink by the drag offset, so it overshoots a stroke's end)."""
    out = []
    for k in ks:
        st = strokes[k]
        sel = (plan.stroke == k) & (plan.s_mm > margin_mm) & (plan.s_mm < st.s[-1] - margin_mm)
        out.append(distance_to_polyline(plan.trajectory.pos[sel, :2], st.xy))
    return np.concatenate(out)


def test_tip_leaves_median_when_tilted_not_when_vertical():
    # Straight strokes only (strokes 0 and 2): a vertical, untwisted brush's offset is
    # along the motion, so the tip stays on the line; a tilted one leans off it.
    tilted, st = _plan("synth-reg02", tilt=math.radians(25), azimuth_follow=0.3, twist_gain=0.3)
    vertical, st_v = _plan("synth-reg02", tilt=0.0, azimuth_follow=0.0, twist_gain=0.0, twist_bias=0.0)
    d_t = _tip_distance(tilted, st, [0, 2])
    d_v = _tip_distance(vertical, st_v, [0, 2])
    assert d_v.max() < 0.02, d_v.max()
    assert d_t.mean() > 0.3, d_t.mean()
    # Vertical with no twist really is the identity orientation.
    R = quat_to_matrix(vertical.trajectory.quat[vertical.phase == PHASE_DRAW])
    assert np.allclose(R[:, :, 2], [0, 0, 1], atol=1e-9)


def test_width_tracks_target():
    style = calligrapher("synth-reg01")
    h = draw_habits(style, np.random.default_rng(1))
    strokes = centerline_strokes(CHAR, h)
    cal = calibrate(SMALL, math.radians(style.tilt_deg.mean))
    render = WorldRender(world_setup("none"), SMALL, draw_ink_params(style.name, 0), DEFAULT_CANVAS)
    _, _, stats = write_character(strokes, h, render, cal, passes=1, ink=False)
    # Measured (this brush, this character, 4 writers): 2.4-4.9 % mean relative footprint
    # width error before correction, 1.5-3.2 % after one pass, 0.7-1.8 % after two; on font
    # characters with the world brush, 5.4 % after one pass (24 characters). 6 % leaves
    # about 2x margin over this case's worst measured value.
    assert stats["width_rel_err"] < 0.06, stats
    assert stats["passes_width_mae_mm"][-1] <= stats["passes_width_mae_mm"][0] + 1e-9


@pytest.mark.parametrize("name", [c.name for c in CALLIGRAPHERS if c.script == "regular"])
def test_regular_air_heights_in_range(name):
    for seed in range(3):
        plan, _ = _plan(name, seed)
        tr = plan.trajectory
        segs = segment_strokes(tr)
        assert len(segs) == plan.n_segments == len(CHAR)
        for (a0, b0), (a1, _) in zip(segs[:-1], segs[1:]):
            peak = tr.pos[b0:a1, 2].max()
            assert 10.0 <= peak <= 25.0, (name, seed, peak)


def test_running_lifts_fewer_times_than_regular():
    reg, _ = _plan("synth-reg01")
    run, _ = _plan("synth-run01")
    n_reg, n_run = len(segment_strokes(reg.trajectory)), len(segment_strokes(run.trajectory))
    assert n_run < n_reg == 3
    assert n_run == run.n_segments
    # Running's lifts are shallower.
    air = lambda p: p.trajectory.pos[p.phase == PHASE_AIR, 2].max()  # noqa: E731
    assert air(run) < air(reg)


@pytest.mark.parametrize("rate", [100.0, 120.0, 240.0])
def test_timestamps_at_rate(rate):
    style = calligrapher("synth-reg03")
    h = draw_habits(style, np.random.default_rng(0))
    strokes = centerline_strokes(CHAR, h)
    cal = calibrate(SMALL, math.radians(style.tilt_deg.mean))
    plan = plan_character(strokes, h, cal, [cal.depth_for_width(s.width) for s in strokes], rate_hz=rate)
    t = plan.trajectory.t
    assert t[0] == 0.0
    assert np.allclose(np.diff(t), 1.0 / rate, atol=1e-12)
    with pytest.raises(ValueError):
        SynthConfig(rate_hz=50.0)


def test_calligraphers_distinct():
    names = [c.name for c in CALLIGRAPHERS]
    assert len(set(names)) == len(names) >= 12
    assert {c.script for c in CALLIGRAPHERS} == {"regular", "running"}
    # Style statistics measured from planned trajectories: mean tilt (deg), mean drawing
    # speed (mm/s), mean air peak (mm), pen lifts per stroke, over 6 characters each.
    feats = {}
    for c in CALLIGRAPHERS:
        rows = []
        for seed in range(6):
            plan, _ = _plan(c.name, seed)
            tr = plan.trajectory
            draw = plan.phase == PHASE_DRAW
            tilt = np.degrees(np.arccos(np.clip(quat_to_matrix(tr.quat[draw])[:, 2, 2], -1, 1))).mean()
            rows.append([tilt, tr.speed()[draw].mean(), tr.pos[plan.phase == PHASE_AIR, 2].max(),
                         plan.n_segments / len(CHAR)])
        feats[c.name] = np.asarray(rows)
    allrows = np.concatenate(list(feats.values()))
    sd = allrows.std(axis=0)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            gap = np.abs(feats[a].mean(0) - feats[b].mean(0)) / sd
            assert gap.max() > 0.5, (a, b, gap)


def test_plan_dataset_prefix_and_pairs():
    chars = [chr(0x4E00 + i) for i in range(50)]
    big = plan_dataset(40, 0, chars)
    small = plan_dataset(10, 0, chars)
    assert big[:10] == small
    for j in range(20):
        a, b = big[2 * j], big[2 * j + 1]
        assert a.char == b.char and a.calligrapher != b.calligrapher
    counts = np.bincount([names.index(s.calligrapher) for s in big for names in [[c.name for c in CALLIGRAPHERS]]])
    assert counts.max() - counts[counts > 0].min() <= 3
    assert plan_dataset(10, 1, chars) != small


def test_cli_registered():
    from callibench.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(["data", "synth", "--n", "2", "--out", "x", "--rate", "200"])
    assert args.n == 2 and args.rate == 200.0 and callable(args.func)


def test_build_resumes(tmp_path):
    try:
        from callibench.data.fontdata import load_character

        load_character("一")
    except Exception as e:  # stroke data not installed on this machine
        pytest.skip(f"stroke data not available: {e}")
    specs = [SampleSpec(0, "synth-reg01", "一"), SampleSpec(1, "synth-run02", "二")]
    out = build_dataset(tmp_path, 2, SMALL_CFG, specs=specs, progress=False)
    assert out["skipped"] == 0 and len(out["written"]) == 2
    p = specs[0].path(tmp_path)
    before = p.read_bytes()
    again = build_dataset(tmp_path, 2, SMALL_CFG, specs=specs, progress=False)
    assert again["skipped"] == 2 and again["written"] == []
    assert p.read_bytes() == before
    assert (tmp_path / "index.csv").is_file() and (tmp_path / "splits.json").is_file()
    # v2 world ink runs dry within a character, so the scan covers less of the font mask than v1's.
    assert out["stats"][specs[0].sample_id]["iou"] > 0.4
