"""A normal (non-editable) wheel install maps baselines/ under callibench, with no bare module."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(REPO)],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode == 0, r.stderr
    # Deprecated licence tables and undeclared data folders print pages of warnings on every
    # install; the packaging must stay clean.
    assert "BuildBackendWarning" not in r.stdout + r.stderr, r.stdout + r.stderr
    (whl,) = out.glob("callibench-*.whl")
    return whl


def test_wheel_layout(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert "callibench/baselines/__init__.py" in names
    assert not any(n.startswith("baselines/") for n in names)
    assert "callibench/data/mcap_io.py" in names
    assert "callibench/assets/enc/model.safetensors" in names
    # The forward model compiles its native kernels from sources shipped beside it.
    assert "callibench/forward/raster_kernel.cpp" in names
    assert any(n.endswith("dist-info/licenses/LICENSE") for n in names)
    ep = next(n for n in names if n.endswith("entry_points.txt"))
    assert "callibench = callibench.cli:main" in zipfile.ZipFile(wheel).read(ep).decode()


def test_wheel_install_imports_baselines(wheel, tmp_path):
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not (target / "baselines").exists()
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import callibench, callibench.baselines, importlib.util;"
        "assert callibench.__file__.startswith(sys.argv[1]), callibench.__file__;"
        "assert callibench.baselines.__file__.startswith(sys.argv[1]);"
        "print(importlib.util.find_spec('baselines'))"
    )
    r = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "None"
