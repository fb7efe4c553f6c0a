"""CalliTraj-synth v2 world: the footprint brush against its closed-form laws, the ink load
and streaks, the fibre spread, the measurement model, the world-gap switch, the import
boundary with callibench.sim, byte-identical logs across processes and resumed builds."""

from __future__ import annotations

import ast
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from callibench.canvas import Canvas
from callibench.data.mcap_io import CallitrajFormatError, Sample, SampleMeta, read_sample, write_sample
from callibench.data.synth import (
    GENERATOR,
    WORLD_GAPS,
    SampleSpec,
    SynthConfig,
    calibrate,
    lean_quat,
    read_measurement,
    read_true_trajectory,
    synth_log,
    world_ink,
    world_setup,
)
from callibench.data.synth.world import (
    FootprintBrush,
    InkParams,
    MeasurementParams,
    PaperParams,
    deposit,
    diffuse_along_fibres,
    footprints,
    record,
)
from callibench.data.synth.world.scan import fibre_kernel
from callibench.trajectory import Trajectory

SYNTH_DIR = Path(__file__).resolve().parents[1] / "callibench" / "data" / "synth"
BRUSH = FootprintBrush(w1_mm=1.5, power=0.85, tilt_gain=0.4, tau_s=0.05, tip_len=2.0)


def _line(depth: float, tilt: float, *, n: int = 240, rate: float = 120.0, speed: float = 40.0,
          heading: float = 0.0, azimuth: float = math.pi / 2) -> Trajectory:
    t = np.arange(n) / rate
    d = np.array([math.cos(heading), math.sin(heading)])
    xy = np.array([10.0, 40.0]) + speed * t[:, None] * d
    pos = np.column_stack([xy, np.full(n, -depth)])
    return Trajectory(t, pos, np.tile(lean_quat(tilt, azimuth, 0.0), (n, 1)))


# -- the import boundary ---------------------------------------------------------------

SIM_DATA_TYPES = {"BrushParams"}  # shared data types any synth module may import from callibench.sim
CONTROL_MODULE = "world/particle.py"  # the one module that runs the particle simulator (the `none` control)


