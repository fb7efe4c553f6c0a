"""The CalliTraj MCAP profile, version 1: writer and reader.

One ``.mcap`` file per written character (specified in ``docs/callitraj-format.md``):

* ``/brush/pose``: ``foxglove.PoseInFrame`` in JSON encoding, metres, frame_id ``paper``.
* ``/ink/scan`` (optional): one ``foxglove.CompressedImage``, PNG, 8-bit grayscale,
  dark ink on light paper. Converted to coverage (1 = ink) on load.
* ``/brush/contact`` (optional): ``callitraj.Contact`` per pose, the per-frame contact flag.
* Metadata record ``callitraj``: sample id, character, script, calligrapher, brush
  parameters, canvas, profile version, ``synthetic``, intended pen-down segment count.

Reading is strict: every problem raises :class:`CallitrajFormatError` naming the file,
the channel or field, the message index and what to do.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write
from ..canvas import DEFAULT_CANVAS, Canvas, from_coverage, to_coverage
from ..trajectory import UNIT_QUAT_TOL, Trajectory
from . import foxglove_schemas as fx

__all__ = [
    "PROFILE",
    "PROFILE_VERSION",
    "POSE_TOPIC",
    "SCAN_TOPIC",
    "CONTACT_TOPIC",
    "METADATA_NAME",
    "CallitrajFormatError",
    "SampleMeta",
    "Sample",
    "write_sample",
    "read_sample",
    "read_meta",
    "encode_png",
    "decode_png",
]

PROFILE = "callitraj"
PROFILE_VERSION = 1
SUPPORTED_VERSIONS = (1,)
POSE_TOPIC = "/brush/pose"
SCAN_TOPIC = "/ink/scan"
CONTACT_TOPIC = "/brush/contact"
METADATA_NAME = "callitraj"
FRAME_ID = "paper"
MM_PER_M = 1000.0


class CallitrajFormatError(ValueError):
    """A file does not follow the CalliTraj MCAP profile. The message names the file,
    the channel or field, the message index where there is one, and the fix."""

    def __init__(self, path: str | os.PathLike, what: str, fix: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {what}. {fix}")


@dataclass
class SampleMeta:
    """The ``callitraj`` metadata record of one log.

    Attributes:
        sample_id: unique id of the written character within a dataset.
        character: the character written (one Unicode character, or '' if unknown).
        script: "regular", "running", "cursive", "clerical", or '' if unknown.
        calligrapher: id of the writer (the key of calligrapher-disjoint splits).
        synthetic: True for generated data (CalliTraj-synth and demos); never omitted.
        brush: brush parameters as a JSON-able dict (``BrushParams.to_dict()`` or a real brush's description).
        canvas: the character cell the scan is drawn on.
        n_segments: number of pen-down segments the writer intended, where it knows it.
        generator: what wrote the file ("callibench.synth 0.1", "convert-rosbag", ...).
        start_time_ns: log time of the first pose; Trajectory.t is relative to it.
        profile_version: CalliTraj profile version of the file.
        extra: any further JSON-able fields.
    """

    sample_id: str
    character: str = ""
    script: str = ""
    calligrapher: str = ""
    synthetic: bool = False
    brush: dict[str, Any] = field(default_factory=dict)
    canvas: Canvas = DEFAULT_CANVAS
    n_segments: int | None = None
    generator: str = ""
    start_time_ns: int = 0
    profile_version: int = PROFILE_VERSION
    extra: dict[str, Any] = field(default_factory=dict)

    def to_record(self) -> dict[str, str]:
        """The MCAP metadata map (string -> string)."""
        return {
            "profile": PROFILE,
            "profile_version": str(self.profile_version),
            "sample_id": self.sample_id,
            "character": self.character,
            "script": self.script,
            "calligrapher": self.calligrapher,
            "synthetic": "true" if self.synthetic else "false",
            "brush": json.dumps(self.brush, sort_keys=True),
            "canvas": json.dumps(self.canvas.to_dict(), sort_keys=True),
            "n_segments": "" if self.n_segments is None else str(int(self.n_segments)),
            "generator": self.generator,
            "start_time_ns": str(int(self.start_time_ns)),
            "extra": json.dumps(self.extra, sort_keys=True),
        }

    @classmethod
    def from_record(cls, rec: dict[str, str], path: str | os.PathLike = "<memory>") -> "SampleMeta":
        """Parse a metadata map; raises CallitrajFormatError naming the bad field."""

        def need(key: str) -> str:
            if key not in rec:
                raise CallitrajFormatError(
                    path, f"metadata record '{METADATA_NAME}' lacks the field '{key}'", "Rewrite the file with callibench's writer"
                )
            return rec[key]

        if rec.get("profile", PROFILE) != PROFILE:
            raise CallitrajFormatError(path, f"metadata field 'profile' is {rec.get('profile')!r}, not '{PROFILE}'", "This is not a CalliTraj log")
        try:
            version = int(need("profile_version"))
        except ValueError:
            raise CallitrajFormatError(path, f"metadata field 'profile_version' is {rec['profile_version']!r}", "It must be an integer") from None
        if version not in SUPPORTED_VERSIONS:
            raise CallitrajFormatError(
                path,
                f"unknown CalliTraj profile version {version} (this callibench reads {list(SUPPORTED_VERSIONS)})",
                "Upgrade callibench, or convert the file with the tool that wrote it",
            )
        synthetic = need("synthetic")
        if synthetic not in ("true", "false"):
            raise CallitrajFormatError(path, f"metadata field 'synthetic' is {synthetic!r}", "It must be 'true' or 'false'")

        def parse_json(key: str, default: str) -> Any:
            try:
                return json.loads(rec.get(key, default) or default)
            except json.JSONDecodeError as e:
                raise CallitrajFormatError(path, f"metadata field '{key}' is not valid JSON ({e.msg})", "Rewrite the field as JSON") from None

        canvas_d = parse_json("canvas", json.dumps(DEFAULT_CANVAS.to_dict()))
        try:
            canvas = Canvas.from_dict(canvas_d)
        except (KeyError, TypeError, ValueError) as e:
            raise CallitrajFormatError(path, f"metadata field 'canvas' is invalid ({e})", "Give {\"size_mm\": mm, \"px\": pixels}") from None
        n_seg = rec.get("n_segments", "")
        try:
            n_segments = int(n_seg) if n_seg != "" else None
            start_ns = int(rec.get("start_time_ns", "0") or 0)
        except ValueError:
            raise CallitrajFormatError(path, "metadata field 'n_segments' or 'start_time_ns' is not an integer", "Rewrite it as an integer") from None
        return cls(
            sample_id=need("sample_id"),
            character=rec.get("character", ""),
            script=rec.get("script", ""),
            calligrapher=need("calligrapher"),
            synthetic=synthetic == "true",
            brush=parse_json("brush", "{}"),
            canvas=canvas,
            n_segments=n_segments,
            generator=rec.get("generator", ""),
            start_time_ns=start_ns,
            profile_version=version,
            extra=parse_json("extra", "{}"),
        )


@dataclass
class Sample:
    """One written character: its trajectory, its scan and its metadata.

    Attributes:
        trajectory: the brush trajectory in mm, t relative to ``meta.start_time_ns``.
        meta: the metadata record.
        image: (H, W) float32 coverage in [0, 1] (1 = ink), or None if the log has no scan.
        scan_png: the scan's PNG bytes exactly as stored, or None.
        path: the file it was read from, if any.
    """

    trajectory: Trajectory
    meta: SampleMeta
    image: np.ndarray | None = None
    scan_png: bytes | None = None
    path: Path | None = None


def encode_png(image: np.ndarray) -> bytes:
    """Coverage image (H, W) float in [0, 1] -> PNG bytes, 8-bit grayscale, dark ink on light paper."""
    from PIL import Image

    im = np.asarray(image)
    if im.ndim != 2:
        raise ValueError(f"image must be (H, W) coverage, got shape {im.shape}")
    buf = io.BytesIO()
    Image.fromarray(from_coverage(im), mode="L").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def decode_png(data: bytes, *, where: str = "<png>") -> np.ndarray:
    """PNG bytes (8-bit grayscale scan) -> coverage (H, W) float32, 1 = ink."""
    from PIL import Image, UnidentifiedImageError

    try:
        im = Image.open(io.BytesIO(data))
        im.load()
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise ValueError(f"{where}: scan is not a readable PNG ({e}); re-export it as 8-bit grayscale PNG") from None
    if im.mode != "L":
        raise ValueError(
            f"{where}: scan is PNG mode {im.mode!r}, the profile needs 8-bit grayscale ('L'); "
            "convert it, e.g. PIL Image.convert('L')"
        )
    return to_coverage(np.asarray(im, dtype=np.uint8))


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def write_sample(path: str | os.PathLike, sample: Sample, *, compression: str = "zstd") -> Path:
    """Write ``sample`` as a CalliTraj v1 log at ``path``, atomically.

    Positions are stored in metres (Foxglove's unit) with full float64 precision, so a
    round trip returns them to ~1e-12 mm. Timestamps are stored in integer ns:
    ``start_time_ns + round((t - t[0]) * 1e9)``. The scan is stored as
    ``sample.scan_png`` when given (byte for byte), else encoded from ``sample.image``.
    """
    from mcap.writer import CompressionType, Writer

    traj, meta = sample.trajectory, sample.meta
    if len(traj) < 1:
        raise ValueError("cannot write a trajectory with no frames")
    if meta.start_time_ns < 0:
        raise ValueError(f"meta.start_time_ns must be >= 0 ns, got {meta.start_time_ns}")
    rel_ns = np.round((traj.t - traj.t[0]) * 1e9).astype(np.int64)
    if len(rel_ns) > 1 and np.any(np.diff(rel_ns) <= 0):
        raise ValueError("trajectory timestamps collide at 1 ns resolution; frames must be at least 1 ns apart")
    stamps = meta.start_time_ns + rel_ns
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    png = sample.scan_png if sample.scan_png is not None else (None if sample.image is None else encode_png(sample.image))
    path = Path(path)
    pos_m = traj.pos / MM_PER_M
    with atomic_write(path, "wb") as f:
        w = Writer(f, compression=comp)
        w.start(profile="", library=f"callibench {_version()}")
        pose_schema = w.register_schema("foxglove.PoseInFrame", "jsonschema", fx.schema_bytes(fx.POSE_IN_FRAME))
        pose_ch = w.register_channel(POSE_TOPIC, "json", pose_schema, metadata={"units": "m", "frame_id": FRAME_ID})
        contact_ch = None
        if traj.contact is not None:
            cs = w.register_schema("callitraj.Contact", "jsonschema", fx.schema_bytes(fx.CONTACT))
            contact_ch = w.register_channel(CONTACT_TOPIC, "json", cs)
        for i in range(len(traj)):
            ns = int(stamps[i])
            p, q = pos_m[i], traj.quat[i]
            msg = {
                "timestamp": _stamp(ns),
                "frame_id": FRAME_ID,
                "pose": {
                    "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
                    "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
                },
            }
            w.add_message(pose_ch, log_time=ns, publish_time=ns, sequence=i, data=json.dumps(msg).encode())
            if contact_ch is not None:
                cmsg = {"timestamp": _stamp(ns), "contact": bool(traj.contact[i])}
                w.add_message(contact_ch, log_time=ns, publish_time=ns, sequence=i, data=json.dumps(cmsg).encode())
        if png is not None:
            ss = w.register_schema("foxglove.CompressedImage", "jsonschema", fx.schema_bytes(fx.COMPRESSED_IMAGE))
            sc = w.register_channel(SCAN_TOPIC, "json", ss)
            ns = int(stamps[-1])
            smsg = {"timestamp": _stamp(ns), "frame_id": "scan", "data": base64.b64encode(png).decode("ascii"), "format": "png"}
            w.add_message(sc, log_time=ns, publish_time=ns, sequence=0, data=json.dumps(smsg).encode())
        w.add_metadata(METADATA_NAME, meta.to_record())
        w.finish()
    return path


def _version() -> str:
    from .. import __version__

    return __version__


def _open_reader(path: Path, f: Any) -> Any:
    from mcap.reader import make_reader

    try:
        reader = make_reader(f)
        reader.get_header()
        summary = reader.get_summary()
    except Exception as e:  # the mcap library raises several exception types for bad bytes
        raise CallitrajFormatError(
            path, f"not a readable MCAP file ({type(e).__name__}: {e})", "The file is truncated or corrupt; re-export or re-convert it"
        ) from None
    if summary is None:
        raise CallitrajFormatError(path, "the MCAP file has no summary section", "It was not finished (interrupted write?); re-export it")
    return reader, summary


def read_meta(path: str | os.PathLike) -> SampleMeta:
    """Read only the ``callitraj`` metadata record of a log (fast: no messages are decoded)."""
    path = Path(path)
    with open(path, "rb") as f:
        reader, _ = _open_reader(path, f)
        return _read_meta_record(path, reader)


def _read_meta_record(path: Path, reader: Any) -> SampleMeta:
    try:
        recs = [m for m in reader.iter_metadata() if m.name == METADATA_NAME]
    except Exception as e:
        raise CallitrajFormatError(path, f"metadata section unreadable ({e})", "The file is corrupt; re-export it") from None
    if not recs:
        raise CallitrajFormatError(
            path, f"no '{METADATA_NAME}' metadata record", "Write the file with callibench's writer or `callibench convert`, which add it"
        )
    return SampleMeta.from_record(dict(recs[-1].metadata), path)


def _field(path: Path, idx: int, msg: dict, *keys: str) -> Any:
    cur: Any = msg
    for k in keys:
        if not isinstance(cur, dict) or k not in cur:
            raise CallitrajFormatError(
                path, f"channel {POSE_TOPIC} message {idx} lacks field '{'.'.join(keys)}'", "Each message must be a foxglove.PoseInFrame"
            )
        cur = cur[k]
    return cur


def _number(path: Path, idx: int, msg: dict, *keys: str) -> float:
    v = _field(path, idx, msg, *keys)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CallitrajFormatError(
            path, f"channel {POSE_TOPIC} message {idx} field '{'.'.join(keys)}' is {v!r}, not a finite number", "Drop or repair that frame"
        )
    return float(v)


def read_sample(path: str | os.PathLike) -> Sample:
    """Read a CalliTraj v1 log -> :class:`Sample` (trajectory in mm, image as coverage).

    Raises CallitrajFormatError for a truncated or corrupt file, a missing channel or
    metadata record, a wrong schema, non-finite values, a zero or non-unit quaternion,
    non-monotonic timestamps or an unknown profile version.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such log file")
    with open(path, "rb") as f:
        reader, summary = _open_reader(path, f)
        meta = _read_meta_record(path, reader)
        channels = {c.topic: c for c in summary.channels.values()}
        pose_ch = channels.get(POSE_TOPIC)
        if pose_ch is None:
            raise CallitrajFormatError(
                path, f"missing channel {POSE_TOPIC} (channels: {sorted(channels) or 'none'})", "The pose channel is required; re-convert with --pose-topic"
            )
        for topic, schema_name in ((POSE_TOPIC, "foxglove.PoseInFrame"), (SCAN_TOPIC, "foxglove.CompressedImage"), (CONTACT_TOPIC, "callitraj.Contact")):
            ch = channels.get(topic)
            if ch is None:
                continue
            schema = summary.schemas.get(ch.schema_id)
            if schema is None or schema.name != schema_name or ch.message_encoding != "json":
                got = "no schema" if schema is None else f"schema {schema.name!r}, encoding {ch.message_encoding!r}"
                raise CallitrajFormatError(path, f"channel {topic} has {got}", f"It must carry {schema_name} in JSON encoding")
        stamps: list[int] = []
        pos: list[tuple[float, float, float]] = []
        quat: list[tuple[float, float, float, float]] = []
        contact: list[bool] = []
        scan_png: bytes | None = None
        try:
            messages = list(reader.iter_messages(topics=[POSE_TOPIC, SCAN_TOPIC, CONTACT_TOPIC], log_time_order=True))
        except Exception as e:
            raise CallitrajFormatError(path, f"message data unreadable ({type(e).__name__}: {e})", "The file is truncated or corrupt; re-export it") from None
        pose_idx = 0
        for _, channel, message in messages:
            try:
                msg = json.loads(message.data)
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise CallitrajFormatError(path, f"channel {channel.topic} message {pose_idx} is not valid JSON", "Re-export the file") from None
            if channel.topic == POSE_TOPIC:
                i = pose_idx
                frame = _field(path, i, msg, "frame_id")
                if frame != FRAME_ID:
                    raise CallitrajFormatError(
                        path, f"channel {POSE_TOPIC} message {i} has frame_id {frame!r}", f"Poses must be in the '{FRAME_ID}' frame; convert with a paper transform"
                    )
                sec = _field(path, i, msg, "timestamp", "sec")
                nsec = _field(path, i, msg, "timestamp", "nsec")
                if not (isinstance(sec, int) and isinstance(nsec, int) and sec >= 0 and 0 <= nsec < 1_000_000_000):
                    raise CallitrajFormatError(path, f"channel {POSE_TOPIC} message {i} has an invalid timestamp", "sec >= 0, 0 <= nsec < 1e9")
                stamps.append(sec * 1_000_000_000 + nsec)
                pos.append(tuple(_number(path, i, msg, "pose", "position", k) for k in "xyz"))  # type: ignore[arg-type]
                q = tuple(_number(path, i, msg, "pose", "orientation", k) for k in "xyzw")
                n = math.sqrt(sum(c * c for c in q))
                if n < 1e-12:
                    raise CallitrajFormatError(path, f"channel {POSE_TOPIC} message {i} has a zero quaternion", "Store a unit quaternion (x, y, z, w)")
                if abs(n - 1.0) > UNIT_QUAT_TOL:
                    raise CallitrajFormatError(
                        path, f"channel {POSE_TOPIC} message {i} has a non-unit quaternion (norm {n:.6g})", "Normalise orientations before writing"
                    )
                quat.append(q)  # type: ignore[arg-type]
                pose_idx += 1
            elif channel.topic == CONTACT_TOPIC:
                c = msg.get("contact")
                if not isinstance(c, bool):
                    raise CallitrajFormatError(path, f"channel {CONTACT_TOPIC} message {len(contact)} field 'contact' is {c!r}", "It must be true or false")
                contact.append(c)
            else:
                if msg.get("format") != "png":
                    raise CallitrajFormatError(path, f"channel {SCAN_TOPIC} format is {msg.get('format')!r}", "The profile stores the scan as PNG")
                try:
                    scan_png = base64.b64decode(msg["data"], validate=True)
                except (KeyError, ValueError, TypeError):
                    raise CallitrajFormatError(path, f"channel {SCAN_TOPIC} field 'data' is not base64", "Re-export the scan") from None
    if not stamps:
        raise CallitrajFormatError(path, f"channel {POSE_TOPIC} has no messages", "A log needs at least one pose")
    t_ns = np.asarray(stamps, dtype=np.int64)
    d = np.diff(t_ns)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0)) + 1
        raise CallitrajFormatError(
            path, f"channel {POSE_TOPIC} message {i} timestamp does not increase ({t_ns[i - 1]} ns then {t_ns[i]} ns)", "Sort the poses by time and drop duplicates"
        )
    if contact and len(contact) != len(stamps):
        raise CallitrajFormatError(path, f"channel {CONTACT_TOPIC} has {len(contact)} messages for {len(stamps)} poses", "Write one contact flag per pose")
    meta.start_time_ns = int(t_ns[0])
    traj = Trajectory(
        t=(t_ns - t_ns[0]).astype(np.float64) / 1e9,
        pos=np.asarray(pos) * MM_PER_M,
        quat=np.asarray(quat),
        contact=np.asarray(contact, dtype=bool) if contact else None,
    )
    image = None if scan_png is None else decode_png(scan_png, where=f"{path}: channel {SCAN_TOPIC}")
    return Sample(trajectory=traj, meta=meta, image=image, scan_png=scan_png, path=path)
