"""Character data: fetch/cache safety, stroke data mapping, medians, detector, fitting, sets."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from callibench.canvas import DEFAULT_CANVAS
from callibench.data.fontdata import fetch
from callibench.data.fontdata.fetch import FetchError, PackagePin, UnsafeArchiveError, sha512_integrity

N_SET = 12  # small sets keep the suite fast; the CLI default of 200 is exercised by `data prepare`


@pytest.fixture(scope="session")
def data(tmp_path_factory) -> Path:
    """A data directory with every pinned package fetched by `npm pack` and small script sets."""
    from callibench.data.fontdata import build_default_sets, prepare_packages

    root = tmp_path_factory.mktemp("callibench-data")
    prepare_packages(root, progress=False)
    build_default_sets(n=N_SET, data=root, progress=False)
    return root


# --- fetch, integrity, safe extraction -------------------------------------------------------


def _tarball(path: Path, members: list[tuple[str, bytes | None, str]]) -> Path:
    """Write a .tgz with members (name, data, kind) where kind is 'file', 'symlink' or 'hardlink'."""
    with tarfile.open(path, "w:gz") as tf:
        for name, payload, kind in members:
            ti = tarfile.TarInfo(name)
            if kind == "file":
                ti.size = len(payload or b"")
                tf.addfile(ti, io.BytesIO(payload or b""))
            else:
                ti.type = tarfile.SYMTYPE if kind == "symlink" else tarfile.LNKTYPE
                ti.linkname = "/etc/passwd"
                tf.addfile(ti)
    return path


@pytest.mark.parametrize(
    "members",
    [
        [("package/ok.txt", b"ok", "file"), ("package/../../escaped.txt", b"x", "file")],
        [("/tmp/absolute.txt", b"x", "file")],
        [("package/link", None, "symlink")],
        [("package/hard", None, "hardlink")],
    ],
    ids=["dotdot", "absolute", "symlink", "hardlink"],
)
def test_safe_extract_rejects_malicious_members(tmp_path: Path, members) -> None:
    tgz = _tarball(tmp_path / "evil.tgz", members)
    dest = tmp_path / "cache" / "pkg"
    with pytest.raises(UnsafeArchiveError):
        fetch.safe_extract(tgz, dest)
    # Nothing was written anywhere: validation happens before the first write.
    assert not (tmp_path / "escaped.txt").exists() and not (tmp_path / "cache" / "escaped.txt").exists()
    assert not any(dest.rglob("*"))


def _pin_for(tgz: Path) -> PackagePin:
    return PackagePin("callibench-test-pkg", "1.0.0", sha512_integrity(tgz), "MIT")


def test_checksum_mismatch_is_refetched(tmp_path: Path) -> None:
    src = tmp_path / "from"
    src.mkdir()
    tgz = _tarball(src / "callibench-test-pkg-1.0.0.tgz", [("package/a.json", b'{"a": 1}', "file")])
    pin = _pin_for(tgz)
    data = tmp_path / "data"
    pkg, did = fetch.ensure_package(pin, data, from_dir=src)
    assert did and json.loads((pkg / "a.json").read_text()) == {"a": 1}
    assert fetch.ensure_package(pin, data, from_dir=src) == (pkg, False)  # re-running does nothing

    (pkg / "a.json").write_text('{"a": 2}')  # damaged extracted file, same length
    _, did = fetch.ensure_package(pin, data, from_dir=src)
    assert did and json.loads((pkg / "a.json").read_text()) == {"a": 1}

    cached = data / "tarballs" / pin.tarball_name
    cached.write_bytes(b"corrupt")  # damaged tarball: fetched again from --from
    (pkg / "a.json").unlink()
    _, did = fetch.ensure_package(pin, data, from_dir=src)
    assert did and sha512_integrity(cached) == pin.integrity and (pkg / "a.json").is_file()


def test_wrong_tarball_and_missing_npm_name_the_package(tmp_path: Path, monkeypatch) -> None:
    src = tmp_path / "from"
    src.mkdir()
    tgz = _tarball(src / "callibench-test-pkg-1.0.0.tgz", [("package/a.json", b"{}", "file")])
    bad = PackagePin("callibench-test-pkg", "1.0.0", "sha512-" + "A" * 86 + "==", "MIT")
    with pytest.raises(FetchError, match="integrity mismatch for callibench-test-pkg@1.0.0"):
        fetch.ensure_package(bad, tmp_path / "data", from_dir=src)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(FetchError, match=r"callibench-test-pkg@1\.0\.0.*npm.*--from DIR"):
        fetch.ensure_package(_pin_for(tgz), tmp_path / "data2")


def test_prepare_is_idempotent(data: Path) -> None:
    from callibench.data.fontdata import build_default_sets, prepare_packages

    assert not any(prepare_packages(data, progress=False).values())
    assert not any(m["rebuilt"] for m in build_default_sets(n=N_SET, data=data, progress=False).values())


def test_data_dir_env(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("CALLIBENCH_DATA", str(tmp_path / "d"))
    assert fetch.data_dir() == tmp_path / "d"
    monkeypatch.delenv("CALLIBENCH_DATA")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "c"))
    assert fetch.data_dir() == tmp_path / "c" / "callibench"


# --- stroke data --------------------------------------------------------------------------------


def test_box_mapping_corners_and_hand_checked_characters(data: Path) -> None:
    from callibench.data.fontdata import load_character
    from callibench.data.fontdata.raster import box_to_mm, parse_svg_path

    c = DEFAULT_CANVAS
    np.testing.assert_allclose(box_to_mm(np.array([[0, -124], [1024, 900], [512, 388]]), c),
                               [[0, 0], [80, 80], [40, 40]])
    # Path parsing by hand: a unit square with a quadratic edge keeps its corners.
    sq = parse_svg_path("M 0 0 L 10 0 Q 12 5 10 10 L 0 10 Z")[0]
    assert sq[0].tolist() == [0, 0] and [10, 10] in sq.tolist() and sq[:, 0].max() < 11.01

    one = load_character("一", data=data)  # 一: one horizontal stroke across the middle
    assert one.masks.shape == (1, 256, 256) and one.masks.dtype == np.float32
    # Its first median point is (121, 393) in the box: x = 121 * 80/1024, y = (393 + 124) * 80/1024.
    np.testing.assert_allclose(one.centerline.strokes[0][0], [9.453, 40.391], atol=1e-3)
    ys, xs = np.nonzero(one.masks[0] >= 0.5)
    y_mm = 80 - (ys + 0.5) * 80 / 256
    x_mm = (xs + 0.5) * 80 / 256
    # Outline x runs 105..944, y 334..478 (box) -> 8.2..73.8 mm and 35.8..47.0 mm.
    assert abs(x_mm.min() - 8.2) < 0.6 and abs(x_mm.max() - 73.8) < 0.6
    assert abs(y_mm.min() - 35.8) < 0.6 and abs(y_mm.max() - 47.0) < 0.6
    # Width at the middle: edges at y = 382 and 437 near x = 512 -> 55 units = 4.3 mm.
    s, w = one.centerline.strokes[0], one.centerline.widths[0]
    assert abs(w[np.argmin(np.abs(s[:, 0] - 40.0))] - 4.3) < 0.6

    ten = load_character("十", data=data)  # 十: horizontal first, then the vertical near x = 40 mm
    h, v = ten.centerline.strokes
    assert np.ptp(h[:, 0]) > 4 * np.ptp(h[:, 1]) and np.ptp(v[:, 1]) > 4 * np.ptp(v[:, 0])
    assert abs(np.median(v[:, 0]) - 40.0) < 3.0 and list(ten.order) == [0, 1]


def test_medians_lie_inside_their_own_masks(data: Path) -> None:
    from callibench.data.fontdata import load_character, median_inside_fraction

    for ch in "永和风国龍書我的":
        fc = load_character(ch, data=data)
        inside = median_inside_fraction(fc)
        assert inside.min() >= 0.95, (ch, inside)
        assert all(np.all(w >= 0) for w in fc.centerline.widths)
        assert len(fc.masks) == len(fc.centerline) == len(fc.order)


def test_mapping_matches_arphic_kaiti(data: Path) -> None:
    from callibench.data.fontdata.glyphs import FontSource
    from callibench.data.fontdata.mapcheck import check_characters, find_gkai, render_em_glyph
    from callibench.data.fontdata import load_character

    path = find_gkai()
    if path is None:
        pytest.skip("fonts-arphic-gkai00mp not installed (apt-get install -y fonts-arphic-gkai00mp)")
    font = FontSource.from_path(path)
    rows = check_characters(list("永和风国我的书"), font, data=data)
    assert len(rows) == 7
    assert np.mean([r["iou"] for r in rows]) >= 0.9
    assert min(r["median_inside"] for r in rows) >= 0.95
    # A wrong mapping (baseline at the bottom edge, i.e. descent ignored) must fail the check.
    from callibench.data.fontdata.raster import em_box_to_mm, fill_contours_mm

    wrong = fill_contours_mm([em_box_to_mm(c, DEFAULT_CANVAS, units_per_em=1024, descent=0) for c in font.contours("国")],
                             DEFAULT_CANVAS) >= 0.5
    ink = load_character("国", data=data).ink >= 0.5
    assert (ink & wrong).sum() / (ink | wrong).sum() < 0.7
    assert render_em_glyph(font, "国").shape == (256, 256)


# --- detector, fitting ---------------------------------------------------------------------------


def _fonts(data: Path):
    from callibench.data.fontdata.glyphs import FontSource
    from callibench.data.fontdata.sets import DEFAULT_SCRIPTS

    return [FontSource.from_fontsource(fetch.package_dir(s.pin, data))
            for srcs in DEFAULT_SCRIPTS.values() for s in srcs if s.kind == "fontsource"]


def test_blank_and_tofu_glyphs_are_detected(data: Path) -> None:
    from callibench.data.fontdata.glyphs import check_glyph, render_glyph, render_notdef

    c = DEFAULT_CANVAS
    assert check_glyph(c.blank()).status == "blank"
    assert check_glyph(None, in_cmap=False).status == "missing"
    frame = c.blank()
    frame[40:216, 60:196] = 1.0
    frame[60:196, 80:176] = 0.0
    assert check_glyph(frame).status == "tofu"  # a hollow box
    crossed = frame.copy()
    idx = np.arange(60, 196)
    crossed[idx, (80 + (idx - 60) * 96 // 136)] = 1.0
    assert check_glyph(crossed).status == "tofu"  # a box with a diagonal mark
    solid = c.blank()
    solid[30:220, 50:200] = 1.0
    assert check_glyph(solid).status == "tofu"
    fonts = _fonts(data)
    ma = next(f for f in fonts if f.name == "Ma Shan Zheng")
    notdef = render_notdef(ma)
    assert notdef.sum() > 1000  # Ma Shan Zheng draws its .notdef as a brushed box
    assert check_glyph(notdef, notdef).status == "tofu"
    assert check_glyph(notdef).status in ("ok", "tofu")  # slanted box: only the .notdef match is sure
    for f in fonts:
        nd = render_notdef(f)
        assert f.has("口") and not f.has("\U0010fffd")
        for ch in "口日回田永":
            st = check_glyph(render_glyph(f, ch), nd)
            assert st.ok, (f.name, ch, st)


def test_fitting_rule_bbox_85_percent_centred(data: Path) -> None:
    from callibench.data.fontdata import FILL, fit_image, ink_bbox_px, load_script_set

    rng = np.random.default_rng(3)
    src = np.zeros((300, 500), np.float32)
    src[120:170, 60:420] = 1.0  # a wide user "scan" off-centre
    src[100:190, 200:230] = rng.uniform(0.6, 1.0, size=(90, 30))
    target = FILL * DEFAULT_CANVAS.px
    for image in [fit_image(src)] + [im for s in ("Regular", "Running", "Cursive", "Clerical")
                                       for _, _, im in load_script_set(s, data)[:4]]:
        lo, hi = ink_bbox_px(image)
        side = hi - lo
        assert abs(side.max() - target) <= 1.0, side
        np.testing.assert_allclose((lo + hi) / 2, [128, 128], atol=1.0)


# --- sets, CLI ------------------------------------------------------------------------------------


def test_script_sets_are_full_indexed_and_clean(data: Path) -> None:
    from callibench.data.fontdata import check_glyph, load_index, load_script_set, test_characters

    idx = load_index(None, data)
    assert {"id", "char", "script", "font", "licence", "synthetic", "size_px", "size_mm"} <= set(idx.columns)
    for script in ("Regular", "Running", "Cursive", "Clerical"):
        items = load_script_set(script, data)
        assert len(items) == N_SET and len({ch for _, ch, _ in items}) == N_SET
        for _, _, im in items:
            assert im.shape == (256, 256) and im.dtype == np.float32 and check_glyph(im).ok
        meta = json.loads((data / "sets" / script.lower() / "meta.json").read_text("utf-8"))
        assert all(set(v) == {"missing", "blank", "tofu"} for v in meta["skipped"].values())
    sub = idx[idx.script == "Running"]
    assert sorted(sub.font.value_counts().tolist()) == [N_SET // 2, N_SET // 2]
    assert idx[idx.script == "Clerical"].synthetic.all() and not idx[idx.script != "Clerical"].synthetic.any()
    assert set(idx[idx.script == "Regular"].licence) == {"OFL-1.1"}
    assert test_characters(data) == set(idx.char)


def test_user_font_set_skips_and_counts_missing_glyphs(data: Path) -> None:
    from callibench.data.fontdata import build_script_set, load_script_set
    from callibench.data.fontdata.sets import SetSource

    from callibench.data.fontdata.glyphs import FontSource
    from callibench.data.fontdata.sets import candidate_chars

    # One woff2 chunk is a font that lacks most characters: they must be skipped and counted.
    cands = set(candidate_chars(data))
    files = sorted((fetch.package_dir(fetch.LONG_CANG, data) / "files").glob("*-[0-9]*-400-normal.woff2"))
    cover = {f: len(cands & set(FontSource.from_path(f).index)) for f in files}
    chunk = max((f for f in files if cover[f] < len(cands) // 4), key=cover.get)
    meta = build_script_set("Chunk", [SetSource("file", 1.0, path=str(chunk), licence="OFL-1.1")], n=5,
                            data=data, progress=False)
    assert meta["n"] == 5 and len(load_script_set("Chunk", data)) == 5
    counts = next(iter(meta["skipped"].values()))
    assert counts["missing"] > 0


def test_cli_show_writes_a_figure(data: Path, tmp_path: Path) -> None:
    from callibench.cli import main

    out = tmp_path / "show.png"
    assert main(["data", "show", "永和", "--script", "Running", "--out", str(out), "--data", str(data)]) == 0
    assert out.stat().st_size > 10_000
    assert main(["data", "show", "\u0041", "--out", str(out), "--data", str(data)]) == 2  # not in stroke data


def test_cli_show_split_index(data: Path, tmp_path: Path, capsys) -> None:
    from callibench.cli import main
    from callibench.data.fontdata.sets import load_script_set

    out = tmp_path / "idx.png"
    assert main(["data", "show", "cursive", "1", "--out", str(out), "--data", str(data)]) == 0
    assert out.stat().st_size > 10_000
    n = len(load_script_set("Cursive", data))
    assert main(["data", "show", "cursive", str(n), "--out", str(tmp_path / "x.png"), "--data", str(data)]) == 2
    assert "out of range" in capsys.readouterr().err and not (tmp_path / "x.png").exists()


# --- SVG path parsing (fontTools.svgLib) --------------------------------------------------------


def test_svg_paths_flatten_to_the_golden_contours(data: Path) -> None:
    """Every 30th character of the stroke data flattens to exactly the golden contours (a digest of
    their float64 bits). History: the first digest was computed with the hand-written M/L/H/V/Q/C/Z
    parser that fontTools replaced, and held only on AVX-512 CPUs (numpy's ``**3`` is SVML there,
    libm elsewhere); the Bezier weights are now plain products, the same bits on every CPU, and
    this digest was computed with them (2026-12-25, on an AVX2 machine). That change moved no
    data byte: the four script sets' content hashes and the first 30 CalliTraj-synth v2 logs were
    identical before and after it."""
    import hashlib
    import json

    from callibench.data.fontdata.raster import parse_svg_path
    from callibench.data.fontdata.strokes import _stroke_root, stroke_data_chars

    chars = sorted(stroke_data_chars(data))[::30]
    root = _stroke_root(data)
    h = hashlib.sha256()
    for ch in chars:
        for d in json.loads((root / f"{ch}.json").read_text("utf-8"))["strokes"]:
            for c in parse_svg_path(d):
                h.update(np.ascontiguousarray(c, dtype="<f8").tobytes())
                h.update(b"|")
    assert (len(chars), h.hexdigest()[:16]) == (320, "068681b7d5afe908")


def test_svg_path_commands_by_hand() -> None:
    from callibench.data.fontdata.raster import parse_svg_path

    # Relative moves, h/v, and two subpaths: corners exactly where hand arithmetic puts them;
    # "z" away from the start draws the closing edge's end vertex (a fill is unchanged by it).
    a, b = parse_svg_path("m 1 1 h 4 v 3 h -4 z M 10 10 l 2 0 l 0 2 l -2 0 Z")
    assert a.tolist() == [[1, 1], [5, 1], [5, 4], [1, 4], [1, 1]]
    assert b.tolist() == [[10, 10], [12, 10], [12, 12], [10, 12], [10, 10]]
    # A quadratic's midpoint is (p0 + 2 c + p2) / 4; flattening keeps the end point exactly.
    (q,) = parse_svg_path("M 0 0 Q 5 10 10 0 L 10 -1 Z", tol=1e-3)
    assert [10, 0] in q.tolist()
    assert np.min(np.linalg.norm(q - [5.0, 5.0], axis=1)) < 0.05
    # Arcs and smooth curves, which the hand parser refused: a half disc of radius 5 keeps
    # every arc vertex at distance 5 from its centre (to the flattening tolerance).
    (arc,) = parse_svg_path("M 0 0 A 5 5 0 0 1 10 0 Z", tol=1e-3)
    r = np.linalg.norm(arc - [5.0, 0.0], axis=1)
    assert np.all(np.abs(r[1:] - 5.0) < 0.02) and np.abs(arc[:, 1]).max() > 4.9  # sweeps to one side
    (s,) = parse_svg_path("M 0 0 C 0 5 5 5 5 0 S 10 -5 10 0 L 10 -8 Z")
    assert [10, 0] in s.tolist() and s[:, 1].min() == -8
    with pytest.raises(ValueError, match="SVG path"):
        parse_svg_path("10 10 L 5 5")
