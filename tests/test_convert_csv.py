"""Motion-capture CSV -> CalliTraj: a known calibration gives hand-derived paper-frame poses; bad rows are named."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from callibench.cli import main
from callibench.data.convert import Calibration, ConversionError, CsvColumns, convert_mocap_csv, read_mocap_csv
from callibench.data.mcap_io import read_sample

S = math.sqrt(0.5)
HEADER = "t,x,y,z,qx,qy,qz,qw"


def write(path, rows, header=HEADER, preamble=""):
    path.write_text(preamble + header + "\n" + "\n".join(rows) + "\n")
    return path


def calib_file(tmp_path):
    # Paper frame = mocap world turned 90 degrees about z, then shifted (10, 20, 0) mm;
    # the tip sits (4, 0, -5) mm from the marker body's origin, in the body's axes.
    f = tmp_path / "calib.json"
    f.write_text(json.dumps({"paper_from_source": {"rotation_xyzw": [0, 0, S, S], "translation_mm": [10, 20, 0]}, "tip_offset_mm": [4, 0, -5]}))
    return f


def test_known_calibration_gives_hand_derived_poses(tmp_path) -> None:
    # Times in ms, positions in m. Row 1: body level at (1, 2, 3) mm. Row 2: body turned
    # 90 degrees about x at the same place. Hand derivation (see test_convert_calibration):
    #   row 1 -> tip (8, 25, -2) mm, orientation Rz90 = (0, 0, s, s)
    #   row 2 -> tip (3, 25, 3) mm, orientation (0.5, 0.5, 0.5, 0.5)
    csv = write(tmp_path / "take.csv", ["1000.0,0.001,0.002,0.003,0,0,0,1", f"1010.5,0.001,0.002,0.003,{S},0,0,{S}"])
    out = tmp_path / "take.mcap"
    r = convert_mocap_csv(csv, out, time_unit="ms", position_unit="m", calibration=Calibration.load(calib_file(tmp_path)))
    assert r.n_poses == 2
    s = read_sample(out)
    np.testing.assert_allclose(s.trajectory.pos, [[8.0, 25.0, -2.0], [3.0, 25.0, 3.0]], atol=1e-9)
    want_q = np.array([[0, 0, S, S], [0.5, 0.5, 0.5, 0.5]])
    assert np.all(np.abs(np.einsum("ij,ij->i", s.trajectory.quat, want_q)) > 1 - 1e-12)
    assert s.meta.start_time_ns == 1_000_000_000
    np.testing.assert_array_equal(np.round(s.trajectory.t * 1e9).astype(np.int64), [0, 10_500_000])
    src = s.meta.extra["source"]
    assert (src["time_unit"], src["position_unit"], s.meta.sample_id) == ("ms", "m", "take")
    assert s.meta.generator.startswith("callibench.convert.mocap_csv ")


def test_named_columns_preamble_and_exact_ns(tmp_path) -> None:
    # A Motive-like export: preamble lines, other column names and order, extra columns, ns epoch times.
    rows = [
        "0,1700000000123456789,0,0.6,0,1.5,-2.5,7,0,0.8",
        "1,1700000000133456790,0,0.6,0,1.5,-2.5,7,x,0.8",
        "2,1700000000143456791,0,0.6,0,1.5,-2.5,7,0,0.8",
    ]
    csv = write(tmp_path / "m.csv", rows, header="Frame,Time,RX,RY,RZ,X,Y,Z,Note,RW", preamble="Format Version,1.23\nTake Name,demo\n")
    cols = CsvColumns(t="Time", x="X", y="Y", z="Z", qx="RX", qy="RY", qz="RZ", qw="RW")
    p = read_mocap_csv(csv, time_unit="ns", position_unit="mm", columns=cols, skip_rows=2)
    np.testing.assert_array_equal(p.t_ns, [1700000000123456789, 1700000000133456790, 1700000000143456791])
    np.testing.assert_allclose(p.pos_mm[0], [1.5, -2.5, 7.0])
    np.testing.assert_allclose(p.quat, np.tile([0, 0.6, 0, 0.8], (3, 1)))


def test_nan_row_names_line_and_drop_counts(tmp_path) -> None:
    rows = ["0.0,0,0,0,0,0,0,1", "0.1,nan,0,0,0,0,0,1", "0.2,0,0,0,0,0,0,1", "0.3,0,,0,0,0,0,1", "0.4,0,0,0,0,0,0,1"]
    csv = write(tmp_path / "n.csv", rows)
    out = tmp_path / "n.mcap"
    with pytest.raises(ConversionError) as e:
        convert_mocap_csv(csv, out, time_unit="s", position_unit="mm")
    assert str(csv) in str(e.value) and "line 3 column 'x' is 'nan', not a finite number" in str(e.value) and "--drop-nonfinite" in str(e.value)
    assert not out.exists()
    r = convert_mocap_csv(csv, out, time_unit="s", position_unit="mm", drop_nonfinite=True)
    assert (r.n_poses, r.n_dropped) == (3, 2)
    s = read_sample(out)
    assert s.meta.extra["source"]["dropped_nonfinite_rows"] == 2 and "lines [3, 5]" in " ".join(s.meta.extra["notes"])


@pytest.mark.parametrize(
    "rows, header, needle",
    [
        (["0.0,0,0,0,0,0,0,1", "0.2,0,0,0,0,0,0,1", "0.1,0,0,0,0,0,0,1"], HEADER, r"line 4 column 't': time does not increase"),
        (["0.0,0,0,0,0,0,0,1", "0.0,0,0,0,0,0,0,1"], HEADER, r"line 3 column 't': time does not increase"),
        (["0.0,0,0,0,0,0,0,1"], "t,x,y,z,qx,qy,qw", r"line 1 \(header\) lacks column 'qz' \(columns present: 't', 'x', 'y', 'z', 'qx', 'qy', 'qw'\)"),
        (["0.0,0,0,0,0,0,0,1", "0.1,0,0,0,0.5,0,0,1"], HEADER, r"line 3: columns \(qx, qy, qz, qw\) hold a non-unit quaternion \(norm 1.11803"),
        (["0.0,0,0,0,0,0,0,0"], HEADER, r"line 2: columns \(qx, qy, qz, qw\) hold a zero quaternion"),
        (["0.0,0,abc,0,0,0,0,1"], HEADER, r"line 2 column 'y' is 'abc', not a number"),
        (["0.0,0,0"], HEADER, r"line 2 has 3 fields"),
    ],
)
def test_bad_csv_named(tmp_path, rows, header, needle) -> None:
    csv = write(tmp_path / "bad.csv", rows, header=header)
    with pytest.raises(ConversionError, match=needle):
        convert_mocap_csv(csv, tmp_path / "bad.mcap", time_unit="s", position_unit="mm")
    assert not (tmp_path / "bad.mcap").exists()


def test_cli_csv(tmp_path, capsys) -> None:
    csv = write(tmp_path / "take7.csv", [f"{i * 0.01:.2f},0.0{i},0.02,0.001,0,0,0,1" for i in range(5)])
    out = tmp_path / "logs"
    rc = main(["convert", "csv", str(csv), "-o", str(out), "--time-unit", "s", "--position-unit", "m", "--calibration", str(calib_file(tmp_path)), "--character", "一"])
    assert rc == 0, capsys.readouterr().err
    s = read_sample(out / "take7.mcap")
    want, _ = Calibration.load(calib_file(tmp_path)).apply(np.array([[10.0 * i, 20.0, 1.0] for i in range(5)]), np.tile([0, 0, 0, 1.0], (5, 1)))
    np.testing.assert_allclose(s.trajectory.pos, want, atol=1e-9)
    assert s.meta.character == "一"
    # Units are not guessed: leaving them out is a usage error.
    with pytest.raises(SystemExit) as e:
        main(["convert", "csv", str(csv), "-o", str(out)])
    assert e.value.code == 2
    bad = write(tmp_path / "bad.csv", ["0,0,0,0,0,0,0,1"], header="time,x,y,z,qx,qy,qz,qw")
    assert main(["convert", "csv", str(bad), "-o", str(out), "--time-unit", "s", "--position-unit", "mm"]) == 2
    err = capsys.readouterr().err
    assert "lacks column 't'" in err and "--time-col" in err
    assert main(["convert", "csv", str(bad), "-o", str(out / "x.mcap"), "--time-unit", "s", "--position-unit", "mm", "--time-col", "time"]) == 0


def test_script_wrapper(tmp_path) -> None:
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "convert_mocap_csv.py"
    csv = write(tmp_path / "s.csv", ["0,1,2,3,0,0,0,1", "0.5,1,2,4,0,0,0,1"])
    p = subprocess.run(
        [sys.executable, str(script), str(csv), "-o", str(tmp_path / "s.mcap"), "--time-unit", "s", "--position-unit", "mm"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 0, p.stderr
    np.testing.assert_allclose(read_sample(tmp_path / "s.mcap").trajectory.pos, [[1, 2, 3], [1, 2, 4]], atol=1e-9)