def _sim_imports(path: Path) -> list[tuple[str, list[str]]]:
    """(module, names) of every import of callibench.sim in ``path`` (relative ones resolved)."""
    rel = path.relative_to(SYNTH_DIR.parents[2])  # callibench/data/synth/...
    pkg = list(rel.parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "callibench.sim" or a.name.startswith("callibench.sim."):
                    out.append((a.name, ["*module*"]))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [a.name for a in node.names]
            if mod == "callibench.sim" or mod.startswith("callibench.sim."):
                out.append((mod, names))
            elif mod == "callibench" and "sim" in names:
                out.append((mod, ["*module*"]))
    return out


def test_synth_uses_sim_only_for_data_types_outside_the_control():
    files = sorted(SYNTH_DIR.rglob("*.py"))
    assert len(files) >= 10
    seen_control = False
    for f in files:
        key = f.relative_to(SYNTH_DIR).as_posix()
        for mod, names in _sim_imports(f):
            if key == CONTROL_MODULE:
                seen_control = True
                continue
            assert set(names) <= SIM_DATA_TYPES, f"{key} imports {names} from {mod}: only {SIM_DATA_TYPES} (data types) allowed"
    # The walker really sees imports: the control module does import the simulator.
    assert seen_control
    assert ("callibench.sim", ["BrushParams", "simulate", "simulate_batch"]) in _sim_imports(SYNTH_DIR / CONTROL_MODULE)


def test_world_brush_runs_without_the_simulator():
    # Inking and calibrating with the footprint brush never calls callibench.sim.
    code = (
        "import callibench.sim.simulator as s\n"
        "def boom(*a, **k): raise AssertionError('callibench.sim used')\n"
        "s.simulate = s.simulate_batch = boom\n"
        "import callibench.sim as S; S.simulate = S.simulate_batch = boom\n"
        "import callibench.data.synth.world.particle as P; P.simulate = P.simulate_batch = boom\n"
        "import math, sys; sys.path.insert(0, 'tests')\n"
        "from test_synth import CHAR, _font_char\n"
        "from callibench.data.synth import SampleSpec, SynthConfig, synth_log\n"
        "for g in ('brush', 'all'):\n"
        "    synth_log(SampleSpec(0, 'synth-reg02', 'x'), SynthConfig(seed=5, world_gap=g), font_char=_font_char(CHAR))\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


# -- the footprint brush -----------------------------------------------------------------

@pytest.mark.parametrize("depth,tilt", [(0.5, 0.0), (1.0, 0.0), (2.0, math.radians(20)), (4.0, math.radians(35))])
def test_belly_width_follows_the_law(depth, tilt):
    fp = footprints(_line(depth, tilt), BRUSH)
    want = 1.5 * depth**0.85 * (1.0 + 0.4 * math.sin(tilt))
    assert np.allclose(fp.width, want, rtol=1e-9)
    # Measured across the motion on the steady part: the tangent taper stays inside the belly (width exactly w).
    c = fp.contours[100:200]
    across = c[:, :, 1].max(1) - c[:, :,1].min(1)
    assert np.allclose(across, want, rtol=2e-3), (across.min(), across.max(), want)
    # Belly centre where the undeformed axis crosses the paper: d tan(tilt) toward the lean (+y here).
    assert np.allclose(fp.centre[:, 1] - 40.0, depth * math.tan(tilt), atol=1e-9)


def test_calibration_runs_on_the_world_brush():
    tilt = math.radians(20)
    cal = calibrate(BRUSH, tilt)
    want = BRUSH.width_mm(cal.depths_mm, cal.tilt)
    assert np.allclose(cal.width_mm, want, rtol=2e-3), (cal.width_mm, want)
    assert np.allclose(cal.tilt_offset_mm, cal.depths_mm * math.tan(cal.tilt), atol=2e-6)  # tilt rounded to 1 mrad
    # The tip trails: the contour's centroid sits behind the tip (positive drag offset).
    assert np.all(cal.drag_offset_mm[1:] > 0)


def test_tip_relaxes_with_its_time_constant():
    # Straight along +x, then a sharp turn to +y: the tip direction relaxes from pi (behind)
    # to -pi/2 (behind the new motion) as (1 - alpha)^n, alpha = 1 - exp(-dt / tau).
    rate, n = 240.0, 200
    t = np.arange(n) / rate
    turn = 100
    x = np.where(np.arange(n) < turn, 30.0 * t, 30.0 * t[turn])
    y = np.where(np.arange(n) < turn, 0.0, 30.0 * (t - t[turn]))
    pos = np.column_stack([10 + x, 20 + y, np.full(n, -1.0)])
    tr = Trajectory(t, pos, np.tile([0, 0, 0, 1.0], (n, 1)))
    fp = footprints(tr, BRUSH)
    assert abs(fp.tip_dir[turn - 5] - math.pi) < 1e-6
    # Central differences put the turn's first new direction at frame turn + 1.
    k = np.arange(1, 40)
    err = fp.tip_dir[turn + k] - (-math.pi / 2 + 2 * math.pi)
    a = 1 - math.exp(-(1 / rate) / BRUSH.tau_s)
    # At frame turn the central difference is diagonal (45 deg); from turn + 1 it is +y.
    e0 = fp.tip_dir[turn] - 1.5 * math.pi
    assert np.allclose(err, e0 * (1 - a) ** k, atol=1e-9)
    # After 3 tau the tip is within 5 % of the old gap: stroke ends and turns hook only briefly.
    assert abs(err[int(3 * BRUSH.tau_s * rate)]) < 0.05 * abs(e0) / (1 - a) + 1e-9


# -- ink --------------------------------------------------------------------------------

def test_load_lasts_its_range_then_streaks():
    # A vertical brush pressed to a 4 mm belly, drawn 70 mm at 40 mm/s: the load (a full load
    # inks range_mm of a 4 mm stroke) runs below 30 % after about 0.7 x range_mm of paper.
    d = (4.0 / 1.5) ** (1 / 0.85)
    tr = _line(d, 0.0, n=int(120 * 70 / 40), speed=40.0)
    fp = footprints(tr, BRUSH)
    ink = InkParams(range_mm=40.0, stripe_mm=0.4, stripe_seed=7)
    canvas = Canvas(80.0, 512)
    img, load = deposit(fp.contours, fp.in_contact, fp.tip_dir, canvas, ink, load=True, centre=fp.centre)
    dry = np.flatnonzero(load < 0.3)
    assert len(dry) > 0
    # Where it turned dry: the first footprint's front edge plus 0.7 x 40 mm of 4 mm stroke
    # (the first footprint spends w x its tail at once).
    x_dry = fp.centre[dry[0], 0]
    first_area = np.pi * 4 + 4 * (BRUSH.tip_len - 0.5) * 4 * 0.4  # generous bound on the first teardrop's area
    assert 0.7 * 40 - first_area / 4 - 2.0 < x_dry - 10.0 < 0.7 * 40 + 2.0, x_dry
    # Solid before, streaks after: coverage across the stroke drops and stays striped.
    cols = lambda x: canvas.mm_to_px(np.array([[x, 40.0]]))[0, 0].astype(int)  # noqa: E731
    band = slice(int(canvas.mm_to_px(np.array([[0, 41.6]]))[0, 1]), int(canvas.mm_to_px(np.array([[0, 38.4]]))[0, 1]))
    solid = img[band, cols(12):cols(20)]
    streak = img[band, cols(x_dry + 8):cols(x_dry + 16)]
    assert solid.mean() > 0.97
    assert 0.05 < streak.mean() < 0.8
    # Streaks run along the motion: rows (across) are either inked or not along their whole length.
    rows = (streak > 0.5).mean(axis=1)
    assert np.mean((rows < 0.15) | (rows > 0.85)) > 0.8, rows
    # Gaps and streaks are bristle stripes: runs across the stroke are at least a stripe wide
    # (0.4 mm = 2.6 px here), apart from anti-aliased edges.
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, rows > 0.5, 0])))
    assert np.median(runs) >= 2


