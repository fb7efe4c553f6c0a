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
from .bounds import DEFAULT_LIMITS, Limits, check_brush, check_canvas, check_positions, check_sample_id, check_times, scan_polarity_warning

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
MCAP_MAGIC = b"\x89MCAP0\r\n"
SCRIPTS = ("", "regular", "running", "cursive", "clerical")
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
            except (json.JSONDecodeError, RecursionError) as e:
                raise CallitrajFormatError(path, f"metadata field '{key}' is not valid JSON ({getattr(e, 'msg', 'nested too deeply')})", "Rewrite the field as JSON") from None

        canvas_d = parse_json("canvas", json.dumps(DEFAULT_CANVAS.to_dict()))
        if not isinstance(canvas_d, dict) or "size_mm" not in canvas_d or "px" not in canvas_d:
            raise CallitrajFormatError(path, f"metadata field 'canvas' is {rec.get('canvas')!r}", "Give {\"size_mm\": mm, \"px\": pixels}")
        errs = check_canvas(canvas_d["size_mm"], canvas_d["px"])
        if errs:
            raise CallitrajFormatError(path, f"metadata field 'canvas': {errs[0][0]}", errs[0][1])
        canvas = Canvas(size_mm=float(canvas_d["size_mm"]), px=int(canvas_d["px"]))
        n_seg = rec.get("n_segments", "")
        try:
            n_segments = int(n_seg) if n_seg != "" else None
            start_ns = int(rec.get("start_time_ns", "0") or 0)
        except ValueError:
            raise CallitrajFormatError(path, "metadata field 'n_segments' or 'start_time_ns' is not an integer", "Rewrite it as an integer") from None
        if (n_segments is not None and n_segments < 0) or not 0 <= start_ns < 2**63:
            raise CallitrajFormatError(path, "metadata field 'n_segments' or 'start_time_ns' is negative or too large", "n_segments >= 0, 0 <= start_time_ns < 2^63")
        sample_id, calligrapher = need("sample_id"), need("calligrapher")
        for key, value in (("sample_id", sample_id), ("calligrapher", calligrapher)):
            why = check_sample_id(value)
            if why:
                raise CallitrajFormatError(path, f"metadata field '{key}': {why.replace('sample id', key.replace('_', ' '))}", "Use a plain name: it becomes a file or folder name")
        script, character = rec.get("script", ""), rec.get("character", "")
        if script not in SCRIPTS:
            raise CallitrajFormatError(path, f"metadata field 'script' is {script!r}", f"Use one of {[x for x in SCRIPTS if x]} or empty")
        if len(character) > 1:
            raise CallitrajFormatError(path, f"metadata field 'character' is {character!r}, more than one character", "One log holds one written character")
        brush, extra = parse_json("brush", "{}"), parse_json("extra", "{}")
        errs = check_brush(brush)
        if errs:
            raise CallitrajFormatError(path, f"metadata field 'brush': {errs[0][0]}", errs[0][1])
        if not isinstance(extra, dict):
            raise CallitrajFormatError(path, f"metadata field 'extra' is a JSON {type(extra).__name__}, not an object", "Store further fields as a JSON object")
        return cls(
            sample_id=sample_id,
            character=character,
            script=script,
            calligrapher=calligrapher,
            synthetic=synthetic == "true",
            brush=brush,
            canvas=canvas,
            n_segments=n_segments,
            generator=rec.get("generator", ""),
            start_time_ns=start_ns,
            profile_version=version,
            extra=extra,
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
        warnings: plausible but odd values the reader noticed (a dark scan border, a
            trajectory smaller than 1 % of the cell, an odd frame rate); empty for clean data.
    """

    trajectory: Trajectory
    meta: SampleMeta
    image: np.ndarray | None = None
    scan_png: bytes | None = None
    path: Path | None = None
    warnings: list[str] = field(default_factory=list)


def encode_png(image: np.ndarray) -> bytes:
    """Coverage image (H, W) float in [0, 1] -> PNG bytes, 8-bit grayscale, dark ink on light paper."""
    from PIL import Image

    im = np.asarray(image)
    if im.ndim != 2:
        raise ValueError(f"image must be (H, W) coverage, got shape {im.shape}")
    buf = io.BytesIO()
    Image.fromarray(from_coverage(im), mode="L").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def _open_png(data: bytes, where: str) -> Any:
    """PIL image of ``data`` with its header read but no pixels decoded; decompression-bomb
    sizes become a ValueError naming ``where`` (the canvas bound is checked by the caller)."""
    import warnings

    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            return Image.open(io.BytesIO(data))
    except Image.DecompressionBombError as e:
        raise ValueError(f"{where}: scan is too large to decode ({e}); scans are at most 8192 x 8192 px") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"{where}: scan is not a readable PNG ({e}); re-export it as 8-bit grayscale PNG") from None


def decode_png(data: bytes, *, where: str = "<png>", px: int | None = None) -> np.ndarray:
    """PNG bytes (8-bit grayscale scan) -> coverage (H, W) float32, 1 = ink.

    The header is checked before any pixel is decoded: PNG format, mode 'L', and with ``px``
    given a px x px image (the canvas); a ValueError names ``where`` otherwise.
    """
    from .bounds import check_scan_header

    im = _open_png(data, where)
    errs = check_scan_header(im.format, im.mode, im.size, px if px is not None else im.size[0])
    if px is None and im.size[0] != im.size[1]:
        errs = [e for e in errs if "canvas" not in e[0]]
    if errs:
        raise ValueError(f"{where}: {errs[0][0]}; {errs[0][1]}")
    try:
        with __import__("warnings").catch_warnings():
            __import__("warnings").simplefilter("ignore")
            im.load()
    except (OSError, SyntaxError, ValueError, EOFError) as e:
        raise ValueError(f"{where}: scan is not a readable PNG ({e}); re-export it as 8-bit grayscale PNG") from None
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
        w = Writer(f, compression=comp, enable_data_crcs=True)  # the data-section CRC covers records outside chunks (metadata)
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


def _fail(path: Path, what: str, fix: str = "The file is truncated or corrupt; re-export or re-convert it") -> CallitrajFormatError:
    return CallitrajFormatError(path, what, fix)


@dataclass
class _Records:
    """What the data section of a log holds, CRC-checked."""

    schemas: dict[int, Any]
    channels: dict[int, Any]
    messages: list[Any]
    metadata: list[Any]


def _summary_crc_ok(data: bytes) -> bool | None:
    """Check the footer's summary CRC: True/False, or None when the file has no summary or no CRC."""
    import struct
    import zlib

    if len(data) < 8 + 29 + 8 or data[-8:] != MCAP_MAGIC or data[-37] != 0x02:
        return False
    length, summary_start, _offsets, crc = struct.unpack("<QQQI", data[-36:-8])
    if length != 20:
        return False
    if summary_start == 0 or crc == 0:
        return None
    if not 8 <= summary_start <= len(data) - 37:
        return False
    return (zlib.crc32(data[summary_start : len(data) - 12]) & 0xFFFFFFFF) == crc


def _load_records(path: Path, limits: Limits, *, decode_chunks: bool) -> _Records:
    """Read a whole log and check it byte for byte where the format allows: the data-section CRC
    (DataEnd), every chunk's CRC, the summary CRC (Footer); a missing DataEnd is an error."""
    from mcap.records import Channel, Chunk, DataEnd, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    try:
        size = path.stat().st_size
    except OSError as e:
        raise FileNotFoundError(f"{path}: cannot read the log ({e.strerror})") from None
    if path.is_dir():
        raise _fail(path, "is a folder, not a log file", "Give the path of a .mcap file, or a dataset root to `data validate`")
    if size > limits.max_log_bytes:
        raise _fail(path, f"is {size} bytes, more than the bound of {limits.max_log_bytes}", "Split the log, or raise the bound (Limits.max_log_bytes)")
    data = path.read_bytes()
    if data[:8] != MCAP_MAGIC:
        raise _fail(path, "not an MCAP file (no MCAP magic at the start)")
    ok = _summary_crc_ok(data)
    if ok is False:
        raise _fail(path, "the footer or the summary section is damaged (summary CRC mismatch, or no valid footer)")
    recs = _Records({}, {}, [], [])
    seen_end = False
    try:
        for r in StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True, record_size_limit=len(data)).records:
            if seen_end:
                continue  # the summary section: covered by its CRC, and the data section is the truth
            if isinstance(r, DataEnd):
                seen_end = True
            elif isinstance(r, Chunk):
                if r.compression not in ("", "zstd", "lz4"):
                    raise _fail(path, f"a chunk uses compression {r.compression!r}", "Write with zstd, lz4 or no compression")
                if r.uncompressed_size > limits.max_log_bytes:
                    raise _fail(path, f"a chunk claims {r.uncompressed_size} bytes uncompressed, more than the bound of {limits.max_log_bytes}")
                if decode_chunks:
                    for cr in breakup_chunk(r, validate_crc=True):
                        _keep(recs, cr, Schema, Channel, Message, Metadata)
            else:
                _keep(recs, r, Schema, Channel, Message, Metadata)
    except CallitrajFormatError:
        raise
    except Exception as e:  # the mcap library raises many types for bad bytes (struct, CRC, EOF, Unicode, zstd...)
        raise _fail(path, f"not a readable MCAP file ({type(e).__name__}: {e})") from None
    if not seen_end:
        raise _fail(path, "the MCAP file has no DataEnd record (interrupted write, or damaged)")
    return recs


