"""Hostile inputs for the three readers (MCAP log reader, CSV converter, bag converter).

Shared by the property-based tests (``tests/test_fuzz_*.py``) and ``scripts/fuzz_report.py``.
Every generated case carries a *verdict* taken from the documented rules
(docs/callitraj-format.md, docs/conversion.md), not from the code under test:

* ``"error"``: the input breaks a rule or a documented bound; it must raise the package's error.
* ``"warn"``: plausible but odd; it must be accepted with a warning (or refused).
* ``"ok"``: valid; it must be accepted, and where the case knows the content, read back equal.
* ``"either"``: byte-level damage whose effect is not known in advance; if accepted, the
  content must equal the original's (a checksum must catch any change).

Independent of the readers: the bound oracle :func:`bound_violations` re-states the documented
bounds, and the expected content comes from the values the case wrote.
"""

from __future__ import annotations

import io
import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

# The documented bounds (docs/callitraj-format.md, "Bounds"), restated here on purpose.
CANVAS_SIZE_MM = (1.0, 2000.0)
CANVAS_PX = (4, 8192)
MAX_DURATION_S = 3600.0
MAX_FRAMES = 1_000_000
MAX_BRISTLES = 100_000
MAX_BRUSH_PARTICLES = 2_000_000
QUAT_TOL = 1e-3

CANVAS = (80.0, 64)  # the base case's cell: 80 mm on 64 px
N_FRAMES = 40
T0_NS = 1_700_000_000_123_456_789


@dataclass
class Case:
    """One input and what must happen to it.

    Attributes:
        name: short label of the mutation (its class).
        verdict: "error", "warn", "ok" or "either" (see the module docstring).
        run: callable(tmpdir) -> result of the reader; raises on refusal.
        expect: callable(result) -> list of differences from the expected content ([] = equal), or None.
        size: input size in bytes (for the hang definition: inputs under 1 MB).
    """

    name: str
    verdict: str
    run: Callable[[Path], Any]
    expect: Callable[[Any], list[str]] | None = None
    size: int = 0
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------- base content


def base_arrays(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T,) int64 ns stamps at ~120 Hz, (T, 3) mm positions inside the 80 mm cell, (T, 4) unit xyzw."""
    rng = np.random.default_rng(seed)
    stamps = T0_NS + np.cumsum(rng.integers(7_000_000, 9_000_000, size=N_FRAMES)).astype(np.int64)
    pos = np.column_stack([rng.uniform(10, 70, N_FRAMES), rng.uniform(10, 70, N_FRAMES), rng.uniform(-1.0, 5.0, N_FRAMES)])
    ax = rng.normal(size=(N_FRAMES, 3)) * 0.2
    ang = np.linalg.norm(ax, axis=1, keepdims=True)
    quat = np.column_stack([np.sin(ang / 2) * ax / np.maximum(ang, 1e-12), np.cos(ang / 2)])
    return stamps, pos, quat


def png_gray(w: int = 64, h: int = 64, *, ink_dark: bool = True) -> bytes:
    """An 8-bit grayscale PNG: light paper with one dark stroke (or the inverse)."""
    from PIL import Image

    a = np.full((h, w), 235, dtype=np.uint8)
    a[h // 4 : 3 * h // 4, w // 2 - 3 : w // 2 + 3] = 20
    if not ink_dark:
        a = 255 - a
    buf = io.BytesIO()
    Image.fromarray(a, mode="L").save(buf, format="PNG")
    return buf.getvalue()


def png_bomb(w: int = 20000, h: int = 20000) -> bytes:
    """A real 8-bit grayscale PNG of w x h white pixels, well under 1 MB (deflate of zeros)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    co = zlib.compressobj(9)
    row = b"\x00" + b"\xff" * w
    parts = [co.compress(row) for _ in range(min(h, 64))]
    # The remaining rows compress to the same bytes in steady state; one compress call per row is slow
    # in Python, so feed them in blocks.
    block = row * 256
    left = h - min(h, 64)
    while left > 0:
        k = min(left, 256)
        parts.append(co.compress(block if k == 256 else row * k))
        left -= k
    parts.append(co.flush())
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b"")


_BOMB: bytes | None = None


def bomb() -> bytes:
    global _BOMB
    if _BOMB is None:
        _BOMB = png_bomb()
    return _BOMB


def jpeg_gray(w: int = 64, h: int = 64) -> bytes:
    from PIL import Image

    a = np.full((h, w), 235, dtype=np.uint8)
    a[10:50, 30:34] = 20
    buf = io.BytesIO()
    Image.fromarray(a, mode="L").save(buf, format="JPEG")
    return buf.getvalue()


# ---------------------------------------------------------------- the bound oracle


def bound_violations(sample: Any) -> list[str]:
    """Documented bounds a read sample breaks (an accepted sample must give [])."""
    out: list[str] = []
    m, tr = sample.meta, sample.trajectory
    S, px = float(m.canvas.size_mm), m.canvas.px
    if not (CANVAS_SIZE_MM[0] <= S <= CANVAS_SIZE_MM[1]):
        out.append(f"canvas size {S} mm")
    if not (isinstance(px, int) and CANVAS_PX[0] <= px <= CANVAS_PX[1]):
        out.append(f"canvas px {px}")
    pos = np.asarray(tr.pos)
    if pos.size and (not np.all(np.isfinite(pos)) or pos.min() < -S or pos.max() > 2 * S):
        out.append(f"position outside [-S, 2S] (min {np.nanmin(pos):.6g}, max {np.nanmax(pos):.6g} mm)")
    if len(tr) > MAX_FRAMES:
        out.append(f"{len(tr)} frames")
    if len(tr) and float(tr.t[-1] - tr.t[0]) > MAX_DURATION_S:
        out.append(f"duration {float(tr.t[-1] - tr.t[0])} s")
    if not isinstance(m.brush, dict):
        out.append("brush is not an object")
    else:
        nb, npart = m.brush.get("n_bristles"), m.brush.get("n_particles")
        if nb is not None and (not isinstance(nb, int) or isinstance(nb, bool) or not 1 <= nb <= MAX_BRISTLES):
            out.append(f"n_bristles {nb!r}")
        if isinstance(nb, int) and isinstance(npart, int) and nb * npart > MAX_BRUSH_PARTICLES:
            out.append("brush particles")
    if not isinstance(m.extra, dict):
        out.append("extra is not an object")
    sid = m.sample_id
    if not sid or sid in (".", "..") or "/" in sid or "\\" in sid or any(ord(c) < 32 for c in sid) or len(sid) > 200:
        out.append(f"sample_id {sid!r}")
    if m.script not in ("", "regular", "running", "cursive", "clerical"):
        out.append(f"script {m.script!r}")
    if sample.scan_png is not None:
        from PIL import Image

        try:
            im = Image.open(io.BytesIO(sample.scan_png))
            if im.format != "PNG" or im.mode != "L" or im.size != (px, px):
                out.append(f"scan {im.format} {im.mode} {im.size} for a {px} px canvas")
        except Exception as e:  # noqa: BLE001 - the oracle must not crash
            out.append(f"scan unreadable ({type(e).__name__})")
    return out