def test_plain_union_never_runs_dry():
    tr = _line(2.0, 0.0, n=400)
    fp = footprints(tr, BRUSH)
    img, load = deposit(fp.contours, fp.in_contact, fp.tip_dir, Canvas(80.0, 512), None, load=False)
    assert np.all(load == 1.0)
    assert img.max() == 1.0


def test_fibre_kernel_moments_and_mass():
    p = PaperParams(fibre_angle=math.radians(30), length_mm=0.3, anisotropy=2.0)
    mm_px = 0.05
    k = fibre_kernel(p, mm_px).astype(np.float64)
    assert abs(k.sum() - 1.0) < 1e-5
    r = k.shape[0] // 2
    dv, du = np.mgrid[-r : r + 1, -r : r + 1]
    # Covariance in (x, y) = (u, -v) has eigen-directions along and across the fibres.
    x, y = du, -dv
    C = np.array([[np.sum(k * x * x), np.sum(k * x * y)], [np.sum(k * x * y), np.sum(k * y * y)]])
    ev, vec = np.linalg.eigh(C)
    sa, sc = 0.3 / mm_px, 0.15 / mm_px
    assert np.allclose(np.sqrt(ev), [sc, sa], rtol=0.03), np.sqrt(ev)
    ang = math.atan2(vec[1, 1], vec[0, 1]) % math.pi
    assert abs(ang - math.radians(30)) < 0.01
    ink = np.zeros((200, 200), np.float32)
    ink[80:120, 95:105] = 1.0
    out = diffuse_along_fibres(ink, p, mm_px)
    assert abs(out.sum() - ink.sum()) / ink.sum() < 1e-4