def _keep(recs: _Records, r: Any, Schema: type, Channel: type, Message: type, Metadata: type) -> None:
    if isinstance(r, Schema):
        recs.schemas[r.id] = r
    elif isinstance(r, Channel):
        recs.channels[r.id] = r
    elif isinstance(r, Message):
        recs.messages.append(r)
    elif isinstance(r, Metadata):
        recs.metadata.append(r)


def read_meta(path: str | os.PathLike, *, limits: Limits = DEFAULT_LIMITS) -> SampleMeta:
    """Read only the ``callitraj`` metadata record of a log (no message is decoded; CRCs are checked)."""
    path = Path(path)
    return _meta_of(path, _load_records(path, limits, decode_chunks=False))


def _meta_of(path: Path, recs: _Records) -> SampleMeta:
    found = [m for m in recs.metadata if m.name == METADATA_NAME]
    if not found:
        raise CallitrajFormatError(
            path, f"no '{METADATA_NAME}' metadata record", "Write the file with callibench's writer or `callibench convert`, which add it"
        )
    return SampleMeta.from_record(dict(found[-1].metadata), path)


def _field(path: Path, idx: int, msg: Any, *keys: str, topic: str = POSE_TOPIC) -> Any:
    cur: Any = msg
    for k in keys:
        if not isinstance(cur, dict) or k not in cur:
            raise CallitrajFormatError(
                path, f"channel {topic} message {idx} lacks field '{'.'.join(keys)}'", "Each message must be a JSON object of the channel's schema"
            )
        cur = cur[k]
    return cur