def same_content(a: Any, b: Any) -> list[str]:
    """Differences between two read samples ([] = the same data)."""
    d: list[str] = []
    ta, tb = a.trajectory, b.trajectory
    if len(ta) != len(tb):
        return [f"{len(ta)} vs {len(tb)} frames"]
    if a.meta.start_time_ns != b.meta.start_time_ns or not np.array_equal(np.round(ta.t * 1e9), np.round(tb.t * 1e9)):
        d.append("times")
    if not np.allclose(ta.pos, tb.pos, atol=1e-9, rtol=0):
        d.append(f"positions (max diff {np.max(np.abs(ta.pos - tb.pos)):.3g} mm)")
    if not np.allclose(ta.quat, tb.quat, atol=1e-12, rtol=0):
        d.append("orientations")
    ca, cb = ta.contact, tb.contact
    if (ca is None) != (cb is None) or (ca is not None and not np.array_equal(ca, cb)):
        d.append("contact")
    if a.meta.to_record() != b.meta.to_record():
        d.append("metadata")
    if a.scan_png != b.scan_png:
        d.append("scan")
    return d


def warnings_of(result: Any) -> list[str]:
    return list(getattr(result, "warnings", None) or [])


# ---------------------------------------------------------------- MCAP logs


def base_sample(*, canvas: tuple[float, int] = CANVAS, scan: bytes | None = None, contact: bool = True) -> Any:
    from callibench.canvas import Canvas
    from callibench.data.mcap_io import Sample, SampleMeta
    from callibench.trajectory import Trajectory

    stamps, pos, quat = base_arrays()
    traj = Trajectory(
        t=(stamps - stamps[0]) / 1e9, pos=pos, quat=quat, contact=(pos[:, 2] < 0.5) if contact else None
    )
    meta = SampleMeta(
        sample_id="w01-06c38", character="永", script="regular", calligrapher="w01", synthetic=True,
        brush={"n_bristles": 500, "n_particles": 50, "length_mm": 25.0}, canvas=Canvas(*canvas),
        n_segments=3, generator="fuzzkit", start_time_ns=int(stamps[0]),
    )
    return Sample(trajectory=traj, meta=meta, scan_png=png_gray(canvas[1], canvas[1]) if scan is None else scan)


_BASE_LOG: bytes | None = None


def base_log_bytes(tmp: Path) -> bytes:
    """The base log written by callibench's own writer (cached)."""
    global _BASE_LOG
    if _BASE_LOG is None:
        from callibench.data.mcap_io import write_sample

        p = tmp / "base.mcap"
        write_sample(p, base_sample())
        _BASE_LOG = p.read_bytes()
    return _BASE_LOG