def test_fibre_spread_is_the_same_bytes_with_or_without_ipp_and_threads():
    """The fibre filter against scipy's correlation (independent), and one result whatever
    OpenCV's IPP switch, thread count and the buffer's alignment (the v2 build's bytes)."""
    import cv2
    from scipy.ndimage import correlate

    from callibench.data.synth.world.scan import filter2d_deterministic

    p = PaperParams(fibre_angle=1.1, length_mm=0.4, anisotropy=1.5)
    k = fibre_kernel(p, 80.0 / 512)
    assert k.shape == (17, 17)
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur((rng.random((512, 512)) > 0.8).astype(np.float32), (0, 0), 3.0)
    ref = correlate(img.astype(np.float64), k.astype(np.float64), mode="constant")
    ipp, threads = cv2.ipp.useIPP(), cv2.getNumThreads()
    outs = set()
    try:
        for use_ipp in (True, False):
            cv2.ipp.setUseIPP(use_ipp)
            cv2.setNumThreads(2)
            for off in (0, 1, 3):
                buf = np.empty(img.size + off, np.float32)[off:].reshape(img.shape)
                buf[:] = img
                out = filter2d_deterministic(buf, k)
                assert np.abs(out - ref).max() < 1e-6
                outs.add(out.tobytes())
            assert cv2.getNumThreads() == 2  # restored
    finally:
        cv2.ipp.setUseIPP(ipp)
        cv2.setNumThreads(threads)
    assert len(outs) == 1


# -- measurement --------------------------------------------------------------------------

def _curvy(n: int = 600, rate: float = 120.0) -> Trajectory:
    t = np.arange(n) / rate
    pos = np.column_stack([40 + 20 * np.cos(t), 40 + 15 * np.sin(2 * t), -1 + np.sin(3 * t)])
    q = lean_quat(0.3 + 0.1 * np.sin(t), -0.8 + 0.5 * t, 0.2 * t)
    return Trajectory(t, pos, q, pos[:, 2] < 0)


def test_record_latency_and_registration_closed_form():
    tr = _curvy()
    m = MeasurementParams(pos_sd_mm=0.0, rot_sd_deg=0.0, latency_s=0.01, reg_rot_deg=0.8, reg_scale=1.007,
                          reg_shift_mm=(0.3, -0.2), centre_mm=(40.0, 40.0))
    rec = record(tr, m, np.random.default_rng(0))
    ts = np.clip(tr.t - 0.01, 0, None)
    x, y = 40 + 20 * np.cos(ts), 40 + 15 * np.sin(2 * ts)
    th = math.radians(0.8)
    # Exact trajectory between samples differs from the linear interpolation the recorder
    # uses by at most (dt^2 / 8) |x''| ~ 2e-4 mm here.
    ex = 40 + 1.007 * (math.cos(th) * (x - 40) - math.sin(th) * (y - 40)) + 0.3
    ey = 40 + 1.007 * (math.sin(th) * (x - 40) + math.cos(th) * (y - 40)) - 0.2
    assert np.allclose(rec.pos[2:, 0], ex[2:], atol=1e-3) and np.allclose(rec.pos[2:, 1], ey[2:], atol=1e-3)
    assert np.allclose(rec.pos[2:, 2], -1 + np.sin(3 * ts[2:]), atol=1e-3)
    # The handle axis turns with the registration about z.
    from callibench.geometry import quat_to_matrix

    a_true = quat_to_matrix(lean_quat(0.3 + 0.1 * np.sin(ts), -0.8 + 0.5 * ts, 0.2 * ts))[:, :, 2]
    a_rec = quat_to_matrix(rec.quat)[:, :, 2]
    az = np.arctan2(a_rec[:, 1], a_rec[:, 0]) - np.arctan2(a_true[:, 1], a_true[:, 0])
    assert np.allclose((az[2:] + np.pi) % (2 * np.pi) - np.pi, th, atol=1e-4)


