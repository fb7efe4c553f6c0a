"""LeRobot (v3.0 layout) and Hugging Face exports: layout, round trips, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from callibench.cli import main  # noqa: E402
from callibench.data.dataset import CalliTrajDataset, load_splits  # noqa: E402
from callibench.data.demo import write_demo_root  # noqa: E402
from callibench.data.export import ExportError  # noqa: E402
from callibench.data.export.lerobot import export_lerobot, import_lerobot  # noqa: E402


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    return write_demo_root(tmp_path_factory.mktemp("demo") / "root")


@pytest.fixture(scope="module")
def lerobot_dir(demo_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("lr") / "lerobot"
    export_lerobot(demo_root, out)
    return out


def test_lerobot_layout(demo_root, lerobot_dir):
    info = json.loads((lerobot_dir / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    for key in ("robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size", "fps", "splits",
                "data_path", "video_path", "features", "data_files_size_in_mb"):
        assert key in info, key
    ds = CalliTrajDataset(demo_root, split=None)
    assert info["total_episodes"] == len(ds)
    # Splits are contiguous episode ranges that tile 0..N and match the root's splits.
    splits = load_splits(demo_root)["splits"]
    ranges = sorted(tuple(map(int, v.split(":"))) for v in info["splits"].values())
    assert ranges[0][0] == 0 and ranges[-1][1] == len(ds)
    assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
    for name, rng in info["splits"].items():
        a, b = map(int, rng.split(":"))
        if name in splits:
            assert b - a == len(set(splits[name]))
    feats = info["features"]
    assert feats["observation.state"]["shape"] == [7] and feats["action"]["shape"] == [7]
    assert feats["observation.images.scan"]["dtype"] == "image"
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert k in feats
    data_file = lerobot_dir / info["data_path"].format(chunk_index=0, file_index=0)
    t = pq.read_table(data_file)
    assert set(feats) == set(t.column_names)
    assert t.num_rows == info["total_frames"]
    assert np.array_equal(t.column("index").to_numpy(), np.arange(t.num_rows))
    eps = pq.read_table(lerobot_dir / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert sum(e["length"] for e in eps) == info["total_frames"]
    for e in eps:
        assert e["dataset_to_index"] - e["dataset_from_index"] == e["length"]
        assert {"tasks", "data/chunk_index", "data/file_index"} <= set(e)
    tasks = pq.read_table(lerobot_dir / "meta" / "tasks.parquet").to_pandas()
    assert tasks.index.name == "task" and len(tasks) == info["total_tasks"]
    stats = json.loads((lerobot_dir / "meta" / "stats.json").read_text())
    assert set(stats["observation.state"]) == {"min", "max", "mean", "std", "count"}


def test_lerobot_frames_match_logs(demo_root, lerobot_dir):
    info = json.loads((lerobot_dir / "meta" / "info.json").read_text())
    t = pq.read_table(lerobot_dir / info["data_path"].format(chunk_index=0, file_index=0))
    eps = pq.read_table(lerobot_dir / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    e = eps[0]
    part = t.slice(e["dataset_from_index"], e["length"])
    state = np.asarray(part.column("observation.state").to_pylist())
    action = np.asarray(part.column("action").to_pylist())
    s = CalliTrajDataset(demo_root, split=None).by_id(e["callitraj/sample_id"])
    np.testing.assert_allclose(state[:, :3], s.trajectory.pos / 1000.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(action[:-1], state[1:])  # action = next pose
    np.testing.assert_array_equal(action[-1], state[-1])
    ts = part.column("timestamp").to_numpy()
    np.testing.assert_allclose(np.diff(ts), 1.0 / info["fps"], atol=1e-4)  # LeRobot's timestamp tolerance
    assert part.column("observation.images.scan")[0].as_py()["bytes"] == s.scan_png


def test_lerobot_parquet_reads_with_datasets(lerobot_dir):
    datasets = pytest.importorskip("datasets")
    info = json.loads((lerobot_dir / "meta" / "info.json").read_text())
    f = str(lerobot_dir / info["data_path"].format(chunk_index=0, file_index=0))
    d = datasets.load_dataset("parquet", data_files=f, split="train")
    assert isinstance(d.features["observation.images.scan"], datasets.Image)
    img = d[0]["observation.images.scan"]
    assert img.size == tuple(info["features"]["observation.images.scan"]["shape"][1::-1])


def test_lerobot_round_trip(demo_root, lerobot_dir, tmp_path):
    back = tmp_path / "back"
    n = import_lerobot(lerobot_dir, back)
    a, b = CalliTrajDataset(demo_root, split=None), CalliTrajDataset(back, split=None)
    assert n == len(a) == len(b)
    for s in a:
        r = b.by_id(s.meta.sample_id)
        assert np.max(np.abs(r.trajectory.pos - s.trajectory.pos)) / 1000.0 < 1e-9  # metres
        np.testing.assert_allclose(r.trajectory.quat, s.trajectory.quat, rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.trajectory.t, s.trajectory.t, rtol=0, atol=1e-9)
        assert (r.trajectory.contact is None) == (s.trajectory.contact is None)
        if s.trajectory.contact is not None:
            np.testing.assert_array_equal(r.trajectory.contact, s.trajectory.contact)
        assert r.scan_png == s.scan_png
        assert r.meta.to_record() == s.meta.to_record()
    assert (back / "splits.json").read_bytes() == (demo_root / "splits.json").read_bytes()


def test_hf_round_trip(demo_root, tmp_path):
    datasets = pytest.importorskip("datasets")
    from callibench.data.export.hf import export_hf

    out = tmp_path / "hf"
    counts = export_hf(demo_root, out)
    dd = datasets.load_from_disk(str(out))
    assert {k: len(v) for k, v in dd.items()} == counts
    src = CalliTrajDataset(demo_root, split=None)
    assert sum(counts.values()) == len(src)
    row = dd["collected"][0]
    s = src.by_id(row["sample_id"])
    np.testing.assert_array_equal(np.asarray(row["pos"]), s.trajectory.pos)
    np.testing.assert_array_equal(np.asarray(row["quat"]), s.trajectory.quat)
    np.testing.assert_array_equal(np.asarray(row["t"]), s.trajectory.t)
    assert row["synthetic"] == s.meta.synthetic
    img = np.asarray(row["scan"], dtype=np.float32)
    assert img.shape == s.image.shape
    splits = load_splits(demo_root)["splits"]
    assert set(dd["collected"]["sample_id"]) == set(splits["collected"])


def test_refuses_non_empty_out(demo_root, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not empty.*--overwrite"):
        export_lerobot(demo_root, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert main(["export", "lerobot", str(demo_root), str(out)]) == 2
    export_lerobot(demo_root, out, overwrite=True)
    assert (out / "meta" / "info.json").is_file() and not (out / "keep.txt").exists()


def test_bad_log_names_file_and_writes_nothing(demo_root, tmp_path, capsys):
    import shutil

    root = tmp_path / "root"
    shutil.copytree(demo_root, root)
    bad = sorted((root / "logs").rglob("*.mcap"))[3]
    bad.write_bytes(bad.read_bytes()[:200])  # truncated log
    out = tmp_path / "out"
    assert main(["export", "lerobot", str(root), str(out)]) == 2
    err = capsys.readouterr().err
    assert bad.name in err and "nothing was exported" in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no staging left


def test_non_uniform_rate_needs_fps(tmp_path):
    from callibench.data.dataset import write_dataset_tables
    from callibench.data.mcap_io import Sample, SampleMeta, write_sample
    from callibench.trajectory import Trajectory

    root = tmp_path / "root"
    t = np.array([0.0, 0.01, 0.02, 0.035, 0.045])
    tr = Trajectory(t=t, pos=np.c_[t * 100, t * 0, -0.5 + t * 0], quat=np.tile([0, 0, 0, 1.0], (5, 1)))
    write_sample(root / "logs" / "w1" / "s1.mcap", Sample(tr, SampleMeta(sample_id="s1", calligrapher="w1", synthetic=True)))
    write_dataset_tables(root)
    with pytest.raises(ExportError, match="--fps"):
        export_lerobot(root, tmp_path / "a")
    info = export_lerobot(root, tmp_path / "b", fps=100.0)
    assert info["fps"] == 100.0 and info["total_frames"] == 5
