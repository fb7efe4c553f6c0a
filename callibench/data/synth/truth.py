"""What only CalliTraj-synth v2 logs carry: the true world trajectory (``/world/pose``, a
second ``foxglove.PoseInFrame`` channel beside the recorded ``/brush/pose``) and the sheet's
measurement errors. :func:`write_v2_log` writes it, :func:`read_true_trajectory` reads it;
v1 logs (``callibench.synth 1.0``) have neither, and asking them raises one line saying so.

Methods and metrics use the recorded ``/brush/pose``; these are for analysis only.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...trajectory import Trajectory
from ..mcap_io import FRAME_ID, MM_PER_M, POSE_TOPIC, CallitrajFormatError, Sample, read_meta, write_sample

TRUE_POSE_TOPIC = "/world/pose"  # the true brush motion, beside the recorded /brush/pose

__all__ = ["write_v2_log", "read_true_trajectory", "read_measurement", "v2_field"]


def _pose_messages(traj: Trajectory, stamps: list[int]) -> list[bytes]:
    pos_m = np.asarray(traj.pos, float) / MM_PER_M
    out = []
    for ns, p, q in zip(stamps, pos_m, np.asarray(traj.quat, float)):
        msg = {
            "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
            "frame_id": FRAME_ID,
            "pose": {
                "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
            },
        }
        out.append(json.dumps(msg).encode())
    return out


def write_v2_log(path: str | os.PathLike[str], sample: Sample, true: Trajectory) -> Path:
    """Write ``sample`` (recorded trajectory, scan, metadata) as a CalliTraj log with the true
    trajectory on TRUE_POSE_TOPIC (same clock, same schema as /brush/pose), atomically.

    The profile's own writer (:func:`write_sample`) writes the log; its records are copied
    into the final file in order, with the true-pose channel added, so everything else is
    exactly what the profile writes.
    """
    import io
    import tempfile

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from ...atomic import atomic_write

    path = Path(path)
    if len(true) != len(sample.trajectory):
        raise ValueError(f"true trajectory has {len(true)} frames for {len(sample.trajectory)} recorded ones; write one per pose")
    with tempfile.TemporaryDirectory(prefix=".synth-", dir=path.parent if path.parent.is_dir() else None) as d:
        first = write_sample(Path(d) / "log.mcap", sample)
        data = first.read_bytes()
    reader = make_reader(io.BytesIO(data))
    header = reader.get_header()
    summary = reader.get_summary()
    assert summary is not None
    with atomic_write(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=header.profile, library=header.library)
        sid = {k: w.register_schema(s.name, s.encoding, s.data) for k, s in sorted(summary.schemas.items())}
        cid = {k: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id], metadata=dict(c.metadata))
               for k, c in sorted(summary.channels.items())}
        pose_ch = next(c for c in summary.channels.values() if c.topic == POSE_TOPIC)
        stamps = []
        for _, ch, m in reader.iter_messages(log_time_order=False):
            w.add_message(cid[ch.id], log_time=m.log_time, publish_time=m.publish_time, sequence=m.sequence, data=m.data)
            if ch.id == pose_ch.id:
                stamps.append(int(m.log_time))
        tc = w.register_channel(TRUE_POSE_TOPIC, "json", sid[pose_ch.schema_id], metadata=dict(pose_ch.metadata))
        for i, (ns, msg) in enumerate(zip(stamps, _pose_messages(true, stamps))):
            w.add_message(tc, log_time=ns, publish_time=ns, sequence=i, data=msg)
        for md in reader.iter_metadata():
            w.add_metadata(md.name, dict(md.metadata))
        w.finish()
    return path


def _v1_error(path: Path, meta_generator: str, what: str) -> CallitrajFormatError:
    return CallitrajFormatError(
        path, f"{what} is a CalliTraj-synth v2 field, and this log was written by {meta_generator or 'an unknown generator'}",
        "Rebuild the root with this callibench's `callibench data synth` (v2.0) to get it",
    )


def v2_field(path: str | os.PathLike[str], key: str) -> Any:
    """``extra[key]`` of a v2 log's metadata; CallitrajFormatError naming the file, the field and
    the generator when the log is v1 or lacks it."""
    path = Path(path)
    meta = read_meta(path)
    if key not in meta.extra or str(meta.extra.get("generator_version", "1")).split(".")[0] == "1":
        raise _v1_error(path, meta.generator, f"metadata field 'extra.{key}'")
    return meta.extra[key]


def read_measurement(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The sheet's measurement errors (``extra.measurement``, see world/measure.py)."""
    return v2_field(path, "measurement")


def read_true_trajectory(path: str | os.PathLike[str]) -> Trajectory:
    """The true world trajectory of a v2 log (mm, s from the first pose, xyzw), with the
    world brush's contact flags from ``/brush/contact`` delayed back (the true contact)."""
    from mcap.reader import make_reader

    path = Path(path)
    meta = read_meta(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()} if summary else set()
        if TRUE_POSE_TOPIC not in topics:
            raise _v1_error(path, meta.generator, f"channel {TRUE_POSE_TOPIC} (the true trajectory)")
        stamps, pos, quat = [], [], []
        for _, _, message in reader.iter_messages(topics=[TRUE_POSE_TOPIC], log_time_order=True):
            msg = json.loads(message.data)
            if msg.get("frame_id") != FRAME_ID:
                raise CallitrajFormatError(path, f"channel {TRUE_POSE_TOPIC} has frame_id {msg.get('frame_id')!r}",
                                           f"It must be '{FRAME_ID}'")
            ts = msg["timestamp"]
            stamps.append(int(ts["sec"]) * 1_000_000_000 + int(ts["nsec"]))
            p, q = msg["pose"]["position"], msg["pose"]["orientation"]
            pos.append((p["x"], p["y"], p["z"]))
            quat.append((q["x"], q["y"], q["z"], q["w"]))
    t_ns = np.asarray(stamps, np.int64)
    return Trajectory((t_ns - t_ns[0]).astype(np.float64) / 1e9, np.asarray(pos) * MM_PER_M, np.asarray(quat))