def test_record_noise_sd():
    tr = _curvy(n=20000, rate=200.0)
    m = MeasurementParams(0.15, 0.4, 0.0, 0.0, 1.0, (0.0, 0.0), (40.0, 40.0))
    rec = record(tr, m, np.random.default_rng(1))
    e = rec.pos - tr.pos
    assert np.allclose(e.std(axis=0), 0.15, rtol=0.03)
    from scipy.spatial.transform import Rotation

    ang = (Rotation.from_quat(tr.quat).inv() * Rotation.from_quat(rec.quat)).magnitude()
    assert abs(math.degrees(np.sqrt(np.mean(ang**2))) - 0.4) < 0.02


# -- the world-gap switch, the log, v1 ---------------------------------------------------

def test_world_gap_settings():
    assert WORLD_GAPS == ("none", "brush", "ink", "measurement", "all")
    s = {g: world_setup(g) for g in WORLD_GAPS}
    assert not any([s["none"].footprint_brush, s["none"].world_ink, s["none"].measured])
    for g, flag in (("brush", "footprint_brush"), ("ink", "world_ink"), ("measurement", "measured")):
        on = [k for k in ("footprint_brush", "world_ink", "measured") if getattr(s[g], k)]
        assert on == [flag], (g, on)
    assert s["all"].footprint_brush and s["all"].world_ink and s["all"].measured
    with pytest.raises(ValueError, match="unknown world gap 'dry'.*none, brush, ink, measurement, all"):
        world_setup("dry")
    with pytest.raises(ValueError):
        SynthConfig(world_gap="dry")


def test_cli_unknown_world_gap_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "callibench.cli", "data", "synth", "--n", "1", "--out", str(tmp_path / "r"),
                        "--world-gap", "wet"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if ln]
    assert len(lines) == 1 and "--world-gap 'wet'" in lines[0] and "none, brush, ink, measurement, all" in lines[0], r.stderr


@pytest.fixture(scope="module")
def v2_log(tmp_path_factory):
    sys.path.insert(0, str(Path(__file__).parent))
    from test_synth import CHAR, _font_char

    log = synth_log(SampleSpec(0, "synth-run01", "口"), SynthConfig(seed=3), font_char=_font_char(CHAR))
    return log, log.write(tmp_path_factory.mktemp("v2") / "a.mcap")


def test_v2_log_keeps_truth_beside_recording(v2_log):
    log, p = v2_log
    s = read_sample(p)
    assert s.meta.generator == GENERATOR == "callibench.synth 2.0"
    assert s.meta.extra["world_gap"] == "all"
    true = read_true_trajectory(p)
    assert np.allclose(true.pos, log.true.pos, atol=1e-9) and np.allclose(s.trajectory.pos, log.sample.trajectory.pos, atol=1e-9)
    m = read_measurement(p)
    assert 0.1 <= m["pos_sd_mm"] <= 0.2 and 0.3 <= m["rot_sd_deg"] <= 0.5 and 0.005 <= m["latency_s"] <= 0.015
    assert abs(m["reg_rot_deg"]) <= 1 and abs(m["reg_scale"] - 1) <= 0.01 and math.hypot(*m["reg_shift_mm"]) <= 0.5
    # Methods read the recorded motion, which is not the truth.
    d = np.linalg.norm(s.trajectory.pos - true.pos, axis=1)
    assert 0.1 < d.mean() < 2.0


def test_v2_log_passes_validate_mcap(v2_log):
    tool = Path("/work/shared/tools/validate-mcap")
    if not tool.exists() or subprocess.run(["which", "node"], capture_output=True).returncode != 0:
        pytest.skip("validate-mcap or node not available")
    r = subprocess.run([str(tool), str(v2_log[1])], capture_output=True, text=True, timeout=300)
    if r.returncode == 2:
        pytest.skip(f"validate-mcap could not install its packages: {r.stderr}")
    assert r.returncode == 0 and "0 invalid" in r.stdout, r.stdout + r.stderr


