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
