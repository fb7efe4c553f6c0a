"""Loading the native kernels must not change the process's floating-point mode.

A shared object linked with -ffast-math carries crtfastmath.o, whose constructor turns on
flush-to-zero / denormals-are-zero for the whole process: every later float computation (the
simulator, the metrics, hypothesis' own float strategies) then silently drops subnormals.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

CODE = """
import numpy as np
from callibench.forward import native
loaded = [n for n in ("scan", "raster") if native.load(n) is not None]
x = (np.array([1e-40], np.float32) * np.float32(1.0))[0]
print(len(loaded), float(x))
"""


def test_kernels_keep_subnormals():
    r = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    n_loaded, x = r.stdout.split()
    if n_loaded == "0":
        pytest.skip("no native kernel could be built here (no C++ compiler)")
    assert float(x) == pytest.approx(1e-40, rel=1e-3), "a kernel switched the process to flush-to-zero"


FALLBACK = """
from callibench.forward import native
native._VARIANTS["raster"] = [["-lcallibench_no_such_library"], ["-fno-math-errno"]]
lib = native.load("raster")
marker = native.library_path("raster", 0).with_name(native.library_path("raster", 0).name + ".failed")
print(lib is not None, native._variant.get("raster"), marker.is_file(), native.reason("raster"))
"""


def test_a_variant_that_does_not_build_falls_back_to_the_next(tmp_path):
    import os

    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", FALLBACK], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    if r.stdout.split()[0] == "False" and "no C++ compiler" in r.stdout:
        pytest.skip("no C++ compiler here")
    loaded, variant, marked = r.stdout.split()[:3]
    assert loaded == "True" and variant == "1" and marked == "True", r.stdout
    # A second process skips the failed variant without compiling it again (the marker), same result.
    r2 = subprocess.run([sys.executable, "-c", FALLBACK], capture_output=True, text=True, timeout=600, env=env)
    assert r2.returncode == 0 and r2.stdout.split()[:3] == ["True", "1", "True"], r2.stdout + r2.stderr