def test_v1_log_asked_for_v2_field(tmp_path):
    tr = _curvy(50)
    meta = SampleMeta(sample_id="v1", calligrapher="synth-reg01", synthetic=True, generator="callibench.synth 1.0",
                      extra={"dataset": "CalliTraj-synth", "generator_version": "1.0"})
    p = write_sample(tmp_path / "v1.mcap", Sample(trajectory=tr, meta=meta, image=np.zeros((256, 256), np.float32)))
    for fn in (read_true_trajectory, read_measurement):
        with pytest.raises(CallitrajFormatError) as e:
            fn(p)
        msg = str(e.value)
        assert "\n" not in msg and "v1.mcap" in msg and "v2" in msg and "callibench.synth 1.0" in msg


def test_world_ink_for_replay():
    tr = _curvy(300)
    a = world_ink(tr, "synth-reg01", Canvas(80.0, 256), seed=4)
    b = world_ink(tr, "synth-reg01", Canvas(80.0, 256), seed=4)
    c = world_ink(tr, "synth-run02", Canvas(80.0, 256), seed=4)
    assert a.shape == (256, 256) and a.dtype == np.float32 and 0 <= a.min() and a.max() <= 1
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert (a > 0.5).mean() > 0.01


# -- determinism across processes and resumed builds ----------------------------------------

_WRITE = (
    "import sys; sys.path.insert(0, 'tests')\n"
    "from test_synth import CHAR, _font_char\n"
    "from callibench.data.synth import SampleSpec, SynthConfig, synth_log\n"
    "synth_log(SampleSpec(0, 'synth-run01', 'x'), SynthConfig(seed=3, world_gap=sys.argv[2]), font_char=_font_char(CHAR)).write(sys.argv[1])\n"
)


_WRITE_FONT = (
    "import sys\n"
    "from callibench.data.synth import SampleSpec, SynthConfig, synth_log\n"
    "synth_log(SampleSpec(0, 'synth-reg01', sys.argv[2]), SynthConfig(seed=0)).write(sys.argv[1])\n"
)
RUNS = 3  # a last-bit race flips at random: two agreeing runs proved nothing (issue 16 build)


