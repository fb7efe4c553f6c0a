"""Build and load the forward model's native CPU kernels (``*_kernel.cpp`` beside this file).

A kernel is compiled on first use with the system C++ compiler (``$CXX``, else ``g++`` or ``c++``;
flags ``-O3 -march=native -fopenmp``) into ``$XDG_CACHE_HOME/callibench`` (default
``~/.cache/callibench``), named by a hash of its source and the flags, and loaded with ctypes. The
shared object is written to a temporary name and renamed, so concurrent first uses are safe. A
kernel may list several flag variants, tried in order (the raster kernel first with glibc's vector
math library, libmvec, then without it); the first that builds is used. Where no compiler works,
:func:`load` returns None with the reason from :func:`reason`, and callers fall back to their torch
implementations; ``CALLIBENCH_NATIVE=0`` forces that fallback.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

__all__ = ["load", "reason", "library_path"]

_FLAGS = ["-O3", "-march=native", "-fopenmp", "-shared", "-fPIC", "-std=c++17"]
# Per-kernel extra flags. Not -ffast-math: linked into a shared object, gcc adds crtfastmath.o,
# whose constructor sets flush-to-zero / denormals-are-zero for the whole process when the kernel
# is loaded, changing every other float computation in it (the simulator, the metrics). The scan
# has no infinities or NaNs, so reassociation alone (vectorised sums) is safe there.
# The raster kernel's per-row coverage loop calls exp and log1p: with libmvec (glibc >= 2.35 on x86-64,
# CB_MVEC declares its vector variants) and -fno-math-errno (no errno, so the calls vectorise) they run
# 4-8 lanes at a time; otherwise (another libc) the same source builds with scalar calls.
_VARIANTS = {
    "scan": [["-fno-math-errno", "-fno-trapping-math", "-fno-signed-zeros", "-fassociative-math"]],
    "raster": [["-fno-math-errno", "-DCB_MVEC", "-lmvec"], ["-fno-math-errno"]],
}
_loaded: dict[str, ctypes.CDLL | None] = {}
_reasons: dict[str, str] = {}
_variant: dict[str, int] = {}


def _variants(name: str) -> list[list[str]]:
    return _VARIANTS.get(name, [[]])


def library_path(name: str, variant: int | None = None) -> Path:
    """Where kernel ``name`` (``<name>_kernel.cpp``) built with flag variant ``variant`` is cached, keyed
    by a hash of source and flags (None: the variant that loaded, else the first)."""
    if variant is None:
        variant = _variant.get(name, 0)
    src = Path(__file__).with_name(f"{name}_kernel.cpp")
    key = hashlib.sha256(src.read_bytes() + " ".join(_FLAGS + _variants(name)[variant]).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "callibench"
    return cache / f"{name}_kernel-{key}.so"


def _build_variant(name: str, variant: int) -> ctypes.CDLL:
    src = Path(__file__).with_name(f"{name}_kernel.cpp")
    so = library_path(name, variant)
    if not so.is_file():
        cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
        if cxx is None:
            raise RuntimeError("no C++ compiler (g++ or c++) on PATH")
        so.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{name}_kernel-", suffix=".so", dir=so.parent)
        os.close(fd)
        try:
            # Libraries (-l...) after the source, as the linker resolves them in order.
            flags = _variants(name)[variant]
            opts = [f for f in flags if not f.startswith("-l")]
            libs = [f for f in flags if f.startswith("-l")]
            p = subprocess.run([cxx, *_FLAGS, *opts, "-o", tmp, str(src), *libs], capture_output=True, text=True,
                               timeout=300)
            if p.returncode != 0:
                raise RuntimeError(f"{cxx} failed on {src.name}: {p.stderr.strip()[-500:]}")
            os.replace(tmp, so)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return ctypes.CDLL(str(so))


def _build(name: str) -> ctypes.CDLL:
    """The first flag variant of ``name`` that builds and loads (the last one's error if none does)."""
    err: Exception | None = None
    for v in range(len(_variants(name))):
        try:
            lib = _build_variant(name, v)
            _variant[name] = v
            return lib
        except (OSError, RuntimeError, subprocess.TimeoutExpired) as e:
            err = e
    assert err is not None
    raise err


def load(name: str) -> ctypes.CDLL | None:
    """The loaded kernel library ``name`` (built on first use), or None where it cannot be built."""
    if name not in _loaded:
        if os.environ.get("CALLIBENCH_NATIVE", "1") == "0":
            _loaded[name], _reasons[name] = None, "disabled by CALLIBENCH_NATIVE=0"
        else:
            try:
                _loaded[name] = _build(name)
            except (OSError, RuntimeError, subprocess.TimeoutExpired) as e:
                _loaded[name], _reasons[name] = None, str(e)
    return _loaded[name]


def reason(name: str) -> str | None:
    """Why :func:`load` gave None for ``name`` (None if it loaded or was not asked yet)."""
    return _reasons.get(name)