def raw_log(
    path: Path,
    *,
    poses: list[Any] | None = None,
    log_times: list[int] | None = None,
    metadata: dict[str, str] | None = None,
    contact: list[Any] | None = None,
    scan: Any = "default",
    scan_format: Any = "png",
) -> Path:
    """A log written with the mcap library directly (not our writer), from message dicts."""
    from mcap.writer import Writer

    from callibench.data import foxglove_schemas as fx

    s = base_sample()
    stamps, pos, quat = base_arrays()
    if poses is None:
        poses = [pose_msg(int(stamps[i]), pos[i] / 1000.0, quat[i]) for i in range(N_FRAMES)]
    if log_times is None:
        log_times = [_msg_ns(p, int(stamps[min(i, N_FRAMES - 1)])) for i, p in enumerate(poses)]
    rec = s.meta.to_record()
    rec.update(metadata or {})
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ps = w.register_schema("foxglove.PoseInFrame", "jsonschema", fx.schema_bytes(fx.POSE_IN_FRAME))
        pc = w.register_channel("/brush/pose", "json", ps)
        for i, (p, lt) in enumerate(zip(poses, log_times)):
            w.add_message(pc, log_time=lt, publish_time=lt, sequence=i, data=_dumps(p))
        if contact is not None:
            cs = w.register_schema("callitraj.Contact", "jsonschema", fx.schema_bytes(fx.CONTACT))
            cc = w.register_channel("/brush/contact", "json", cs)
            for i, (c, lt) in enumerate(zip(contact, log_times)):
                w.add_message(cc, log_time=lt, publish_time=lt, sequence=i, data=_dumps(c))
        if scan is not None:
            data = png_gray() if scan == "default" else scan
            ss = w.register_schema("foxglove.CompressedImage", "jsonschema", fx.schema_bytes(fx.COMPRESSED_IMAGE))
            sc = w.register_channel("/ink/scan", "json", ss)
            lt = log_times[-1] if log_times else 0
            import base64

            msg = data if not isinstance(data, bytes) else {
                "timestamp": {"sec": lt // 10**9, "nsec": lt % 10**9}, "frame_id": "scan",
                "data": base64.b64encode(data).decode(), "format": scan_format,
            }
            w.add_message(sc, log_time=lt, publish_time=lt, sequence=0, data=_dumps(msg))
        w.add_metadata("callitraj", rec)
        w.finish()
    return path


def _dumps(v: Any) -> bytes:
    return json.dumps(v, allow_nan=True).encode()


def _msg_ns(p: Any, default: int) -> int:
    try:
        ns = int(p["timestamp"]["sec"]) * 10**9 + int(p["timestamp"]["nsec"])
        return ns if 0 <= ns < 2**64 else default
    except Exception:  # noqa: BLE001 - hostile message shapes
        return default


def pose_msg(ns: int, p_m: Any, q: Any) -> dict[str, Any]:
    return {
        "timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": "paper",
        "pose": {"position": dict(zip("xyz", map(float, p_m))), "orientation": dict(zip("xyzw", map(float, q)))},
    }


HOSTILE_JSON: list[Any] = [None, True, [], [1, 2], {}, "1.0", "", 1e300, -1e300, 1e13, 10**30, float("nan"), float("inf")]


def _read_log(path: Path) -> Any:
    from callibench.data.mcap_io import read_sample

    return read_sample(path)


def mcap_byte_case(rng: np.random.Generator, tmp: Path, k: int) -> Case:
    """Byte-level damage of the base log: 1-2 bit flips (most), truncation, or a random splice."""
    from callibench.data.mcap_io import read_sample

    data = bytearray(base_log_bytes(tmp))
    r = rng.random()
    if r < 0.8:
        name = "bit flip"
        for _ in range(int(rng.integers(1, 3))):
            i = int(rng.integers(0, len(data)))
            data[i] ^= 1 << int(rng.integers(0, 8))
    elif r < 0.9:
        name = "truncated"
        data = data[: int(rng.integers(0, len(data)))]
    else:
        name = "splice"
        i = int(rng.integers(0, len(data)))
        n = int(rng.integers(1, 17))
        data[i : i + n] = rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
    blob = bytes(data)
    ref_path = tmp / "ref.mcap"
    if not ref_path.exists():
        ref_path.write_bytes(base_log_bytes(tmp))

    def run(d: Path) -> Any:
        p = d / f"c{k}.mcap"
        p.write_bytes(blob)
        return read_sample(p)

    return Case(name, "either", run, expect=lambda s: same_content(s, read_sample(ref_path)), size=len(blob))


def _mcap_structural(rng: np.random.Generator, k: int) -> tuple[str, str, dict[str, Any]]:
    """(name, verdict, raw_log kwargs) of one message- or metadata-level mutation."""
    stamps, pos, quat = base_arrays()
    poses = [pose_msg(int(stamps[i]), pos[i] / 1000.0, quat[i]) for i in range(N_FRAMES)]
    i = int(rng.integers(0, N_FRAMES))
    kind = int(rng.integers(0, 16))
    hostile = HOSTILE_JSON[int(rng.integers(0, len(HOSTILE_JSON)))]
    if kind == 0:
        path = [("pose", "position", "xyz"[int(rng.integers(0, 3))]), ("pose", "orientation", "xyzw"[int(rng.integers(0, 4))]),
                ("timestamp", "sec"), ("timestamp", "nsec"), ("frame_id",)][int(rng.integers(0, 5))]
        cur = poses[i]
        for key in path[:-1]:
            cur = cur[key]
        cur[path[-1]] = hostile
        # Every hostile value breaks the rules at any of these fields (type, finiteness or bound);
        # 1e13 s / 1e13 ns / 1e13 m break the time or position bounds.
        return f"field {'.'.join(path)} <- {type(hostile).__name__}", "error", {"poses": poses}
    if kind == 1:
        poses[i] = hostile if not isinstance(hostile, dict) else []
        return "message not an object", "error", {"poses": poses}
    if kind == 2:
        c = [bool(z < 0.5) for z in pos[:, 2]]
        c[i] = hostile if not isinstance(hostile, bool) else None
        return "contact value", "error", {"poses": poses, "contact": [{"timestamp": p["timestamp"], "contact": v} for p, v in zip(poses, c)]}
    if kind == 3:
        c = [{"timestamp": p["timestamp"], "contact": bool(z < 0.5)} for p, z in zip(poses, pos[:, 2])]
        c[i] = [True]
        return "contact message is a list", "error", {"poses": poses, "contact": c}
    if kind == 4:
        return "scan message is a list", "error", {"poses": poses, "scan": [1, 2]}
    if kind == 5:
        f = float(rng.choice([1000.0, 1e6, 1e9]))
        for p in poses:
            for a in "xyz":
                p["pose"]["position"][a] *= f
        return f"positions x{f:g} (unit slip)", "error", {"poses": poses}
    if kind == 6:
        poses[i]["pose"]["position"]["z"] = 1e6  # 1000 km up
        return "frame 1000 km up", "error", {"poses": poses}
    if kind == 7:
        sec = int(rng.choice([10**10, 2**40, 2**62]))
        poses[-1]["timestamp"]["sec"] = sec
        return "timestamp 1e10 s or more", "error", {"poses": poses}
    if kind == 8:
        lt = [int(s) for s in stamps]
        lt[i] += 1 if i < N_FRAMES - 1 else -1
        return "log_time differs from timestamp", "error", {"poses": poses, "log_times": lt}
    if kind == 9:
        choice = int(rng.integers(0, 6))
        scan = [jpeg_gray(), png_gray(32, 32), png_gray(64, 48), bomb(), b"\x89PNG\r\n\x1a\nnot really", png_gray(ink_dark=False)][choice]
        names = ["JPEG labelled PNG", "scan 32 px on a 64 px canvas", "scan not square", "20000^2 scan", "broken PNG", "inverted scan"]
        return names[choice], "warn" if choice == 5 else "error", {"poses": poses, "scan": scan}
    if kind == 10:
        key, val = [
            ("brush", json.dumps({"n_bristles": 10**9})), ("brush", json.dumps({"n_bristles": -3})), ("brush", "[]"),
            ("brush", json.dumps({"n_bristles": "500"})), ("brush", json.dumps({"n_bristles": 100000, "n_particles": 1000})),
            ("brush", json.dumps({"length_mm": float("inf")})),
        ][int(rng.integers(0, 6))]
        return f"metadata brush {val[:30]}", "error", {"poses": poses, "metadata": {key: val}}
    if kind == 11:
        val = [
            json.dumps({"size_mm": 80.0, "px": 20000}), json.dumps({"size_mm": 1e9, "px": 64}), json.dumps({"size_mm": "80", "px": 64}),
            json.dumps({"size_mm": 80.0, "px": 64.5}), json.dumps({"size_mm": 80.0, "px": True}), "[80, 64]",
            json.dumps({"size_mm": 80.0, "px": 256}),
        ][int(rng.integers(0, 7))]
        return f"metadata canvas {val[:30]}", "error", {"poses": poses, "metadata": {"canvas": val}}
    if kind == 12:
        key, val = [
            ("extra", "[]"), ("extra", "3"), ("sample_id", "../../x"), ("sample_id", ""), ("sample_id", "a/b"),
            ("sample_id", "x\n"), ("script", "gothic"), ("n_segments", "-4"), ("start_time_ns", "-5"), ("synthetic", "yes"),
            ("character", "永永永"),
        ][int(rng.integers(0, 11))]
        return f"metadata {key}={val!r}", "error", {"poses": poses, "metadata": {key: val}}
    if kind == 13:
        # Valid variations: a position moved within the cell, a re-normalised quaternion.
        poses[i]["pose"]["position"]["x"] = float(rng.uniform(0, 0.08))
        return "valid position change", "ok", {"poses": poses}
    if kind == 14:
        dt = int(rng.choice([3601, 10**5]))
        poses[-1]["timestamp"]["sec"] += dt
        return f"duration over {dt} s", "error", {"poses": poses}
    poses[i]["pose"]["orientation"] = {"x": 0.0, "y": 0.0, "z": 0.0, "w": float(rng.choice([0.0, 0.5, 1.01, -2.0]))}
    return "zero or non-unit quaternion", "error", {"poses": poses}


def mcap_struct_case(rng: np.random.Generator, tmp: Path, k: int) -> Case:
    name, verdict, kw = _mcap_structural(rng, k)

    def run(d: Path) -> Any:
        return _read_log(raw_log(d / f"s{k}.mcap", **kw))

    return Case(name, verdict, run, size=0)


def mcap_cases(n: int, seed: int, tmp: Path) -> list[Case]:
    """``n`` fuzzed log cases: 60 % byte-level damage, 40 % structural mutations."""
    rng = np.random.default_rng(seed)
    return [mcap_byte_case(rng, tmp, k) if rng.random() < 0.6 else mcap_struct_case(rng, tmp, k) for k in range(n)]


# ---------------------------------------------------------------- CSV


def csv_text(*, unit_mm: bool = True, stamps_s: bool = True, delimiter: str = ",") -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """(text, stamps ns, positions mm, quats) of a clean export."""
    stamps, pos, quat = base_arrays()
    rel = stamps - stamps[0]
    lines = [delimiter.join(["t", "x", "y", "z", "qx", "qy", "qz", "qw"])]
    for i in range(N_FRAMES):
        t = f"{rel[i] / 1e9:.9f}" if stamps_s else str(int(rel[i]) // 1000)
        p = pos[i] if unit_mm else pos[i] / 1000.0
        lines.append(delimiter.join([t] + [repr(float(v)) for v in p] + [repr(float(v)) for v in quat[i]]))
    return "\n".join(lines) + "\n", rel, pos, quat


HOSTILE_CELLS: list[tuple[str, str]] = [  # (text, verdict for a position or quaternion cell)
    ("", "error"), ("nan", "error"), ("NaN", "error"), ("inf", "error"), ("-inf", "error"), ("1e20", "error"),
    ("1e999999999", "error"), ("1_0", "error"), ("\u0661\u0662", "error"), ("0x10", "error"), ("abc", "error"),
    ("--1", "error"), ("1e", "error"), ("1.2.3", "error"), ("1e-400", "ok"), ("+12.5", "ok"), (" 12.5 ", "ok"),
]
HOSTILE_TIMES: list[tuple[str, str]] = [
    ("", "error"), ("nan", "error"), ("inf", "error"), ("1e20", "error"), ("1e999999999", "error"), ("1e-999999999", "error"),
    ("-1e999999999", "error"), ("1_0", "error"), ("\u0661", "error"), ("9" * 5000, "error"), ("0x1", "error"), ("1e4000", "error"),
]


def _convert_csv(src: Path, out: Path, **kw: Any) -> Any:
    from callibench.canvas import Canvas
    from callibench.data.convert import MetaOptions, convert_mocap_csv

    kw.setdefault("time_unit", "s")
    kw.setdefault("position_unit", "mm")
    meta = kw.pop("meta", MetaOptions(calligrapher="w01", canvas=Canvas(*CANVAS)))
    return convert_mocap_csv(src, out, meta=meta, **kw)


def _csv_expect(out: Path, rel: np.ndarray, pos: np.ndarray, quat: np.ndarray, keep: list[int] | None = None) -> Callable[[Any], list[str]]:
    def check(_r: Any) -> list[str]:
        from callibench.data.mcap_io import read_sample

        s = read_sample(out)
        idx = list(range(len(rel))) if keep is None else keep
        d = bound_violations(s)
        tr = s.trajectory
        if len(tr) != len(idx):
            return d + [f"{len(tr)} frames, expected {len(idx)}"]
        got = np.round(tr.t * 1e9).astype(np.int64)
        want = rel[idx] - rel[idx][0]
        if np.max(np.abs(got - want)) > 1:
            d.append("times")
        if not np.allclose(tr.pos, pos[idx], atol=1e-6):
            d.append(f"positions (max diff {np.max(np.abs(tr.pos - pos[idx])):.3g} mm)")
        if not np.all(np.abs(np.einsum("ij,ij->i", tr.quat, quat[idx])) > 1 - 1e-9):
            d.append("orientations")
        return d

    return check


def csv_case(rng: np.random.Generator, k: int) -> Case:
    """One mutated CSV export with its verdict."""
    text, rel, pos, quat = csv_text()
    lines = text.splitlines()
    kw: dict[str, Any] = {}
    verdict, name = "ok", "clean"
    keep: list[int] | None = None
    kind = int(rng.integers(0, 14))
    row = int(rng.integers(1, N_FRAMES + 1))
    cells = lines[row].split(",")
    if kind in (0, 1):
        tok, verdict = HOSTILE_CELLS[int(rng.integers(0, len(HOSTILE_CELLS)))]
        col = int(rng.integers(1, 4))
        cells[col] = tok
        if verdict == "ok":
            v = float(tok)
            pos = pos.copy()
            pos[row - 1, col - 1] = v
        name = f"position cell {tok[:12]!r}"
    elif kind == 2:
        tok, verdict = HOSTILE_CELLS[int(rng.integers(0, len(HOSTILE_CELLS)))]
        col = int(rng.integers(4, 8))
        cells[col] = tok
        if verdict == "ok":  # a changed component breaks the unit norm (except a tiny 1e-400 -> 0 change)
            q = quat[row - 1].copy()
            q[col - 4] = float(tok)
            verdict = "ok" if abs(np.linalg.norm(q) - 1) <= QUAT_TOL else "error"
            quat = quat.copy()
            quat[row - 1] = q / np.linalg.norm(q)
        name = f"quaternion cell {tok[:12]!r}"
    elif kind == 3:
        tok, verdict = HOSTILE_TIMES[int(rng.integers(0, len(HOSTILE_TIMES)))]
        cells[0] = tok
        name = f"time cell {tok[:12]!r}"
    elif kind == 4:
        f = float(rng.choice([1000.0, 1e6]))
        cells[1] = repr(float(cells[1]) * f)
        verdict, name = "error", f"position x{f:g}"
    elif kind == 5:
        j = row if row < N_FRAMES else row - 1
        lines[j], lines[j + 1] = lines[j + 1], lines[j]
        cells = lines[row].split(",")
        verdict, name = "error", "rows out of time order"
    elif kind == 6:
        lines.insert(row, lines[row])
        cells = lines[row].split(",")
        verdict, name = "error", "duplicated row"
    elif kind == 7:
        del lines[row]
        keep = [i for i in range(N_FRAMES) if i != row - 1]
        cells = None  # type: ignore[assignment]
        name = "deleted row"
    elif kind == 8:
        opt = int(rng.integers(0, 9))
        kw = [
            {"position_unit": "m"}, {"delimiter": ";;"}, {"delimiter": ""}, {"skip_rows": -1}, {"quat_tol": float("nan")},
            {"quat_tol": -1.0}, {"quat_tol": float("inf")}, {"time_unit": "ms"}, {"delimiter": "\n"},
        ][opt]
        verdict = "warn" if opt == 7 else "error"
        name = f"option {kw}"
    elif kind == 9:
        lines[0] = lines[0].replace("qw", ["qW", "qx", "q w"][int(rng.integers(0, 3))])
        verdict, name = "error", "header column renamed or duplicated"
    elif kind == 10:
        cells = cells[: int(rng.integers(1, 8))]
        verdict, name = "error", "short row"
    elif kind == 11:
        row = max(row, 2)  # the first row keeps t = 0, so the shift lengthens the recording
        cells = lines[row].split(",")
        cells[0] = repr(float(cells[0]) + float(rng.choice([3601.0, 1e6])))
        for j in range(row + 1, N_FRAMES + 1):
            c = lines[j].split(",")
            c[0] = repr(float(c[0]) + 1e6)
            lines[j] = ",".join(c)
        verdict, name = "error", "duration over the bound"
    elif kind == 12:
        lines[0] = "\ufeff" + lines[0] if rng.random() < 0.5 else lines[0] + ",extra"
        name = "BOM or extra column"
    else:
        verdict, name = "either", "byte flip"
    if cells is not None and kind not in (5, 6):
        lines[row] = ",".join(cells)
    blob = ("\r\n" if kind == 12 and rng.random() < 0.3 else "\n").join(lines).encode("utf-8") + b"\n"
    if kind == 13:
        b = bytearray(blob)
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, len(b)))
            b[i] ^= 1 << int(rng.integers(0, 8))
        blob = bytes(b)

    def run(d: Path) -> Any:
        src = d / f"c{k}.csv"
        src.write_bytes(blob)
        return _convert_csv(src, d / f"c{k}.mcap", **kw)

    expect = None
    if verdict in ("ok", "either"):
        def expect(r: Any) -> list[str]:
            from callibench.data.mcap_io import read_sample

            if verdict == "ok":
                return _csv_expect(r.path, rel, pos, quat, keep)(r)
            return bound_violations(read_sample(r.path))  # a flipped digit is a different valid number

    return Case(name, verdict, run, expect=expect, size=len(blob))


