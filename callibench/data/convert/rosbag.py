"""ROS bags (ROS 2 sqlite3 or mcap storage, ROS 1 ``.bag``) -> one CalliTraj log.

Read with ``rosbags.highlevel.AnyReader``, which takes the message definitions from the
bag itself, so no ROS installation is needed. The pose topic carries
``geometry_msgs/msg/PoseStamped`` (ROS 1: ``geometry_msgs/PoseStamped``); positions are
metres (REP 103) and become mm. An optional ``sensor_msgs/msg/CompressedImage`` topic
gives the scan: its last message is the finished character.

Inputs accepted: a ROS 2 bag directory (with ``metadata.yaml``), a bare ROS 2 storage
file (``.db3`` or ``.mcap``), or a ROS 1 bag file (``.bag``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...geometry import check_quat_tol, unit_quat_problem
from ...trajectory import UNIT_QUAT_TOL
from ..bounds import DEFAULT_LIMITS, Limits
from ._common import ConversionResult, MetaOptions, scan_to_png, write_converted
from .calibration import Calibration
from .errors import ConversionError

__all__ = ["POSE_MSGTYPE", "IMAGE_MSGTYPE", "convert_rosbag", "bag_storage", "list_topics"]

POSE_MSGTYPE = "geometry_msgs/msg/PoseStamped"
IMAGE_MSGTYPE = "sensor_msgs/msg/CompressedImage"
MM_PER_M = 1000.0
AUTO = "auto"


def bag_storage(path: str | os.PathLike) -> str:
    """The bag's kind: "rosbag1", "rosbag2-sqlite3" or "rosbag2-mcap" (by suffix / directory contents)."""
    p = Path(path)
    if p.is_dir():
        kinds = {f.suffix for f in p.iterdir()}
        if ".mcap" in kinds:
            return "rosbag2-mcap"
        if ".db3" in kinds:
            return "rosbag2-sqlite3"
        return "rosbag2"
    return {".bag": "rosbag1", ".db3": "rosbag2-sqlite3", ".mcap": "rosbag2-mcap"}.get(p.suffix, "unknown")


def _describe(topics: dict[str, str]) -> str:
    return ", ".join(f"{t} [{m}]" for t, m in sorted(topics.items())) or "none"


def _open(path: Path) -> Any:
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise ConversionError(path, "no such bag file or directory", "Check the path")
    if path.is_file() and path.suffix not in (".bag", ".db3", ".mcap"):
        raise ConversionError(
            path, f"unrecognised bag suffix {path.suffix!r}", "Give a ROS 1 .bag file, a ROS 2 bag directory, or a ROS 2 .db3/.mcap file"
        )
    _check_mcap_storage(path)
    try:
        reader = AnyReader([path])
        reader.open()
    except Exception as e:  # rosbags raises its own error types, FileNotFoundError, and struct/sqlite errors for bad bytes
        raise ConversionError(
            path, f"not a readable ROS bag ({type(e).__name__}: {e})", "Check that the bag is complete (reindex a ROS 1 bag, or `ros2 bag reindex`)"
        ) from None
    return reader


def _check_mcap_storage(path: Path) -> None:
    """MCAP storage carries CRCs (rosbags does not check them): verify them before reading, so a
    damaged byte is an error instead of a changed pose."""
    from ..mcap_io import CallitrajFormatError, _load_records

    files = [path] if path.is_file() and path.suffix == ".mcap" else sorted(path.glob("*.mcap")) if path.is_dir() else []
    for f in files:
        try:
            _load_records(f, DEFAULT_LIMITS, decode_chunks=True)
        except (CallitrajFormatError, FileNotFoundError) as e:
            raise ConversionError(path, f"MCAP storage {f.name} is damaged ({str(e).split(': ', 1)[-1]})", "Re-record the bag, or restore it from a copy") from None


def list_topics(path: str | os.PathLike) -> dict[str, str]:
    """Topic -> message type of a bag (types in rosbags' normalised form, e.g. ``geometry_msgs/msg/PoseStamped``)."""
    reader = _open(Path(path))
    try:
        return {t: info.msgtype or "" for t, info in reader.topics.items()}
    finally:
        reader.close()


