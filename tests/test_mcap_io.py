"""The CalliTraj MCAP profile: round trips, the plain mcap reader, Foxglove schemas, bad input."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from scipy.spatial.transform import Rotation

from callibench.data import foxglove_schemas as fx
from callibench.data.mcap_io import (
    CallitrajFormatError, Sample, SampleMeta, encode_png, read_meta, read_sample, write_sample,
)
from callibench.trajectory import Trajectory

VALIDATOR = Path(__file__).resolve().parents[2] / "shared" / "tools" / "validate-mcap"


def _sample(n=150, seed=0, with_contact=True):
    rng = np.random.default_rng(seed)
    t = 1.5 + np.arange(n) / 120.0
    pos = np.column_stack([rng.uniform(0, 80, n), rng.uniform(0, 80, n), rng.normal(0, 3, n)])
    quat = Rotation.random(n, random_state=seed).as_quat()
    img = rng.random((256, 256)).astype(np.float32)
    meta = SampleMeta("s-001", "永", "regular", "writer-7", synthetic=True, brush={"bristles": 500}, n_segments=5, generator="test", start_time_ns=1_700_000_000_123_456_789)
    return Sample(Trajectory(t, pos, quat, pos[:, 2] < 0 if with_contact else None), meta, image=img)


def test_round_trip_poses_image_bytes_and_metadata(tmp_path):
    s = _sample()
    p = write_sample(tmp_path / "a.mcap", s)
    r = read_sample(p)
    np.testing.assert_allclose(r.trajectory.pos / 1000, s.trajectory.pos / 1000, atol=1e-9, rtol=0)  # metres
    np.testing.assert_allclose(r.trajectory.t, s.trajectory.t - s.trajectory.t[0], atol=1e-9)
    np.testing.assert_allclose(r.trajectory.quat, s.trajectory.quat, atol=1e-12)
    np.testing.assert_array_equal(r.trajectory.contact, s.trajectory.contact)
    assert r.scan_png == encode_png(s.image)
    # Coverage survives to 8-bit quantisation.
    assert np.abs(r.image - s.image).max() <= 0.5 / 255 + 1e-6
    assert r.meta == s.meta
    # Writing the read sample again stores the identical PNG bytes.
    r2 = read_sample(write_sample(tmp_path / "b.mcap", r))
    assert r2.scan_png == r.scan_png


def test_plain_mcap_reader_sees_foxglove_messages(tmp_path):
    p = write_sample(tmp_path / "a.mcap", _sample(n=10, with_contact=False))
    with open(p, "rb") as f:
        reader = make_reader(f)
        topics = {}
        for schema, channel, message in reader.iter_messages():
            topics.setdefault(channel.topic, []).append(json.loads(message.data))
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        md = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(topics["/brush/pose"]) == 10 and len(topics["/ink/scan"]) == 1
    m0 = topics["/brush/pose"][0]
    assert m0["frame_id"] == "paper" and set(m0["pose"]["orientation"]) == set("xyzw")
    assert md["callitraj"]["synthetic"] == "true" and md["callitraj"]["profile_version"] == "1"


@pytest.mark.skipif(not VALIDATOR.exists() or shutil.which("node") is None, reason="shared/tools/validate-mcap not available")
def test_official_validator_accepts_our_logs(tmp_path):
    p = write_sample(tmp_path / "a.mcap", _sample(n=20))
    out = subprocess.run([str(VALIDATOR), str(p)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert '"/brush/pose":20' in out.stdout and '"/ink/scan":1' in out.stdout


def test_interrupted_write_leaves_no_file_and_keeps_old(tmp_path):
    p = write_sample(tmp_path / "a.mcap", _sample(n=10))
    before = p.read_bytes()
    bad = _sample(n=10)
    bad.image = np.zeros((3, 3, 3))  # encode_png raises inside the write
    with pytest.raises(ValueError):
        write_sample(p, bad)
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["a.mcap"]


def _raw_log(path, poses, *, topic="/brush/pose", schema_name="foxglove.PoseInFrame", metadata=None, frame="paper"):
    """A hand-written MCAP, bypassing our writer, for bad-input cases."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(schema_name, "jsonschema", fx.schema_bytes(fx.POSE_IN_FRAME))
        ch = w.register_channel(topic, "json", sid)
        for i, (ns, p, q) in enumerate(poses):
            msg = {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": frame,
                   "pose": {"position": dict(zip("xyz", p)), "orientation": dict(zip("xyzw", q))}}
            w.add_message(ch, log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
        if metadata is not False:
            base = SampleMeta("x", calligrapher="c").to_record()
            base.update(metadata or {})
            w.add_metadata("callitraj", base)
        w.finish()
    return path


GOOD_Q = (0.0, 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(poses=[(0, (0, 0, 0), GOOD_Q), (10, (0, 0, float("nan")), GOOD_Q)]), "message 1 field 'pose.position.z' is nan"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q), (10, (0, 0, 0), (0, 0, 0, 0))]), "message 1 has a zero quaternion"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q), (10, (0, 0, 0), (0, 0, 0.5, 1))]), "message 1 has a non-unit quaternion"),
        (dict(poses=[(20, (0, 0, 0), GOOD_Q), (20, (0, 0, 0), GOOD_Q)]), "message 1 timestamp does not increase"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q)], topic="/pose"), "missing channel /brush/pose"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q)], schema_name="geometry_msgs/PoseStamped"), "channel /brush/pose has schema 'geometry_msgs/PoseStamped'"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q)], metadata=False), "no 'callitraj' metadata record"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q)], metadata={"profile_version": "7"}), "unknown CalliTraj profile version 7"),
        (dict(poses=[(0, (0, 0, 0), GOOD_Q)], frame="world"), "frame_id 'world'"),
    ],
)
def test_bad_logs_give_clear_errors(tmp_path, kwargs, match):
    p = _raw_log(tmp_path / "bad.mcap", **kwargs)
    with pytest.raises(CallitrajFormatError, match=match) as e:
        read_sample(p)
    assert str(p) in str(e.value)


def test_truncated_and_garbage_files(tmp_path):
    p = write_sample(tmp_path / "a.mcap", _sample(n=50))
    data = p.read_bytes()
    for name, blob in (("trunc.mcap", data[: len(data) // 2]), ("garbage.mcap", b"not an mcap file at all" * 10), ("empty.mcap", b"")):
        q = tmp_path / name
        q.write_bytes(blob)
        with pytest.raises(CallitrajFormatError, match="truncated or corrupt|not finished") as e:
            read_sample(q)
        assert name in str(e.value)
    with pytest.raises(CallitrajFormatError):
        read_meta(tmp_path / "trunc.mcap")
