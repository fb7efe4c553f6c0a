"""CalliTraj roots <-> LeRobot datasets in the v3.0 layout.

Written by hand against the layout LeRobot documents (the ``lerobot`` package itself cannot
be installed beside this project's pins: its release 0.4.4 needs torch < 2.11, OpenCV < 4.13
and rerun-sdk < 0.27)::

    OUT/meta/info.json                               codebase_version v3.0, fps, features, splits
    OUT/meta/stats.json                              min/max/mean/std/count per feature
    OUT/meta/tasks.parquet                           index "task" (str) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet     one row per episode (length, data file, ranges)
    OUT/data/chunk-000/file-000.parquet              one row per frame
    OUT/meta/callitraj/splits.json                   the source root's splits.json, verbatim

One episode per written character (log). Per frame:

- ``observation.state`` float64 (7,): brush tip position in metres (x, y, z; the paper
  frame, as in the MCAP logs) and orientation quaternion (qx, qy, qz, qw).
- ``action`` float64 (7,): the next frame's state (the last frame repeats its own).
- ``observation.contact`` int64 (1,): 1 / 0 brush on / off the paper, -1 where the log
  records no contact channel.
- ``observation.images.scan``: the character's scan (PNG bytes as stored in the log, the
  same image on every frame of the episode; parquet's dictionary encoding stores it once).
- ``callitraj.t`` float64 (1,): the log's own timestamp in s (exact; ``timestamp`` is LeRobot's
  float32 time from the episode start).
- ``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``: LeRobot's.

LeRobot needs one frame rate: by default every log must already share one uniform rate;
``fps=`` resamples every trajectory uniformly in time at that rate instead (then the way
back returns the resampled trajectories, not the originals).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...atomic import atomic_write_bytes, atomic_write_text
from ...trajectory import Trajectory
from ..dataset import INDEX_NAME, SPLITS_NAME, build_index, make_splits
from ..mcap_io import Sample, SampleMeta, decode_png, write_sample
from .staging import ExportError, collect_samples, staged_output

__all__ = ["CODEBASE_VERSION", "export_lerobot", "import_lerobot"]

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # LeRobot's default size bound per data file
RATE_TOL = 1e-4  # s: LeRobot's default tolerance between timestamps and 1/fps
STATE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw"]
MM_PER_M = 1000.0


def _task(meta: SampleMeta) -> str:
    what = f"the character {meta.character}" if meta.character else "a character"
    script = f" in {meta.script} script" if meta.script else ""
    return f"Write {what}{script} with a brush"


def _rate(samples: list[tuple[str, Sample]], fps: float | None) -> float:
    if fps is not None:
        if not (np.isfinite(fps) and fps > 0):
            raise ExportError(f"--fps must be a positive number of frames per second, got {fps}")
        return float(fps)
    rates = {}
    for _, s in samples:
        dt = np.diff(s.trajectory.t)
        if dt.size == 0:
            continue
        if dt.max() - dt.min() > RATE_TOL:
            raise ExportError(
                f"{s.path}: frame intervals vary from {dt.min():.6f} to {dt.max():.6f} s; LeRobot needs one uniform rate. "
                "Pass --fps HZ to resample every trajectory uniformly in time"
            )
        rates[s.path] = 1.0 / float(np.mean(dt))
    if not rates:
        raise ExportError("no log has two or more frames; nothing to export")
    vals = np.array(list(rates.values()))
    if vals.max() - vals.min() > 1e-3 * vals.max():
        fast = max(rates, key=rates.get)
        slow = min(rates, key=rates.get)
        raise ExportError(
            f"logs are written at different rates ({rates[slow]:.3f} Hz in {slow}, {rates[fast]:.3f} Hz in {fast}); "
            "LeRobot needs one. Pass --fps HZ to resample them all"
        )
    return float(np.round(np.median(vals), 6))


def _features(h: int, w: int) -> dict[str, Any]:
    pose = {"dtype": "float64", "shape": [7], "names": STATE_NAMES}
    one = lambda dt: {"dtype": dt, "shape": [1], "names": None}  # noqa: E731
    return {
        "observation.state": pose,
        "action": dict(pose),
        "observation.contact": one("int64"),
        "observation.images.scan": {"dtype": "image", "shape": [h, w, 1], "names": ["height", "width", "channels"]},
        "callitraj.t": one("float64"),
        "timestamp": one("float32"),
        "frame_index": one("int64"),
        "episode_index": one("int64"),
        "index": one("int64"),
        "task_index": one("int64"),
    }


def _stats(x: np.ndarray) -> dict[str, list]:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


def export_lerobot(root: str | os.PathLike, out: str | os.PathLike, *, fps: float | None = None,
                   overwrite: bool = False) -> dict[str, Any]:
    """Write the CalliTraj root ``root`` as a LeRobot v3.0 dataset folder ``out``.

    Every log is read first (a bad log stops the export before anything is written);
    ``out`` appears only when complete. Returns ``meta/info.json`` as a dict.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    samples, order = collect_samples(root)
    if not samples:
        raise ExportError(f"{root}: the index lists no logs; nothing to export")
    rate = _rate(samples, fps)
    shapes = {s.image.shape for _, s in samples if s.image is not None}
    if len(shapes) > 1:
        raise ExportError(f"{root}: scans of different sizes {sorted(shapes)}; LeRobot needs one image shape per feature")
    h, w = shapes.pop() if shapes else (samples[0][1].meta.canvas.px,) * 2
    tasks: dict[str, int] = {}
    frames: list[dict[str, Any]] = []
    episodes: list[dict[str, Any]] = []
    split_ranges: dict[str, list[int]] = {}
    index = 0
    for ep, (split, s) in enumerate(samples):
        tr = s.trajectory
        if fps is not None and len(tr) >= 2:
            # A strict grid (no extra last frame, unlike resample_time): LeRobot needs one rate.
            n_grid = int(np.floor(tr.duration * rate + 1e-9)) + 1
            tr = tr.at_times(tr.t[0] + np.arange(n_grid) / rate)
        task = _task(s.meta)
        ti = tasks.setdefault(task, len(tasks))
        state = np.concatenate([tr.pos / MM_PER_M, tr.quat], axis=1)
        action = np.concatenate([state[1:], state[-1:]], axis=0)
        n = len(tr)
        contact = np.full(n, -1, np.int64) if tr.contact is None else tr.contact.astype(np.int64)
        png = s.scan_png
        frames.append({
            "observation.state": state, "action": action, "observation.contact": contact[:, None],
            "observation.images.scan": [{"bytes": png, "path": None} if png is not None else None] * n,
            "callitraj.t": tr.t[:, None], "timestamp": (np.arange(n) / rate).astype(np.float32)[:, None],
            "frame_index": np.arange(n, dtype=np.int64), "episode_index": np.full(n, ep, np.int64),
            "index": np.arange(index, index + n, dtype=np.int64), "task_index": np.full(n, ti, np.int64),
        })
        meta = s.meta
        episodes.append({
            "episode_index": ep, "tasks": [task], "length": n,
            "dataset_from_index": index, "dataset_to_index": index + n,
            "callitraj/sample_id": meta.sample_id, "callitraj/split": split,
            "callitraj/metadata": json.dumps(meta.to_record(), sort_keys=True, ensure_ascii=False),
        })
        split_ranges.setdefault(split, [ep, ep + 1])[1] = ep + 1
        index += n

    # Data files: episodes packed into files of at most DATA_FILE_MB, CHUNKS_SIZE files a chunk.
    def frame_table(group: list[dict[str, Any]]) -> pa.Table:
        cols: dict[str, Any] = {}
        for key in ("observation.state", "action", "observation.contact", "callitraj.t"):
            arr = np.concatenate([g[key] for g in group])
            cols[key] = pa.FixedSizeListArray.from_arrays(pa.array(arr.ravel()), arr.shape[1])
        img_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        cols["observation.images.scan"] = pa.array([x for g in group for x in g["observation.images.scan"]], type=img_type)
        cols["timestamp"] = pa.array(np.concatenate([g["timestamp"][:, 0] for g in group]))
        for key in ("frame_index", "episode_index", "index", "task_index"):
            cols[key] = pa.array(np.concatenate([g[key] for g in group]))
        return pa.table(cols, metadata={"huggingface": json.dumps({"info": {"features": _hf_features()}})})

    with staged_output(out, overwrite=overwrite) as stage:
        file_i, group, size = 0, [], 0
        groups: list[list[int]] = []
        for ep, f in enumerate(frames):
            est = len(f["frame_index"]) * 7 * 8 * 2 + len(samples[ep][1].scan_png or b"")
            if group and size + est > DATA_FILE_MB * 2**20:
                groups.append(group)
                group, size = [], 0
            group.append(ep)
            size += est
        groups.append(group)
        for file_i, eps in enumerate(groups):
            chunk, fi = divmod(file_i, CHUNKS_SIZE)
            path = stage / DATA_PATH.format(chunk_index=chunk, file_index=fi)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(frame_table([frames[e] for e in eps]), path, use_dictionary=True, compression="zstd")
            for e in eps:
                episodes[e]["data/chunk_index"] = chunk
                episodes[e]["data/file_index"] = fi
                episodes[e]["meta/episodes/chunk_index"] = 0
                episodes[e]["meta/episodes/file_index"] = 0
        ep_path = stage / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes), ep_path)
        import pandas as pd

        task_df = pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task"))
        task_df.to_parquet(stage / "meta" / "tasks.parquet")
        all_state = np.concatenate([f["observation.state"] for f in frames])
        all_action = np.concatenate([f["action"] for f in frames])
        stats = {
            "observation.state": _stats(all_state), "action": _stats(all_action),
            "observation.contact": _stats(np.concatenate([f["observation.contact"] for f in frames])),
            "callitraj.t": _stats(np.concatenate([f["callitraj.t"] for f in frames])),
            "timestamp": _stats(np.concatenate([f["timestamp"] for f in frames])),
        }
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": "callitraj_brush",
            "total_episodes": len(episodes),
            "total_frames": index,
            "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": 200,
            "fps": rate,
            "splits": {k: f"{a}:{b}" for k, (a, b) in split_ranges.items()},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": _features(h, w),
        }
        atomic_write_text(stage / "meta" / "info.json", json.dumps(info, indent=2, ensure_ascii=False) + "\n")
        atomic_write_text(stage / "meta" / "stats.json", json.dumps(stats, indent=2) + "\n")
        splits_src = root / SPLITS_NAME
        atomic_write_bytes(stage / "meta" / "callitraj" / "splits.json", splits_src.read_bytes())
    return info


