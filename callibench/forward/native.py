"""Build and load the forward model's native CPU kernels (``*_kernel.cpp`` beside this file).

A kernel is compiled on first use with the system C++ compiler (``$CXX``, else ``g++`` or ``c++``;
flags ``-O3 -march=native -fopenmp``) into ``$XDG_CACHE_HOME/callibench`` (default
``~/.cache/callibench``), named by a hash of its source and the flags, and loaded with ctypes. The
shared object is written to a temporary name and renamed, so concurrent first uses are safe. A
kernel may list several flag variants, tried in order (both kernels first with glibc's vector math
library, libmvec, then without it); the first that builds is used, and a variant that failed to
build is remembered (``<library>.failed`` beside it) instead of being recompiled by every process
(delete the marker to retry). Where no compiler works,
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
# Vector math. exp / log / log1p inside the kernels' SIMD loops (the scan's exp(delta A), the raster
# kernel's sigmoid and log1p) vectorise only where the compiler knows SIMD variants of them: glibc's
# libmvec (glibc >= 2.35 on x86-64) has them, but math.h declares them only under -ffast-math. The
# variant "@mvec" therefore pre-includes the declarations below (``-include``, written beside the cache)
# and links -lmvec; -fno-math-errno lets the calls vectorise. Where that does not build (another libc),
# the next variant builds the same source with scalar calls. The kernels' sources are unchanged by it.
_MVEC = "@mvec"
_MVEC_DECLS = """#include <math.h>
#ifdef __cplusplus
extern "C" {
#endif
#pragma omp declare simd notinbranch
float expf(float);
#pragma omp declare simd notinbranch
double exp(double);
#pragma omp declare simd notinbranch
float logf(float);
#pragma omp declare simd notinbranch
double log(double);
#pragma omp declare simd notinbranch
float log1pf(float);
#pragma omp declare simd notinbranch
double log1p(double);
#ifdef __cplusplus
}
#endif
"""
_SCAN = ["-fno-math-errno", "-fno-trapping-math", "-fno-signed-zeros", "-fassociative-math"]
_VARIANTS = {
    "scan": [_SCAN + [_MVEC], _SCAN],
    "raster": [["-fno-math-errno", _MVEC], ["-fno-math-errno"]],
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
    flags = _variants(name)[variant]
    extra = _MVEC_DECLS if _MVEC in flags else ""
    key = hashlib.sha256(src.read_bytes() + " ".join(_FLAGS + flags).encode() + extra.encode()).hexdigest()[:16]
    return _cache_dir() / f"{name}_kernel-{key}.so"


def _cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "callibench"


def _expand(flags: list[str], tmpdir: str) -> tuple[list[str], list[str]]:
    """(compiler options, libraries) of a flag variant, "@mvec" expanded to its header and library."""
    opts, libs = [], []
    for f in flags:
        if f == _MVEC:
            header = Path(tmpdir) / "mvec_simd_decls.h"
            header.write_text(_MVEC_DECLS)
            opts += ["-include", str(header)]
            libs.append("-lmvec")
        elif f.startswith("-l"):
            libs.append(f)  # libraries after the source, as the linker resolves them in order
        else:
            opts.append(f)
    return opts, libs


def _build_variant(name: str, variant: int) -> ctypes.CDLL:
    src = Path(__file__).with_name(f"{name}_kernel.cpp")
    so = library_path(name, variant)
    failed = so.with_name(so.name + ".failed")
    if not so.is_file() and failed.is_file():
        raise RuntimeError(f"an earlier build failed ({failed}): {failed.read_text(errors='replace')[-500:]}")
    if not so.is_file():
        cxx = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
        if cxx is None:
            raise RuntimeError("no C++ compiler (g++ or c++) on PATH")
        so.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{name}_kernel-", suffix=".so", dir=so.parent)
        os.close(fd)
        try:
            with tempfile.TemporaryDirectory(dir=so.parent) as work:
                opts, libs = _expand(_variants(name)[variant], work)
                p = subprocess.run([cxx, *_FLAGS, *opts, "-o", tmp, str(src), *libs], capture_output=True, text=True,
                                   timeout=300)
            if p.returncode != 0:
                if variant + 1 < len(_variants(name)):  # a later variant may build: remember this failure
                    failed.write_text(p.stderr.strip()[-2000:] or f"exit status {p.returncode}")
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
