"""Method registry: built-ins, lazy import, did-you-mean, the skeleton method, a third-party wheel."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from callibench.canvas import Canvas
from callibench.methods import UnknownMethodError, available_methods, check_prediction, get_method
from callibench.baselines.skeleton.method import skeleton_centerline
from callibench.protocols import render_centerline
from callibench.trajectory import Centerline, Trajectory

CANVAS = Canvas(80.0, 256)
REPO = Path(__file__).resolve().parents[1]


def test_builtins_listed_and_imported_lazily():
    code = ("import sys; import callibench.methods as m; names = list(m.available_methods());"
            "assert 'callibench.baselines.skeleton.method' not in sys.modules;"
            "m.get_method('skeleton'); assert 'callibench.baselines.skeleton.method' in sys.modules; print(names)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert "'oracle'" in out.stdout and "'skeleton'" in out.stdout
    assert available_methods()["oracle"].source == "builtin"
    o = get_method("oracle")
    assert o.uses_reference and o.output == "6dof"
    s = get_method("skeleton")
    assert not s.uses_reference and s.output == "centerline"


def test_unknown_method_suggests_close_names():
    with pytest.raises(UnknownMethodError, match="did you mean 'skeleton'"):
        get_method("skeletn")
    with pytest.raises(UnknownMethodError, match="registered: oracle, skeleton"):
        get_method("zzzzzz")


def test_check_prediction_kinds():
    tr = Trajectory([0.0, 1.0], np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(ValueError, match="declared output 'centerline'"):
        check_prediction(tr, "centerline")
    with pytest.raises(ValueError, match="empty centerline"):
        check_prediction(Centerline([], []), "centerline")
    with pytest.raises(ValueError, match="empty trajectory"):
        check_prediction(Trajectory([0.0], np.zeros((1, 3)), [[0, 0, 0, 1.0]]), "6dof")
    assert check_prediction(tr, "6dof") is tr


def test_skeleton_recovers_a_straight_stroke():
    w = 3.0
    ref = Centerline([np.array([[15.0, 40.0], [65.0, 40.0]])], [np.array([w, w])])
    img = render_centerline(ref, CANVAS)
    cl = skeleton_centerline(img, CANVAS)
    assert len(cl) == 1
    pts, widths = cl.strokes[0], cl.widths[0]
    assert pts[0, 0] < pts[-1, 0]  # written left to right
    assert np.abs(pts[:, 1] - 40.0).max() < CANVAS.mm_per_px
    inner = widths[len(widths) // 4: -len(widths) // 4]
    assert np.abs(np.median(inner) - w) <= CANVAS.mm_per_px


def test_skeleton_breaks_a_cross_at_its_junction_in_writing_order():
    ref = Centerline([np.array([[10.0, 44.0], [70.0, 44.0]]), np.array([[40.0, 72.0], [40.0, 8.0]])],
                     [np.array([2.5, 2.5]), np.array([2.5, 2.5])])
    cl = skeleton_centerline(render_centerline(ref, CANVAS), CANVAS)
    assert len(cl) == 4  # four arms meeting at the junction
    starts = np.array([s[0] for s in cl.strokes])
    assert starts[0, 1] == starts[:, 1].max()  # the top arm comes first
    for s in cl.strokes:
        d = s[-1] - s[0]
        assert (d[1] < 0) if abs(d[1]) > abs(d[0]) else (d[0] > 0)  # top-down or left-right
    assert skeleton_centerline(CANVAS.blank(), CANVAS).strokes == []


def test_third_party_method_from_a_wheel(tmp_path):
    pkg = tmp_path / "src"
    (pkg / "tinymethod").mkdir(parents=True)
    (pkg / "tinymethod" / "__init__.py").write_text(textwrap.dedent('''
        import numpy as np
        from callibench.methods import Method
        from callibench.trajectory import Centerline

        class Line(Method):
            name = "tiny-line"
            version = "7"
            output = "centerline"

            def predict(self, image, canvas, *, sample_id):
                s = canvas.size_mm
                return Centerline([np.array([[0.2 * s, 0.5 * s], [0.8 * s, 0.5 * s]])], [np.array([2.0, 2.0])])
    '''))
    (pkg / "pyproject.toml").write_text(textwrap.dedent('''
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "tinymethod"
        version = "0.1"

        [project.entry-points."callibench.methods"]
        tiny-line = "tinymethod:Line"

        [tool.setuptools]
        packages = ["tinymethod"]
    '''))
    wheels, target = tmp_path / "wheels", tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    env = dict(os.environ, PIP_NO_INDEX="1")
    subprocess.run(pip + ["wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(pkg)], check=True, env=env, cwd=tmp_path)
    (whl,) = wheels.glob("tinymethod-*.whl")
    subprocess.run(pip + ["install", "--no-deps", "--target", str(target), str(whl)], check=True, env=env, cwd=tmp_path)

    # Evaluate it through the registry in a fresh interpreter with the target on sys.path.
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    from PIL import Image

    a = np.full((60, 90), 255, np.uint8)
    a[28:33, 10:80] = 0
    Image.fromarray(a).save(imgs / "line.png")
    out = tmp_path / "res.jsonl"
    code = textwrap.dedent(f'''
        import sys
        sys.path.insert(0, {str(target)!r})
        from callibench.cli import main
        sys.exit(main(["evaluate", "--method", "tiny-line", "--split", {str(imgs)!r}, "--protocol", "m",
                       "--out", {str(out)!r}, "--quiet"]))
    ''')
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["method"] == "tiny-line" and row["method_version"] == "7" and row["failure"] is None
    assert 0.1 < row["metrics"]["iou"] < 1.0 and row["sample_meta"]["polarity"] == "dark-on-light"
    listing = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(target)!r});"
                              "from callibench.cli import main; main(['methods'])"], capture_output=True, text=True, cwd=REPO)
    assert "tiny-line" in listing.stdout and "entry-point:tinymethod" in listing.stdout