def _bytes_in_processes(tmp_path: Path, code: str, *args: str) -> list[bytes]:
    root = Path(__file__).resolve().parents[1]
    outs = []
    for i in range(RUNS):
        p = tmp_path / f"{i}.mcap"
        env = dict(os.environ, PYTHONHASHSEED=str(100 + i))
        r = subprocess.run([sys.executable, "-c", code, str(p), *args], cwd=root, env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(p.read_bytes())
    return outs


@pytest.mark.parametrize("gap", ["all", "measurement"])
def test_same_seed_same_bytes_across_processes(tmp_path, gap):
    if gap == "measurement":
        pytest.importorskip("callibench.sim")
    outs = _bytes_in_processes(tmp_path, _WRITE, gap)
    assert all(o == outs[0] for o in outs[1:])


def test_stroke_data_sample_same_bytes_across_processes(tmp_path):
    # The stand-in centerline above skips the stroke data's width measurement, which is
    # where the builder's last-bit differences came from (the first character of the seed-0
    # plan, 篓, differed in about half of the runs); this builds from the stroke data.
    _stroke_data()
    outs = _bytes_in_processes(tmp_path, _WRITE_FONT, "\u7bd3")
    assert all(o == outs[0] for o in outs[1:])


def test_stroke_widths_are_exact_and_independent_of_memory_layout():
    # Font widths feed every depth of the planner; the distance transform behind them must
    # give the same bits wherever numpy puts its buffers (OpenCV's IPP path did not: about a
    # third of these calls differed in the last bit). Reference: scipy's exact EDT.
    _stroke_data()
    import cv2
    from scipy.ndimage import distance_transform_edt

    from callibench.canvas import DEFAULT_CANVAS as c
    from callibench.data.fontdata.strokes import _SS, _exact_distance, fill_contours_px, stroke_outlines_mm

    outlines, _ = stroke_outlines_mm("\u7bd3", c)
    ipp_before = cv2.ipp.useIPP()
    rng, keep = np.random.default_rng(0), []
    for contours in outlines:
        fine = fill_contours_px([c.mm_to_px(x) * _SS for x in contours], (c.shape[0] * _SS, c.shape[1] * _SS), ss=1)
        b = (fine > 0.5).astype(np.uint8)
        rows, cols = np.flatnonzero(b.any(axis=1)), np.flatnonzero(b.any(axis=0))
        crop = np.pad(b[rows[0] - 2 : rows[-1] + 3, cols[0] - 2 : cols[-1] + 3], 1)  # as the loader crops
        ref = distance_transform_edt(crop).astype(np.float32)
        for _ in range(4):
            keep.append(np.empty(int(rng.integers(1, 20000)), np.uint8))  # move the next buffers around
            got = _exact_distance(crop.copy())
            assert got.dtype == np.float32 and np.array_equal(got, ref)
    assert cv2.ipp.useIPP() == ipp_before  # the caller's IPP setting is restored


def _stroke_data() -> None:
    try:
        from callibench.data.fontdata import load_character

        load_character("一")
    except Exception as e:  # stroke data not installed on this machine
        pytest.skip(f"stroke data not available: {e}")


_BUILD = (
    "import sys\n"
    "from callibench.data.synth import SampleSpec, SynthConfig, build_dataset\n"
    "specs = [SampleSpec(i, n, c) for i, (n, c) in enumerate([('synth-reg01', '一'), ('synth-run02', '二'), ('synth-reg03', '三'), ('synth-run01', '十')])]\n"
    "build_dataset(sys.argv[1], 4, SynthConfig(seed=2), specs=specs, progress=False)\n"
)


def test_killed_build_resumes_to_same_bytes(tmp_path):
    _stroke_data()
    root = Path(__file__).resolve().parents[1]
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    r = subprocess.run([sys.executable, "-c", _BUILD, str(whole)], cwd=root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    p = subprocess.Popen([sys.executable, "-c", _BUILD, str(cut)], cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    while time.time() - t0 < 300 and len(list(cut.glob("logs/*/*.mcap"))) < 1 and p.poll() is None:
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    n_cut = len(list(cut.glob("logs/*/*.mcap")))
    assert n_cut < 4, "the build finished before it could be killed"
    r = subprocess.run([sys.executable, "-c", _BUILD, str(cut)], cwd=root, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    a = sorted(x.relative_to(whole).as_posix() for x in whole.rglob("*") if x.is_file())
    b = sorted(x.relative_to(cut).as_posix() for x in cut.rglob("*") if x.is_file())
    assert a == b
    for rel in a:
        assert (whole / rel).read_bytes() == (cut / rel).read_bytes(), rel


def test_manifest_version_grows_with_n_and_refuses_other_worlds(tmp_path):
    import json

    from callibench.data.synth.build import _check_manifest, dataset_version

    assert dataset_version(1000, 0) == "callitraj-synth-n1000-seed0-v2.0"
    assert dataset_version(200, 0, "none") == "callitraj-synth-n200-seed0-v2.0-gap-none"
    m = {"generator": GENERATOR, "world_gap": "all", "n": 2, "dataset_version": dataset_version(2, 0)}
    _check_manifest(tmp_path, m)
    _check_manifest(tmp_path, dict(m, n=4, dataset_version=dataset_version(4, 0)))  # a resume to a larger n
    assert json.loads((tmp_path / "synth.json").read_text())["dataset_version"] == "callitraj-synth-n4-seed0-v2.0"
    _check_manifest(tmp_path, m)  # a smaller prefix leaves it alone
    assert json.loads((tmp_path / "synth.json").read_text())["n"] == 4
    with pytest.raises(ValueError, match=r"differs in \['world_gap'\]"):
        _check_manifest(tmp_path, dict(m, world_gap="none"))
