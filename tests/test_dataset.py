"""Dataset root: index, calligrapher-disjoint splits, views, validation, the CLI."""

import json

import numpy as np
import pandas as pd
import pytest

from callibench.cli import main
from callibench.data.dataset import CalliTrajDataset, TorchTrajectoryDataset, make_splits, validate_root
from callibench.data.demo import DEMO_CHARACTERS, DEMO_WRITERS, write_demo_root


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    return write_demo_root(tmp_path_factory.mktemp("demo"))


def _index(n_writers, per_writer):
    rows = [{"sample_id": f"w{w}-{i}", "calligrapher": f"w{w}", "character": str(i)} for w in range(n_writers) for i in range(per_writer)]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("n_writers, per_writer", [(12, 83), (13, 80), (4, 10), (30, 7)])
def test_splits_are_calligrapher_disjoint_and_sized(n_writers, per_writer):
    idx = _index(n_writers, per_writer)
    s = make_splits(idx, seed=3)
    writer = dict(zip(idx.sample_id, idx.calligrapher))
    owners = {}
    for name, ids in s["splits"].items():
        for sid in ids:
            assert owners.setdefault(writer[sid], name) == name
    n = len(idx)
    assert len(s["splits"]["collected"]) == min(100, round(0.1 * n))
    used = sum(len(v) for v in s["splits"].values()) + len(s["unused"])
    assert used == n
    assert all(writer[u] in s["calligraphers"]["collected"] for u in s["unused"])
    assert len(s["splits"]["train"]) > 0
    assert make_splits(idx, seed=3) == s and make_splits(idx, seed=4) != s


def test_dataset_views_and_torch_adapter(demo_root):
    ds = CalliTrajDataset(demo_root, "all")
    assert len(ds) == len(DEMO_WRITERS) * len(DEMO_CHARACTERS)
    chars = ds.characters()
    assert set(chars) == set(DEMO_CHARACTERS) and all(len(v) == 3 for v in chars.values())
    strokes = list(ds.strokes())
    assert len(strokes) == 3 * sum(len(s) for s in DEMO_CHARACTERS.values())
    for sv in strokes:
        assert np.all(sv.trajectory.pos[:, 2] < 0.2)
    coll = CalliTrajDataset(demo_root, "collected")
    assert len(coll) == 5 and all(s.meta.synthetic for s in coll)
    item = TorchTrajectoryDataset(coll, n_frames=64)[0]
    assert tuple(item["pos"].shape) == (64, 3) and tuple(item["image"].shape) == (256, 256)
    with pytest.raises(ValueError, match="no split 'bogus'"):
        CalliTrajDataset(demo_root, "bogus")


def test_validate_reports_every_bad_file(demo_root, tmp_path):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(demo_root, root)
    assert validate_root(root) == []
    logs = sorted((root / "logs").glob("*/*.mcap"))
    logs[0].write_bytes(logs[0].read_bytes()[:500])
    logs[3].write_bytes(b"junk")
    problems = validate_root(root)
    bad = {p for p, _ in problems}
    assert str(logs[0]) in bad and str(logs[3]) in bad
    assert main(["data", "validate", str(root)]) == 1
    root2 = tmp_path / "root2"
    shutil.copytree(demo_root, root2)
    s = json.loads((root2 / "splits.json").read_text())
    s["splits"]["train"].append(s["splits"]["test"][0])
    (root2 / "splits.json").write_text(json.dumps(s))
    assert any("calligrapher-disjoint" in w for _, w in validate_root(root2))


def test_cli_info_and_version(demo_root, capsys):
    assert main(["data", "info", str(demo_root)]) == 0
    out = capsys.readouterr().out
    assert "SYNTHETIC" in out and "split collected: 5 samples" in out
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert main(["data", "info", str(demo_root / "nope.mcap")]) == 2