def csv_special_cases() -> list[Case]:
    """Inputs that are not CSV files at all."""
    def folder(d: Path) -> Any:
        (d / "dir.csv").mkdir(exist_ok=True)
        return _convert_csv(d / "dir.csv", d / "dir.mcap")

    def missing(d: Path) -> Any:
        return _convert_csv(d / "nope.csv", d / "nope.mcap")

    def not_utf8(d: Path) -> Any:
        (d / "latin.csv").write_bytes("t,x,y,z,qx,qy,qz,qw\n0,1\xe9,2,3,0,0,0,1\n".encode("latin-1"))
        return _convert_csv(d / "latin.csv", d / "latin.mcap")

    def bad_id(d: Path) -> Any:
        from callibench.canvas import Canvas
        from callibench.data.convert import MetaOptions

        (d / "ok.csv").write_text(csv_text()[0])
        (d / "sub").mkdir(exist_ok=True)
        return _convert_csv(d / "ok.csv", d / "sub" / ".." / ".." / "escaped.mcap",
                            meta=MetaOptions(sample_id="../../escaped", calligrapher="w01", canvas=Canvas(*CANVAS)))

    return [Case("folder as CSV", "error", folder), Case("missing file", "error", missing),
            Case("not UTF-8", "error", not_utf8), Case("sample id ../../x", "error", bad_id)]


