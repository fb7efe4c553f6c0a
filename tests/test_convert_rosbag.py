"""ROS 2 (sqlite3, mcap) and ROS 1 bags written with rosbags' own writers -> CalliTraj logs -> every pose back."""

from __future__ import annotations

import io
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from callibench.cli import main
from callibench.data.convert import Calibration, ConversionError, MetaOptions, convert_rosbag
from callibench.data.mcap_io import read_sample

N = 40
T0_NS = 1_700_000_000_123_456_789  # an epoch-like start: ns precision must survive


def poses(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Header stamps (N,) ns with irregular spacing, positions (N, 3) m, unit quaternions (N, 4)."""
    rng = np.random.default_rng(seed)
    stamps = T0_NS + np.cumsum(rng.integers(1_000_000, 20_000_000, size=N))
    pos_m = rng.uniform(0.0, 0.07, size=(N, 3))  # inside the 80 mm cell (and its margin after the test calibrations)
    quat = Rotation.random(N, random_state=seed).as_quat()
    return stamps.astype(np.int64), pos_m, quat


def png_l(value: int = 200) -> bytes:
    a = np.full((256, 256), value, dtype=np.uint8)
    a[64:192, 96:160] = 10
    buf = io.BytesIO()
    Image.fromarray(a, mode="L").save(buf, format="PNG")
    return buf.getvalue()


def jpeg_rgb() -> bytes:
    a = np.zeros((256, 256, 3), dtype=np.uint8)
    a[...] = (230, 220, 210)
    buf = io.BytesIO()
    Image.fromarray(a, mode="RGB").save(buf, format="JPEG")
    return buf.getvalue()


def write_bag(
    path: Path,
    kind: str,
    *,
    stamps: np.ndarray,
    pos_m: np.ndarray,
    quat: np.ndarray,
    pose_topics: tuple[str, ...] = ("/brush/pose",),
    images: tuple[bytes, ...] = (),
    image_format: str = "png",
    recv_offset_ns: int = 5_000,
    frame_ids: list[str] | None = None,
) -> Path:
    """Write a real bag with rosbags' writers: kind is 'sqlite3', 'mcap' (ROS 2) or 'ros1'."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    PoseStamped, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    Point, Quaternion = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    CompressedImage = T["sensor_msgs/msg/CompressedImage"]
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    def header(ns: int, frame: str, i: int):
        stamp = Time(sec=int(ns) // 1_000_000_000, nanosec=int(ns) % 1_000_000_000)
        return Header(seq=i, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    if ros1:
        from rosbags.rosbag1 import Writer as W1

        path = path.with_suffix(".bag")
        writer = W1(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP)
    with writer as w:
        conns = [w.add_connection(t, PoseStamped.__msgtype__, typestore=ts) for t in pose_topics]
        ic = w.add_connection("/camera/scan", CompressedImage.__msgtype__, typestore=ts) if images else None
        for i in range(len(stamps)):
            frame = frame_ids[i] if frame_ids else "world"
            m = PoseStamped(
                header=header(stamps[i], frame, i),
                pose=Pose(position=Point(x=float(pos_m[i, 0]), y=float(pos_m[i, 1]), z=float(pos_m[i, 2])),
                          orientation=Quaternion(x=float(quat[i, 0]), y=float(quat[i, 1]), z=float(quat[i, 2]), w=float(quat[i, 3]))),
            )
            for c in conns:
                w.write(c, int(stamps[i]) + recv_offset_ns + i, ser(m, PoseStamped.__msgtype__))
        for k, data in enumerate(images):
            m = CompressedImage(header=header(int(stamps[-1]) + k, "camera", k), format=image_format, data=np.frombuffer(data, dtype=np.uint8))
            w.write(ic, int(stamps[-1]) + 1_000_000 + k, ser(m, CompressedImage.__msgtype__))
    return path


def assert_same_poses(sample, stamps: np.ndarray, pos_mm: np.ndarray, quat: np.ndarray) -> None:
    tr = sample.trajectory
    got_ns = sample.meta.start_time_ns + np.round(tr.t * 1e9).astype(np.int64)
    assert np.array_equal(got_ns, stamps), "timestamps differ"
    assert np.max(np.abs(tr.pos - pos_mm)) < 1e-6, "positions differ by more than 1e-9 m"
    # q and -q are one rotation; the reader makes signs continuous.
    dots = np.abs(np.einsum("ij,ij->i", tr.quat, quat))
    assert np.all(dots > 1 - 1e-12)


KINDS = ["sqlite3", "mcap", "ros1"]


@pytest.mark.parametrize("kind", KINDS)
def test_bag_round_trip_every_pose(tmp_path, kind) -> None:
    stamps, pos_m, quat = poses(1)
    scan = png_l()
    bag = write_bag(tmp_path / f"bag_{kind}", kind, stamps=stamps, pos_m=pos_m, quat=quat, images=(png_l(90), scan))
    out = tmp_path / "out.mcap"
    r = convert_rosbag(bag, out, meta=MetaOptions(character="永", script="regular", calligrapher="c01"))
    assert r.n_poses == N
    s = read_sample(out)
    assert_same_poses(s, stamps, pos_m * 1000.0, quat)
    assert s.scan_png == scan  # the last image, an 8-bit grayscale PNG, byte for byte
    assert s.image is not None and s.image.shape == (256, 256)
    m = s.meta
    assert (m.sample_id, m.character, m.script, m.calligrapher, m.synthetic) == (bag.stem if kind == "ros1" else bag.name, "永", "regular", "c01", False)
    assert m.generator.startswith("callibench.convert.rosbag ")
    src = m.extra["source"]
    assert src["format"] == {"sqlite3": "rosbag2-sqlite3", "mcap": "rosbag2-mcap", "ros1": "rosbag1"}[kind]
    assert (src["pose_topic"], src["frame_id"], src["time_source"]) == ("/brush/pose", "world", "header.stamp")
    assert m.extra["scan"]["converted"] is None


def test_bare_storage_file_and_receive_time(tmp_path) -> None:
    stamps, pos_m, quat = poses(2)
    bag = write_bag(tmp_path / "b", "sqlite3", stamps=stamps, pos_m=pos_m, quat=quat, recv_offset_ns=777)
    db3 = next(bag.glob("*.db3"))
    out = tmp_path / "o.mcap"
    convert_rosbag(db3, out, time_source="receive")
    recv = stamps + 777 + np.arange(N)
    assert_same_poses(read_sample(out), recv, pos_m * 1000.0, quat)


def test_jpeg_colour_scan_becomes_grayscale_png(tmp_path) -> None:
    stamps, pos_m, quat = poses(3)
    bag = write_bag(tmp_path / "b", "mcap", stamps=stamps, pos_m=pos_m, quat=quat, images=(jpeg_rgb(),), image_format="rgb8; jpeg compressed bgr8")
    out = tmp_path / "o.mcap"
    r = convert_rosbag(bag, out)
    s = read_sample(out)
    assert Image.open(io.BytesIO(s.scan_png)).mode == "L"
    assert "JPEG mode RGB" in s.meta.extra["scan"]["converted"] and any("grayscale PNG" in n for n in r.notes)
    # Paper at ~ (230, 220, 210): luma ~ 222 -> coverage ~ 0.13, no ink.
    assert 0.05 < float(s.image.mean()) < 0.2


def test_calibration_applied_to_bag(tmp_path) -> None:
    stamps, pos_m, quat = poses(4)
    bag = write_bag(tmp_path / "b", "mcap", stamps=stamps, pos_m=pos_m, quat=quat)
    c = Calibration(rotation_xyzw=(0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), translation_mm=(10.0, 20.0, 0.0), tip_offset_mm=(4.0, 0.0, -5.0))
    out = tmp_path / "o.mcap"
    convert_rosbag(bag, out, calibration=c)
    want_p, want_q = c.apply(pos_m * 1000.0, quat)
    assert_same_poses(read_sample(out), stamps, want_p, want_q)
    assert read_sample(out).meta.extra["calibration"]["tip_offset_mm"] == [4.0, 0.0, -5.0]


def test_two_pose_topics_need_choice(tmp_path) -> None:
    stamps, pos_m, quat = poses(5)
    bag = write_bag(tmp_path / "b", "sqlite3", stamps=stamps, pos_m=pos_m, quat=quat, pose_topics=("/a", "/b"))
    with pytest.raises(ConversionError, match=r"2 topics carry geometry_msgs/msg/PoseStamped: /a, /b.*--pose-topic"):
        convert_rosbag(bag, tmp_path / "o.mcap")
    convert_rosbag(bag, tmp_path / "o.mcap", pose_topic="/b")
    assert read_sample(tmp_path / "o.mcap").meta.extra["source"]["pose_topic"] == "/b"


def test_bag_without_pose_topic_lists_topics(tmp_path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    String = ts.types["std_msgs/msg/String"]
    bag = tmp_path / "nopose"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/chatter", String.__msgtype__, typestore=ts)
        w.write(c, 1, ts.serialize_cdr(String(data="hi"), String.__msgtype__))
    out = tmp_path / "o.mcap"
    with pytest.raises(ConversionError) as e:
        convert_rosbag(bag, out)
    msg = str(e.value)
    assert str(bag) in msg and "no geometry_msgs/msg/PoseStamped topic" in msg and "/chatter [std_msgs/msg/String]" in msg
    with pytest.raises(ConversionError, match=r"no topic '/pose' in the bag \(topics: /chatter"):
        convert_rosbag(bag, out, pose_topic="/pose")
    assert not out.exists()


def _bad(tmp_path, edit, kind="mcap"):
    stamps, pos_m, quat = poses(6)
    edit(stamps, pos_m, quat)
    return write_bag(tmp_path / "bad", kind, stamps=stamps, pos_m=pos_m, quat=quat)


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda s, p, q: s.__setitem__(7, s[6]), r"topic /brush/pose message 7 header.stamp does not increase.*--time receive"),
        (lambda s, p, q: q.__setitem__(3, 0.0), r"message 3 field pose.orientation is a zero quaternion"),
        (lambda s, p, q: q.__setitem__(4, q[4] * 1.1), r"message 4 field pose.orientation is a non-unit quaternion"),
        (lambda s, p, q: p.__setitem__((5, 1), np.nan), r"message 5 has a non-finite pose field"),
    ],
)
def test_bad_bag_messages_named(tmp_path, edit, needle) -> None:
    bag = _bad(tmp_path, edit)
    out = tmp_path / "o.mcap"
    with pytest.raises(ConversionError, match=needle):
        convert_rosbag(bag, out)
    assert not out.exists() and not list(tmp_path.glob(".o.mcap*"))  # no half file, no temp left


def test_mixed_frames_and_corrupt_bag(tmp_path) -> None:
    stamps, pos_m, quat = poses(7)
    frames = ["world"] * N
    frames[9] = "map"
    bag = write_bag(tmp_path / "b", "ros1", stamps=stamps, pos_m=pos_m, quat=quat, frame_ids=frames)
    with pytest.raises(ConversionError, match="message 9 has header.frame_id 'map'"):
        convert_rosbag(bag, tmp_path / "o.mcap")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(bag.read_bytes()[:300])
    with pytest.raises(ConversionError, match=r"broken.bag: (not a readable ROS bag|reading topic)"):
        convert_rosbag(broken, tmp_path / "o.mcap")


def test_cli_rosbag(tmp_path, capsys) -> None:
    stamps, pos_m, quat = poses(8)
    bag = write_bag(tmp_path / "session1", "sqlite3", stamps=stamps, pos_m=pos_m, quat=quat, images=(png_l(),))
    calib = tmp_path / "calib.json"
    calib.write_text('{"paper_from_source": {"translation_mm": [1, 2, 3]}}')
    outdir = tmp_path / "logs"
    rc = main(["convert", "rosbag", str(bag), "-o", str(outdir), "--calligrapher", "w7", "--calibration", str(calib), "--tip-offset-mm", "0", "0", "-10"])
    assert rc == 0, capsys.readouterr().err
    assert "wrote" in capsys.readouterr().out
    s = read_sample(outdir / "session1.mcap")
    want_p, want_q = Calibration(translation_mm=(1, 2, 3), tip_offset_mm=(0, 0, -10)).apply(pos_m * 1000, quat)
    assert_same_poses(s, stamps, want_p, want_q)
    assert s.meta.calligrapher == "w7"
    # Existing output is not replaced without --overwrite; a bag without poses gives one error line.
    assert main(["convert", "rosbag", str(bag), "-o", str(outdir)]) == 2
    assert "exists already" in capsys.readouterr().err
    assert main(["convert", "rosbag", str(tmp_path / "missing"), "-o", str(outdir)]) == 2
    assert "no such bag" in capsys.readouterr().err


VALIDATE = Path(__file__).resolve().parents[1].parent / "shared" / "tools" / "validate-mcap"


@pytest.mark.slow
@pytest.mark.skipif(not VALIDATE.exists() or shutil.which("node") is None, reason="../shared/tools/validate-mcap or node not available")
def test_converted_log_validates_against_foxglove_schemas(tmp_path) -> None:
    stamps, pos_m, quat = poses(9)
    bag = write_bag(tmp_path / "b", "mcap", stamps=stamps, pos_m=pos_m, quat=quat, images=(jpeg_rgb(),))
    out = tmp_path / "o.mcap"
    convert_rosbag(bag, out)
    p = subprocess.run([str(VALIDATE), str(out)], capture_output=True, text=True, timeout=300, env={**os.environ})
    if p.returncode == 2 and "could not install" in p.stderr:
        pytest.skip("validate-mcap could not install its npm packages (offline)")
    assert p.returncode == 0, p.stdout + p.stderr
    assert '"/brush/pose":40' in p.stdout and '"/ink/scan":1' in p.stdout


def test_cli_several_bags_reports_each_failure(tmp_path, capsys) -> None:
    stamps, pos_m, quat = poses(10)
    good = write_bag(tmp_path / "good", "mcap", stamps=stamps, pos_m=pos_m, quat=quat)
    stamps[3] = stamps[2]
    bad = write_bag(tmp_path / "bad", "ros1", stamps=stamps, pos_m=pos_m, quat=quat)
    out = tmp_path / "logs"
    assert main(["convert", "rosbag", str(bad), str(good), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.bag: topic /brush/pose message 3 header.stamp does not increase" in err and "1 of 2 inputs failed" in err
    assert sorted(p.name for p in out.iterdir()) == ["good.mcap"]
    with pytest.raises(ConversionError, match=r"topic '/brush/pose' carries geometry_msgs/msg/PoseStamped, not sensor_msgs/msg/CompressedImage"):
        convert_rosbag(good, tmp_path / "x.mcap", image_topic="/brush/pose")