def _hf_features() -> dict[str, Any]:
    """The Hugging Face ``datasets`` feature description stored in the parquet schema, so
    ``datasets`` reads the scan column as images."""
    seq = lambda dt, n: {"feature": {"dtype": dt, "_type": "Value"}, "length": n, "_type": "Sequence"}  # noqa: E731
    val = lambda dt: {"dtype": dt, "_type": "Value"}  # noqa: E731
    return {
        "observation.state": seq("float64", 7), "action": seq("float64", 7),
        "observation.contact": seq("int64", 1), "callitraj.t": seq("float64", 1),
        "observation.images.scan": {"_type": "Image"},
        "timestamp": val("float32"), "frame_index": val("int64"), "episode_index": val("int64"),
        "index": val("int64"), "task_index": val("int64"),
    }


def import_lerobot(src: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False) -> int:
    """Turn a LeRobot v3.0 folder written by :func:`export_lerobot` back into a CalliTraj root.

    Writes ``logs/<calligrapher>/<sample_id>.mcap``, ``index.csv`` and ``splits.json`` (the
    exported one, verbatim, where present). Returns the number of logs written.
    """
    import pyarrow.parquet as pq

    src = Path(src)
    info_p = src / "meta" / "info.json"
    if not info_p.is_file():
        raise ExportError(f"{info_p}: missing; {src} is not a LeRobot dataset folder")
    try:
        info = json.loads(info_p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ExportError(f"{info_p}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise ExportError(f"{info_p}: field 'codebase_version' is {info.get('codebase_version')!r}; this reads {CODEBASE_VERSION!r}")
    need = {"observation.state", "callitraj.t"}
    missing = need - set(info.get("features", {}))
    if missing:
        raise ExportError(f"{info_p}: features lack {sorted(missing)}; only folders written by `callibench export lerobot` convert back")
    ep_files = sorted((src / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not ep_files:
        raise ExportError(f"{src / 'meta' / 'episodes'}: no episode tables")
    episodes = [r for f in ep_files for r in pq.read_table(f).to_pylist()]
    episodes.sort(key=lambda r: r["episode_index"])
    tables: dict[tuple[int, int], dict[str, Any]] = {}
    n = 0
    with staged_output(out, overwrite=overwrite) as stage:
        for ep in episodes:
            key = (ep["data/chunk_index"], ep["data/file_index"])
            if key not in tables:
                p = src / info["data_path"].format(chunk_index=key[0], file_index=key[1])
                if not p.is_file():
                    raise ExportError(f"{p}: data file of episode {ep['episode_index']} is missing")
                t = pq.read_table(p)
                tables[key] = {"ep": t.column("episode_index").to_numpy(), "table": t}
            d = tables[key]
            rows = np.flatnonzero(d["ep"] == ep["episode_index"])
            if len(rows) != ep["length"]:
                raise ExportError(f"episode {ep['episode_index']}: {len(rows)} frames in its data file, its table says {ep['length']}")
            part = d["table"].take(rows)
            state = np.asarray(part.column("observation.state").to_pylist(), dtype=np.float64)
            t = np.asarray(part.column("callitraj.t").to_pylist(), dtype=np.float64)[:, 0]
            contact = np.asarray(part.column("observation.contact").to_pylist(), dtype=np.int64)[:, 0]
            scan = part.column("observation.images.scan")[0].as_py()
            meta = SampleMeta.from_record(json.loads(ep["callitraj/metadata"]), path=f"{src} episode {ep['episode_index']}")
            traj = Trajectory(t=t, pos=state[:, :3] * MM_PER_M, quat=state[:, 3:],
                              contact=None if np.any(contact < 0) else contact.astype(bool))
            png = None if scan is None else scan["bytes"]
            image = None if png is None else decode_png(png, where=f"{src} episode {ep['episode_index']} scan")
            sample = Sample(trajectory=traj, meta=meta, image=image, scan_png=png)
            write_sample(stage / "logs" / meta.calligrapher / f"{meta.sample_id}.mcap", sample)
            n += 1
        index = build_index(stage)
        atomic_write_text(stage / INDEX_NAME, index.to_csv(index=False))
        splits_p = src / "meta" / "callitraj" / "splits.json"
        if splits_p.is_file():
            atomic_write_bytes(stage / SPLITS_NAME, splits_p.read_bytes())
        else:
            atomic_write_text(stage / SPLITS_NAME, json.dumps(make_splits(index), indent=1, ensure_ascii=False) + "\n")
    return n