def _number(path: Path, idx: int, msg: Any, *keys: str) -> float:
    v = _field(path, idx, msg, *keys)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CallitrajFormatError(
            path, f"channel {POSE_TOPIC} message {idx} field '{'.'.join(keys)}' is {v!r}, not a finite number", "Drop or repair that frame"
        )
    return float(v)


def read_sample(path: str | os.PathLike, *, limits: Limits = DEFAULT_LIMITS) -> Sample:
    """Read a CalliTraj v1 log -> :class:`Sample` (trajectory in mm, image as coverage).

    Raises CallitrajFormatError for a truncated or corrupt file (CRC mismatch), a missing
    channel or metadata record, a wrong schema or JSON type, non-finite values, a zero or
    non-unit quaternion, non-monotonic timestamps, a value outside a documented bound
    (``callibench.data.bounds``: positions, duration, frames, canvas, brush, scan) or an
    unknown profile version. Plausible but odd values are listed in ``Sample.warnings``.
    """
    from ..geometry import unit_quat_problem

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such log file")
    recs = _load_records(path, limits, decode_chunks=True)
    meta = _meta_of(path, recs)
    channels = {c.topic: c for c in recs.channels.values()}
    pose_ch = channels.get(POSE_TOPIC)
    if pose_ch is None:
        raise CallitrajFormatError(
            path, f"missing channel {POSE_TOPIC} (channels: {sorted(channels) or 'none'})", "The pose channel is required; re-convert with --pose-topic"
        )
    for topic, schema_name in ((POSE_TOPIC, "foxglove.PoseInFrame"), (SCAN_TOPIC, "foxglove.CompressedImage"), (CONTACT_TOPIC, "callitraj.Contact")):
        ch = channels.get(topic)
        if ch is None:
            continue
        schema = recs.schemas.get(ch.schema_id)
        if schema is None or schema.name != schema_name or ch.message_encoding != "json":
            got = "no schema" if schema is None else f"schema {schema.name!r}, encoding {ch.message_encoding!r}"
            raise CallitrajFormatError(path, f"channel {topic} has {got}", f"It must carry {schema_name} in JSON encoding")
    wanted = {channels[t].id: t for t in (POSE_TOPIC, SCAN_TOPIC, CONTACT_TOPIC) if t in channels}
    for m in recs.messages:
        if m.channel_id not in recs.channels:
            raise _fail(path, f"a message refers to channel id {m.channel_id}, which the file does not define")
    # Log-time order, stable (as the mcap library's own reader gives it).
    messages = sorted((m for m in recs.messages if m.channel_id in wanted), key=lambda m: m.log_time)
    stamps: list[int] = []
    pos: list[tuple[float, float, float]] = []
    quat: list[tuple[float, float, float, float]] = []
    contact: list[bool] = []
    scan_png: bytes | None = None
    n_scan = 0
    for message in messages:
        topic = wanted[message.channel_id]
        idx = {POSE_TOPIC: len(stamps), CONTACT_TOPIC: len(contact), SCAN_TOPIC: n_scan}[topic]
        try:
            msg = json.loads(message.data)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            raise CallitrajFormatError(path, f"channel {topic} message {idx} is not valid JSON", "Re-export the file") from None
        if not isinstance(msg, dict):
            raise CallitrajFormatError(path, f"channel {topic} message {idx} is a JSON {type(msg).__name__}, not an object", "Re-export the file")
        if topic == POSE_TOPIC:
            i = idx
            frame = _field(path, i, msg, "frame_id")
            if frame != FRAME_ID:
                raise CallitrajFormatError(
                    path, f"channel {POSE_TOPIC} message {i} has frame_id {frame!r}", f"Poses must be in the '{FRAME_ID}' frame; convert with a paper transform"
                )
            sec = _field(path, i, msg, "timestamp", "sec")
            nsec = _field(path, i, msg, "timestamp", "nsec")
            if not (type(sec) is int and type(nsec) is int and sec >= 0 and 0 <= nsec < 1_000_000_000):
                raise CallitrajFormatError(path, f"channel {POSE_TOPIC} message {i} has an invalid timestamp", "sec >= 0, 0 <= nsec < 1e9")
            ns = sec * 1_000_000_000 + nsec
            if ns >= 2**63:
                raise CallitrajFormatError(path, f"channel {POSE_TOPIC} message {i} timestamp {sec} s is beyond the year 2262 (int64 ns)", "Store times in ns since the epoch or since the start")
            if ns != message.log_time:
                raise CallitrajFormatError(
                    path, f"channel {POSE_TOPIC} message {i} timestamp ({ns} ns) differs from its log time ({message.log_time} ns)",
                    "The profile stores each pose with log time = timestamp; re-convert the file",
                )
            stamps.append(ns)
            pos.append(tuple(_number(path, i, msg, "pose", "position", k) for k in "xyz"))  # type: ignore[arg-type]
            q = tuple(_number(path, i, msg, "pose", "orientation", k) for k in "xyzw")
            why, _ = unit_quat_problem(q, UNIT_QUAT_TOL)
            if why is not None:
                fix = "Store a unit quaternion (x, y, z, w)" if "zero" in why else "Normalise orientations before writing"
                raise CallitrajFormatError(path, f"channel {POSE_TOPIC} message {i} has a {why}", fix)
            quat.append(q)  # type: ignore[arg-type]
        elif topic == CONTACT_TOPIC:
            c = msg.get("contact")
            if not isinstance(c, bool):
                raise CallitrajFormatError(path, f"channel {CONTACT_TOPIC} message {idx} field 'contact' is {c!r}", "It must be true or false")
            contact.append(c)
        else:
            n_scan += 1
            if n_scan > 1:
                raise CallitrajFormatError(path, f"channel {SCAN_TOPIC} has more than one message", "The profile stores one scan, of the finished character")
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
    pos_mm = np.asarray(pos) * MM_PER_M
    warns: list[str] = []
    for errs, w in (check_times(t_ns, limits), check_positions(pos_mm, meta.canvas.size_mm, limits)):
        if errs:
            raise CallitrajFormatError(path, f"channel {POSE_TOPIC}: {errs[0][0]}", errs[0][1])
        warns += w
    meta.start_time_ns = int(t_ns[0])
    traj = Trajectory(
        t=(t_ns - t_ns[0]).astype(np.float64) / 1e9,
        pos=pos_mm,
        quat=np.asarray(quat),
        contact=np.asarray(contact, dtype=bool) if contact else None,
    )
    image = None
    if scan_png is not None:
        try:
            image = decode_png(scan_png, where=f"channel {SCAN_TOPIC}", px=meta.canvas.px)
        except ValueError as e:
            raise CallitrajFormatError(path, str(e).split("; ")[0], "Store the scan of the canvas as an 8-bit grayscale PNG") from None
        w = scan_polarity_warning(from_coverage(image))
        if w:
            warns.append(f"channel {SCAN_TOPIC}: {w}")
    return Sample(trajectory=traj, meta=meta, image=image, scan_png=scan_png, path=path, warnings=warns)
