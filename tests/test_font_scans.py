"""The script sets as scans (callibench.data.fontdata.scans, --split regular) and their clean
renders (--split regular-clean)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from callibench.canvas import to_coverage
from callibench.data.fontdata.appearance import apply_appearance
from callibench.data.fontdata.scans import SCAN_SUBDIR, ensure_scan_set, scan_seed
from callibench.eval.splits import UnknownSplitError, load_split
from callibench.hashing import files_hash


def _clean(data: Path, sid: str) -> np.ndarray:
    return to_coverage(np.asarray(Image.open(data / "sets" / "regular" / f"{sid}.png").convert("L")))


def test_the_scan_split_is_each_clean_render_through_its_own_appearance_seed(make_script_set):
    data = make_script_set("regular", n=3)
    scan, clean = load_split("regular", data), load_split("regular-clean", data)
    assert scan.ids == clean.ids and len(scan) == 3
    assert scan.synthetic and scan.dataset == clean.dataset == "fonts" and scan.split == "regular"
    assert clean.split == "regular-clean" and not clean.synthetic  # fonts drew the clean renders
    d = data / "sets" / "regular"
    # the clean split's hash is the one the set always had (files of the set folder only)
    assert clean.content_hash == files_hash(d.glob("*.png"), d) != scan.content_hash
    for sid in scan.ids:
        want = apply_appearance(_clean(data, sid), scan_seed(sid))  # independent: the treatment itself
        s, c = scan.load(sid), clean.load(sid)
        assert np.abs(s.image - want).max() <= 1e-6  # stored losslessly as 8-bit (the treatment quantises)
        assert np.array_equal(c.image, _clean(data, sid))
        assert np.abs(s.image - c.image).mean() > 0.01  # a scan is not the clean render
        assert s.meta["scan"] == {"treatment": "appearance", "seed": scan_seed(sid)} and "scan" not in c.meta
    assert len({scan_seed(i) for i in scan.ids}) == 3 and scan_seed("regular-0000") == scan_seed("regular-0000")


def test_scans_follow_their_clean_render_and_only_it(make_script_set):
    data = make_script_set("regular", n=3)
    d = data / "sets" / "regular"
    sd = ensure_scan_set(d)
    before = {p.name: p.read_bytes() for p in sd.glob("*.png")}
    assert ensure_scan_set(d) == sd and {p.name: p.read_bytes() for p in sd.glob("*.png")} == before  # kept
    ids = sorted(p.stem for p in sd.glob("*.png"))
    img = np.asarray(Image.open(d / f"{ids[1]}.png").convert("L")).copy()
    img[100:140, 100:140] = 0  # a black square: the clean render changed
    Image.fromarray(img).save(d / f"{ids[1]}.png")
    after = {p.name: p.read_bytes() for p in ensure_scan_set(d).glob("*.png")}
    assert after[f"{ids[1]}.png"] != before[f"{ids[1]}.png"]
    assert all(after[f"{i}.png"] == before[f"{i}.png"] for i in (ids[0], ids[2]))  # seeded per image
    meta = json.loads((sd / "meta.json").read_text())
    assert meta["synthetic"] is True and meta["seeds"][ids[0]] == scan_seed(ids[0])
    assert not [p for p in d.iterdir() if p.name.startswith(f".{SCAN_SUBDIR}.")]  # no temporary folders left


def test_scans_are_the_same_bytes_in_another_process(make_script_set):
    data = make_script_set("regular", n=2)
    d = data / "sets" / "regular"
    here = {p.name: p.read_bytes() for p in ensure_scan_set(d).glob("*.png")}
    other = data.parent / "other"
    (other / "sets").mkdir(parents=True)
    import shutil

    shutil.copytree(d, other / "sets" / "regular", ignore=shutil.ignore_patterns(SCAN_SUBDIR))
    code = f"from callibench.data.fontdata.scans import ensure_scan_set; ensure_scan_set({str(other / 'sets' / 'regular')!r})"
    subprocess.run([sys.executable, "-c", code], check=True, env={"OMP_NUM_THREADS": "2", "PATH": "/usr/bin:/bin"})
    there = {p.name: p.read_bytes() for p in (other / "sets" / "regular" / SCAN_SUBDIR).glob("*.png")}
    assert there == here and len(here) == 2


@pytest.mark.parametrize("name, closest", [("regualr", "regular"), ("regular_clean", "regular-clean"),
                                           ("cursive-clen", "cursive-clean")])
def test_an_unknown_split_name_says_which_one_was_meant(demo_root, name, closest):
    with pytest.raises(UnknownSplitError) as e:
        load_split(name, demo_root)
    msg = str(e.value)
    assert "did you mean" in msg and repr(closest) in msg.split("did you mean")[1].split("?")[0], msg
    assert "regular-clean" in msg and "collected" in msg