def _pick_topic(path: Path, topics: dict[str, str], want: str | None, msgtype: str, option: str) -> str | None:
    """Resolve a topic option: a name, or ``auto`` (the only topic of ``msgtype``, None if there is none)."""
    candidates = sorted(t for t, m in topics.items() if m == msgtype)
    if want is None or want == AUTO:
        if len(candidates) == 1:
            return candidates[0]
        if not candidates:
            return None
        raise ConversionError(
            path, f"{len(candidates)} topics carry {msgtype}: {', '.join(candidates)}", f"Choose one with {option} TOPIC"
        )
    if want not in topics:
        hint = f"Pass {option} with one of the {msgtype} topics: {', '.join(candidates)}" if candidates else f"The bag has no {msgtype} topic"
        raise ConversionError(path, f"no topic {want!r} in the bag (topics: {_describe(topics)})", hint)
    if topics[want] != msgtype:
        raise ConversionError(path, f"topic {want!r} carries {topics[want]}, not {msgtype}", f"Name a {msgtype} topic with {option}")
    return want


def convert_rosbag(
    bag: str | os.PathLike,
    output: str | os.PathLike,
    *,
    pose_topic: str | None = None,
    image_topic: str | None = AUTO,
    time_source: Literal["header", "receive"] = "header",
    calibration: Calibration | None = None,
    meta: MetaOptions | None = None,
    quat_tol: float = UNIT_QUAT_TOL,
    overwrite: bool = False,
    limits: Limits = DEFAULT_LIMITS,
) -> ConversionResult:
    """Convert one ROS bag into a CalliTraj log at ``output``.

    Args:
        bag: ROS 2 bag directory, ROS 2 ``.db3``/``.mcap`` file, or ROS 1 ``.bag`` file.
        output: the ``.mcap`` log to write (atomically: no half file on failure).
        pose_topic: the PoseStamped topic; None picks the only PoseStamped topic, and
            errors listing the candidates when there are several or none.
        image_topic: the CompressedImage topic whose last message is the scan; "auto"
            takes the only CompressedImage topic if there is one; None writes no scan.
        time_source: "header" uses ``header.stamp`` of each pose; "receive" uses the time
            the bag recorded the message. Either must strictly increase (ns).
        calibration: bag frame -> paper frame and tip offset (mm); default identity, no offset.
        meta: metadata options; ``sample_id`` None means the bag's name without suffix.
        quat_tol: tolerance on |q| - 1 before a quaternion counts as corrupt.
        overwrite: replace an existing output file.
        limits: resource bounds (duration, frames); positions must lie in the canvas cell plus its
            margin, and the scan must be the canvas's size (docs/callitraj-format.md, "Bounds").

    Returns:
        ConversionResult with the path written, the pose count and notes.
    """
    from ... import __version__

    path = Path(bag)
    calibration = calibration or Calibration()
    meta = meta or MetaOptions()
    if time_source not in ("header", "receive"):
        raise ValueError(f"time_source must be 'header' or 'receive', got {time_source!r}")
    try:
        quat_tol = check_quat_tol(quat_tol)
    except (TypeError, ValueError) as e:
        raise ConversionError(path, f"--quat-tol: {e}", "The default is 1e-3") from None
    reader = _open(path)
    try:
        topics = {t: info.msgtype or "" for t, info in reader.topics.items()}
        ptopic = _pick_topic(path, topics, pose_topic, POSE_MSGTYPE, "--pose-topic")
        if ptopic is None:
            raise ConversionError(
                path, f"no {POSE_MSGTYPE} topic (topics: {_describe(topics)})", "Record the brush pose as PoseStamped, or convert the bag's poses first"
            )
        itopic = None if image_topic is None else _pick_topic(path, topics, image_topic, IMAGE_MSGTYPE, "--image-topic")
        pose_conns = [c for c in reader.connections if c.topic == ptopic]
        img_conns = [c for c in reader.connections if c.topic == itopic]
        t_list: list[int] = []
        pos_list: list[tuple[float, float, float]] = []
        quat_list: list[tuple[float, float, float, float]] = []
        first_frame = None
        last_img: tuple[int, Any, bytes] | None = None
        n_img = 0
        i = 0
        where = f"topic {ptopic}"
        try:
            for conn, recv_ns, raw in reader.messages(connections=pose_conns + img_conns):
                if conn.topic == itopic:
                    last_img = (n_img, conn, raw)
                    n_img += 1
                    continue
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as e:
                    raise ConversionError(path, f"{where} message {i} cannot be deserialised ({e})", "The bag is corrupt; re-record or reindex it") from None
                stamp = msg.header.stamp
                if time_source == "header":
                    if stamp.sec == 0 and stamp.nanosec == 0:
                        raise ConversionError(
                            path, f"{where} message {i} has header.stamp 0 (unset)", "Pass --time receive to use the bag's receive times"
                        )
                    t = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
                else:
                    t = int(recv_ns)
                p, o = msg.pose.position, msg.pose.orientation
                xyz = (float(p.x), float(p.y), float(p.z))
                q = (float(o.x), float(o.y), float(o.z), float(o.w))
                if not all(math.isfinite(c) for c in xyz + q):
                    raise ConversionError(
                        path, f"{where} message {i} has a non-finite pose field (position {xyz}, orientation {q})", "Drop or repair that message"
                    )
                why, norm = unit_quat_problem(q, quat_tol)
                if why is not None:
                    raise ConversionError(
                        path, f"{where} message {i} field pose.orientation is a {why}",
                        "Record a unit quaternion (x, y, z, w)" if "zero" in why
                        else "Normalise orientations at the source, or raise --quat-tol if the data is only coarsely rounded",
                    )
                frame = msg.header.frame_id
                if first_frame is None:
                    first_frame = frame
                elif frame != first_frame:
                    raise ConversionError(
                        path, f"{where} message {i} has header.frame_id {frame!r}, earlier messages {first_frame!r}",
                        "One calibration maps one frame; split the bag or transform the poses into one frame first",
                    )
                if t_list and t <= t_list[-1]:
                    field_name = "header.stamp" if time_source == "header" else "receive time"
                    raise ConversionError(
                        path, f"{where} message {i} {field_name} does not increase ({t_list[-1]} ns then {t} ns)",
                        "Pass --time receive to use the bag's receive times, or re-stamp the poses"
                        if time_source == "header"
                        else "Remove duplicate messages, or pass --time header to use the poses' own stamps",
                    )
                t_list.append(t)
                pos_list.append(xyz)
                quat_list.append((q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm))
                i += 1
        except ConversionError:
            raise
        except Exception as e:  # truncated storage surfaces mid-iteration as sqlite/struct/mcap errors
            raise ConversionError(path, f"reading {where} failed after message {i} ({type(e).__name__}: {e})", "The bag is truncated or corrupt; reindex or re-record it") from None
        if i == 0:
            raise ConversionError(path, f"{where} has no messages", "Record at least one pose")
        t_ns = np.asarray(t_list, dtype=np.int64)
        pos = np.asarray(pos_list, dtype=np.float64)
        quat = np.asarray(quat_list, dtype=np.float64)
        notes = ["positions converted from m (ROS REP 103) to mm"]
        scan_png = None
        scan_info: dict[str, Any] | None = None
        if itopic is not None:
            if last_img is None:
                if image_topic != AUTO:
                    raise ConversionError(path, f"topic {itopic} has no messages", "Record the scan, or pass --no-image")
                notes.append(f"image topic {itopic} is empty: no scan written")
            else:
                k, conn, raw = last_img
                iwhere = f"{path}: topic {itopic} message {k}"
                try:
                    img = reader.deserialize(raw, conn.msgtype)
                except Exception as e:
                    raise ConversionError(path, f"topic {itopic} message {k} cannot be deserialised ({e})", "The bag is corrupt; re-record it") from None
                scan_png, note = scan_to_png(bytes(img.data), iwhere)
                scan_info = {"topic": itopic, "message_index": k, "format": str(img.format), "converted": note}
                if note:
                    notes.append(note)
    finally:
        reader.close()
    if meta.sample_id is None:
        meta = MetaOptions(**{**meta.__dict__, "sample_id": path.name if path.is_dir() else path.stem})
    if not calibration.is_identity:
        notes.append(f"calibration applied from {calibration.source}")
    extra = {
        "source": {
            "file": path.name,
            "format": bag_storage(path),
            "pose_topic": ptopic,
            "frame_id": first_frame,
            "time_source": "header.stamp" if time_source == "header" else "receive time",
            "position_unit": "m",
        },
        "scan": scan_info,
        "notes": notes,
    }
    out, warns = write_converted(
        output,
        source=str(path),
        t_ns=t_ns,
        pos_src_mm=pos * MM_PER_M,
        quat_src=quat,
        calibration=calibration,
        meta=meta,
        generator=f"callibench.convert.rosbag {__version__}",
        extra=extra,
        scan_png=scan_png,
        overwrite=overwrite,
        limits=limits,
    )
    return ConversionResult(path=out, n_poses=int(len(t_ns)), notes=notes, warnings=warns)