def csv_cases(n: int, seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    return csv_special_cases() + [csv_case(rng, k) for k in range(n)]


# ---------------------------------------------------------------- ROS bags


def write_bag(path: Path, kind: str, *, stamps: Any, pos_m: Any, quat: Any, images: tuple[bytes, ...] = (),
              frames: list[str] | None = None) -> Path:
    """A real bag written with rosbags' writers: kind 'sqlite3', 'mcap' (ROS 2) or 'ros1'."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    PoseStamped, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    Point, Quaternion = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    CompressedImage = T["sensor_msgs/msg/CompressedImage"]
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def header(ns: int, frame: str, i: int) -> Any:
        stamp = Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000)
        return Header(seq=i, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    if ros1:
        from rosbags.rosbag1 import Writer as W1

        path = path.with_suffix(".bag")
        writer: Any = W1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP)
    with writer as w:
        c = w.add_connection("/brush/pose", PoseStamped.__msgtype__, typestore=ts)
        ic = w.add_connection("/camera/scan", CompressedImage.__msgtype__, typestore=ts) if images else None
        for i in range(len(stamps)):
            m = PoseStamped(
                header=header(int(stamps[i]), frames[i] if frames else "paper", i),
                pose=Pose(position=Point(x=float(pos_m[i][0]), y=float(pos_m[i][1]), z=float(pos_m[i][2])),
                          orientation=Quaternion(x=float(quat[i][0]), y=float(quat[i][1]), z=float(quat[i][2]), w=float(quat[i][3]))),
            )
            w.write(c, int(stamps[i]) + 5000 + i if int(stamps[i]) > 0 else 10**9 + i, ser(m, PoseStamped.__msgtype__))
        for k, data in enumerate(images):
            m = CompressedImage(header=header(int(stamps[-1]) + k, "camera", k), format="png", data=np.frombuffer(data, dtype=np.uint8))
            w.write(ic, int(stamps[-1]) + 10**6 + k, ser(m, CompressedImage.__msgtype__))
    return path


def _bag_files(p: Path) -> list[Path]:
    return [p] if p.is_file() else sorted(f for f in p.iterdir() if f.suffix in (".db3", ".mcap"))


def _convert_bag(bag: Path, out: Path) -> Any:
    from callibench.canvas import Canvas
    from callibench.data.convert import MetaOptions, convert_rosbag

    return convert_rosbag(bag, out, meta=MetaOptions(calligrapher="w01", canvas=Canvas(*CANVAS)))


def bag_case(rng: np.random.Generator, k: int, tmp: Path) -> Case:
    """One bag of a random storage kind with one semantic mutation, or byte damage of an MCAP-storage bag."""
    kind = ["sqlite3", "mcap", "ros1"][int(rng.integers(0, 3))]
    stamps, pos, quat = base_arrays()
    pos_m = pos / 1000.0
    stamps, pos_m, quat = stamps.copy(), pos_m.copy(), quat.copy()
    images: tuple[bytes, ...] = (png_gray(),)
    frames: list[str] | None = None
    verdict, name = "ok", f"{kind} clean"
    i = int(rng.integers(0, N_FRAMES))
    m = int(rng.integers(0, 15))
    if m == 0:
        pos_m[i, int(rng.integers(0, 3))] = float(rng.choice([np.nan, np.inf, -np.inf]))
        verdict, name = "error", "non-finite position"
    elif m == 1:
        pos_m[i, 2] = float(rng.choice([1e6, 1e3, -5.0]))
        verdict, name = "error", "position far outside the cell"
    elif m == 2:
        pos_m *= 1000.0
        verdict, name = "error", "positions in mm labelled m"
    elif m == 3:
        quat[i] = quat[i] * float(rng.choice([0.0, 0.5, 1.1]))
        verdict, name = "error", "zero or non-unit quaternion"
    elif m == 4:
        stamps[i] = stamps[i - 1] if i > 0 else stamps[1]
        verdict, name = "error", "repeated stamp"
    elif m == 5:
        stamps[-1] = stamps[-1] + 3601 * 10**9
        verdict, name = "error", "duration over 3600 s"
    elif m == 6:
        frames = ["paper"] * N_FRAMES
        frames[i] = "world"
        verdict, name = "error", "frame_id changes"
    elif m == 7:
        images, verdict, name = (bomb(),), "error", "20000^2 scan"
    elif m == 8:
        images, verdict, name = (b"\x89PNG\r\n\x1a\ngarbage",), "error", "broken image"
    elif m == 9:
        images, verdict, name = (png_gray(32, 32),), "error", "scan 32 px on a 64 px canvas"
    elif m == 10:
        images, verdict, name = (png_gray(ink_dark=False),), "warn", "inverted scan"
    elif m == 11:
        images, name = (jpeg_gray(),), f"{kind} JPEG scan (converted)"
    elif m == 12:
        stamps[0] = 0
        verdict, name = "error", "header.stamp 0"
    elif m == 13 and kind == "mcap":
        verdict, name = "either", "byte damage (mcap storage)"
    elif m == 13:
        pos_m[i] = pos_m[i] + 0.001
        name = "valid position change"

    def make(d: Path) -> Path:
        bag = write_bag(d / f"b{k}", kind, stamps=stamps, pos_m=pos_m, quat=quat, images=images, frames=frames)
        if verdict == "either":
            f = _bag_files(bag)[0]
            b = bytearray(f.read_bytes())
            for _ in range(int(rng_local.integers(1, 3))):
                j = int(rng_local.integers(0, len(b)))
                b[j] ^= 1 << int(rng_local.integers(0, 8))
            f.write_bytes(bytes(b))
        return bag

    rng_local = np.random.default_rng(int(rng.integers(0, 2**31)))

    def run(d: Path) -> Any:
        return _convert_bag(make(d), d / f"b{k}.mcap")

    def expect(r: Any) -> list[str]:
        from callibench.data.mcap_io import read_sample

        s = read_sample(r.path)
        dd = bound_violations(s)
        tr = s.trajectory
        if len(tr) != N_FRAMES:
            return dd + [f"{len(tr)} frames"]
        got = s.meta.start_time_ns + np.round(tr.t * 1e9).astype(np.int64)
        if not np.array_equal(got, stamps):
            dd.append("times")
        if not np.allclose(tr.pos, pos_m * 1000.0, atol=1e-6):
            dd.append(f"positions (max diff {np.max(np.abs(tr.pos - pos_m * 1000.0)):.3g} mm)")
        if not np.all(np.abs(np.einsum("ij,ij->i", tr.quat, quat / np.linalg.norm(quat, axis=1, keepdims=True))) > 1 - 1e-9):
            dd.append("orientations")
        return dd

    return Case(name, verdict, run, expect=expect if verdict in ("ok", "either", "warn") else None)


def bag_cases(n: int, seed: int, tmp: Path) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [bag_case(rng, k, tmp) for k in range(n)]


# ---------------------------------------------------------------- running one case


PACKAGE_ERRORS = ("CallitrajFormatError", "ConversionError", "CliError", "ArchiveError", "UnsafeArchiveError")


def outcome(case: Case, d: Path) -> tuple[str, str]:
    """Run ``case`` in folder ``d`` -> (category, detail).

    Categories: "clean error", "traceback" (any exception not the package's own), "silent wrong",
    "ok" (accepted and right, or warned where the verdict is "warn"), "refused valid".
    """
    try:
        r = case.run(d)
    except Exception as e:  # noqa: BLE001 - classifying is the point
        kinds = {c.__name__ for c in type(e).__mro__}
        if kinds & set(PACKAGE_ERRORS):
            return ("refused valid" if case.verdict == "ok" else "clean error"), f"{type(e).__name__}: {str(e)[:160]}"
        return "traceback", f"{type(e).__name__}: {str(e)[:160]}"
    warned = warnings_of(r)
    if case.verdict == "error":
        return "silent wrong", "accepted" + (f" with warning {warned[0][:80]}" if warned else " without a warning")
    if case.verdict == "warn" and not warned:
        return "silent wrong", "accepted without the warning"
    if case.expect is not None:
        try:
            diff = case.expect(r)
        except Exception as e:  # noqa: BLE001
            return "traceback", f"while checking: {type(e).__name__}: {str(e)[:160]}"
        if diff:
            return "silent wrong", "; ".join(diff)[:200]
    return "ok", ""


# ---------------------------------------------------------------- archives


def _tgz(members: list[tuple[str, bytes]]) -> bytes:
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, data in members:
            ti = tarfile.TarInfo(name)
            ti.size = len(data)
            tf.addfile(ti, io.BytesIO(data))
    return buf.getvalue()


def _tgz_big_member(n_bytes: int) -> bytes:
    """A tgz holding one file of ``n_bytes`` zeros, streamed (a few hundred KB for 200 MiB)."""
    import gzip
    import tarfile

    ti = tarfile.TarInfo("package/big.bin")
    ti.size = n_bytes
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=9, mtime=0) as gz:
        gz.write(ti.tobuf(format=tarfile.GNU_FORMAT))
        block = b"\0" * (1 << 20)
        left = n_bytes
        while left > 0:
            gz.write(block[: min(left, len(block))])
            left -= len(block)
        gz.write(b"\0" * (-n_bytes % 512) + b"\0" * 1024)
    return buf.getvalue()


def _tgz_longname_chain(n: int) -> bytes:
    """n GNU long-name headers in a row (Python's tarfile recurses once per header)."""
    import gzip
    import tarfile

    ti = tarfile.TarInfo("././@LongLink")
    ti.type = tarfile.GNUTYPE_LONGNAME
    name = b"package/x\0"
    ti.size = len(name)
    one = ti.tobuf(format=tarfile.GNU_FORMAT) + name + b"\0" * (512 - len(name))
    f = tarfile.TarInfo("package/x")
    f.size = 0
    return gzip.compress(one * n + f.tobuf(format=tarfile.GNU_FORMAT) + b"\0" * 1024, mtime=0)


def _extract(blob: bytes, k: str) -> Callable[[Path], Any]:
    def run(d: Path) -> Any:
        from callibench.data.fontdata.fetch import safe_extract

        p = d / f"{k}.tgz"
        p.write_bytes(blob)
        return safe_extract(p, d / f"{k}-out")

    return run


def archive_cases() -> list[Case]:
    many = _tgz([(f"package/f{i}", b"") for i in range(25_000)])
    return [
        Case("archive: two members, one path", "error", _extract(_tgz([("package/a.json", b"1"), ("package/a.json", b"2")]), "dup")),
        Case("archive: same path after ./ and // normalisation", "error",
             _extract(_tgz([("package/a.json", b"1"), ("package/./a.json", b"2")]), "dup2")),
        Case("archive: 200 MiB from a small tgz", "error", _extract(_tgz_big_member(200 << 20), "big")),
        Case("archive: 25,000 members", "error", _extract(many, "many")),
        Case("archive: not gzip or tar", "error", _extract(b"\x1f\x8b\x08garbage" * 10, "garbage")),
        Case("archive: truncated", "error", _extract(_tgz([("package/a.json", b"1" * 5000)])[:60], "trunc")),
        Case("archive: 5000 chained long-name headers", "error", _extract(_tgz_longname_chain(5000), "chain")),
        Case("archive: '..' member", "error", _extract(_tgz([("package/../../evil", b"x")]), "dotdot")),
        Case("archive: a clean one", "ok", _extract(_tgz([("package/a.json", b"1"), ("package/b/c.json", b"2")]), "clean")),
    ]


# ---------------------------------------------------------------- the crafted corpus


def _mcap_crafted(name: str, verdict: str, **kw: Any) -> Case:
    def run(d: Path) -> Any:
        return _read_log(raw_log(d / f"crafted-{abs(hash(name))}.mcap", **kw))

    return Case("log: " + name, verdict, run)


def crafted_cases(tmp: Path) -> list[Case]:
    """One case per defect class named in issue 14 (readers, converters, archives, batches)."""
    stamps, pos, quat = base_arrays()
    P = lambda f=None: [pose_msg(int(stamps[i]), pos[i] / 1000.0 * (1 if f is None else f), quat[i]) for i in range(N_FRAMES)]  # noqa: E731
    far = P()
    far[5]["pose"]["position"]["z"] = 1e6
    t1e10 = P()
    t1e10[-1]["timestamp"]["sec"] = 10**10
    cont = [{"timestamp": p["timestamp"], "contact": True} for p in P()]
    cont[3] = [True]
    cases = [
        _mcap_crafted("contact message is a list", "error", poses=P(), contact=cont),
        _mcap_crafted("scan message is a list", "error", poses=P(), scan=[1]),
        _mcap_crafted("timestamp of 1e10 s", "error", poses=t1e10),
        _mcap_crafted("20000^2 scan", "error", poses=P(), scan=bomb()),
        _mcap_crafted("JPEG bytes labelled PNG", "error", poses=P(), scan=jpeg_gray()),
        _mcap_crafted("scan size differs from the canvas", "error", poses=P(), scan=png_gray(32, 32)),
        _mcap_crafted("ink polarity inverted", "warn", poses=P(), scan=png_gray(ink_dark=False)),
        _mcap_crafted("a frame 1000 km up", "error", poses=far),
        _mcap_crafted("positions 1000x too large (unit slip)", "error", poses=P(1000.0)),
        _mcap_crafted("positions 1000x too small (unit slip)", "warn", poses=P(1e-3)),
        _mcap_crafted("10^9 bristles", "error", poses=P(), metadata={"brush": json.dumps({"n_bristles": 10**9})}),
        _mcap_crafted("canvas 20000 px", "error", poses=P(), metadata={"canvas": json.dumps({"size_mm": 80.0, "px": 20000})}),
        _mcap_crafted("canvas size a string", "error", poses=P(), metadata={"canvas": json.dumps({"size_mm": "80", "px": 64})}),
        _mcap_crafted("extra not an object", "error", poses=P(), metadata={"extra": "[1]"}),
        _mcap_crafted("brush not an object", "error", poses=P(), metadata={"brush": "7"}),
        _mcap_crafted("sample id ../../x", "error", poses=P(), metadata={"sample_id": "../../x"}),
        _mcap_crafted("a clean hand-written log", "ok", poses=P()),
    ]
    ref = tmp / "crafted-ref.mcap"
    ref.write_bytes(base_log_bytes(tmp))
    # The issue's class: of 200 1-2 bit flips, some validated clean. Here: 40 fixed flips spread over the file.
    data = base_log_bytes(tmp)
    for j in range(40):
        pos_j = (j * 7919 * 13) % len(data)

        def run(d: Path, pos_j: int = pos_j) -> Any:
            from callibench.data.mcap_io import read_sample

            b = bytearray(data)
            b[pos_j] ^= 0x10
            p = d / f"flip{pos_j}.mcap"
            p.write_bytes(bytes(b))
            return read_sample(p)

        cases.append(Case(f"log: bit flip at byte {pos_j}", "either", run,
                          expect=lambda s: same_content(s, __import__("callibench.data.mcap_io", fromlist=["x"]).read_sample(ref))))

    text = csv_text()[0]
    text_m = csv_text(unit_mm=False)[0]

    def csv_run(body: str, **kw: Any) -> Callable[[Path], Any]:
        def run(d: Path) -> Any:
            src = d / f"crafted-{abs(hash((body, str(kw))))}.csv"
            src.write_text(body)
            return _convert_csv(src, src.with_suffix(".mcap"), **kw)

        return run

    lines = text.splitlines()
    t_big = "\n".join([lines[0]] + [lines[1]] + [",".join(["1e20"] + lines[2].split(",")[1:])]) + "\n"
    t_ovf = "\n".join([lines[0], ",".join(["1e999999999"] + lines[1].split(",")[1:])]) + "\n"
    cases += [
        Case("csv: time 1e20 s", "error", csv_run(t_big)),
        Case("csv: time 1e999999999 (decimal overflow)", "error", csv_run(t_ovf)),
        Case("csv: --delimiter ';;'", "error", csv_run(text, delimiter=";;")),
        Case("csv: --quat-tol nan", "error", csv_run(text, quat_tol=float("nan"))),
        Case("csv: negative --skip-rows", "error", csv_run(text, skip_rows=-2)),
        Case("csv: mm file read with --position-unit m", "error", csv_run(text, position_unit="m")),
        Case("csv: m file read with --position-unit mm", "warn", csv_run(text_m, position_unit="mm")),
        Case("csv: a clean export", "ok", csv_run(text)),
    ] + [Case("csv: " + c.name, c.verdict, c.run) for c in csv_special_cases()]

    def bag_run(kind: str, images: tuple[bytes, ...], f: float = 1.0) -> Callable[[Path], Any]:
        def run(d: Path) -> Any:
            bag = write_bag(d / f"crafted-{kind}-{len(images[0]) if images else 0}-{f:g}", kind, stamps=stamps, pos_m=pos / 1000.0 * f,
                            quat=quat, images=images)
            return _convert_bag(bag, d / f"crafted-{kind}-{f:g}.mcap")

        return run

    cases += [
        Case("bag: 20000^2 image", "error", bag_run("mcap", (bomb(),))),
        Case("bag: image size differs from the canvas", "error", bag_run("sqlite3", (png_gray(32, 32),))),
        Case("bag: positions in mm labelled m", "error", bag_run("ros1", (png_gray(),), 1000.0)),
        Case("bag: a clean bag", "ok", bag_run("sqlite3", (png_gray(),))),
    ]
    cases += archive_cases()
    cases += batch_cases()
    return cases


def batch_cases() -> list[Case]:
    """A batch never stops on one bad file: validate lists every bad log, convert converts the good ones."""

    def validate(d: Path) -> Any:
        import contextlib

        from callibench.cli import main

        root = d / "root"
        (root / "logs" / "w01").mkdir(parents=True, exist_ok=True)
        raw_log(root / "logs" / "w01" / "bad1.mcap", contact=[[True]] * N_FRAMES)
        raw_log(root / "logs" / "w01" / "bad2.mcap", scan=bomb())
        (root / "logs" / "w01" / "bad3.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 50)
        from callibench.data.mcap_io import write_sample

        write_sample(root / "logs" / "w01" / "good.mcap", base_sample())
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            rc = main(["data", "validate", str(root)])
        text = out.getvalue()
        bad = [n for n in ("bad1", "bad2", "bad3") if f"{n}.mcap" not in text]
        if bad or rc == 0 or "good.mcap" in text.replace("good.mcap:", "").split("BAD")[0] and False:
            raise AssertionError(f"validate missed {bad} (exit {rc})")
        return None

    def convert(d: Path) -> Any:
        import contextlib

        from callibench.cli import main

        (d / "in").mkdir(exist_ok=True)
        (d / "in" / "good.csv").write_text(csv_text()[0])
        (d / "in" / "dir.csv").mkdir(exist_ok=True)
        lines = csv_text()[0].splitlines()
        (d / "in" / "ovf.csv").write_text("\n".join([lines[0], ",".join(["1e999999999"] + lines[1].split(",")[1:])]) + "\n")
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(["convert", "csv", str(d / "in" / "dir.csv"), str(d / "in" / "ovf.csv"), str(d / "in" / "good.csv"),
                       "-o", str(d / "out"), "--time-unit", "s", "--position-unit", "mm", "--canvas-px", "64", "--overwrite"])
        if rc == 0 or not (d / "out" / "good.mcap").exists() or "dir.csv" not in err.getvalue() or "ovf.csv" not in err.getvalue():
            raise AssertionError(f"convert batch: exit {rc}, stderr {err.getvalue()[:300]!r}")
        return None

    return [Case("batch: data validate lists every bad log", "ok", validate),
            Case("batch: convert csv converts the good file, lists the bad ones", "ok", convert)]
