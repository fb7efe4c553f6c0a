"""Shared fixture factories: a tiny brush, the demo root, a tiny script set.

Built once per session where the test does not write into them; tests that modify data copy
it first.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

# CLI runs in tests stay in one process unless a test asks for --workers (callibench.eval.pool).
os.environ.setdefault("CALLIBENCH_WORKERS", "1")


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (tiny models gain nothing from more, and CPU-side numbers stay
    the same on any machine); the previous thread count is restored after."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def tiny_brush():
    """A 48-bristle brush (10 particles each, 2 kinematic): /s renders in well under a second."""
    from callibench.sim import BrushParams

    return BrushParams(n_bristles=48, n_particles=10, n_kinematic=2)


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory) -> Path:
    """The 15-log synthetic demo root (callibench.data.demo), written once per session; read-only use."""
    from callibench.data.demo import write_demo_root

    return write_demo_root(tmp_path_factory.mktemp("demo-root") / "demo")


@pytest.fixture
def prepared_font_data() -> None:
    """Skip unless ``callibench data prepare`` has run: the stroke data and the script test sets (whose
    characters every training pool keeps out) are in the data folder."""
    from callibench.data.fontdata import stroke_data_chars, test_characters

    try:
        if not stroke_data_chars() or not test_characters():
            raise FileNotFoundError
    except (FileNotFoundError, OSError):
        pytest.skip("font data not prepared (run `callibench data prepare`)")


@pytest.fixture
def make_script_set(tmp_path):
    """Factory: ``make_script_set(script="regular", n=4)`` -> a font data dir holding the first ``n``
    samples of that prepared script set (skips when ``callibench data prepare`` has not run)."""
    import pandas as pd

    from callibench.config import data_dir

    def make(script: str = "regular", n: int = 4) -> Path:
        src = data_dir() / "sets" / script
        if not (src / "index.csv").is_file():
            pytest.skip(f"no prepared {script} set under {src.parent} (run `callibench data prepare`)")
        dst_root = tmp_path / f"fontdata-{script}-{n}"
        dst = dst_root / "sets" / script
        dst.mkdir(parents=True)
        df = pd.read_csv(src / "index.csv", dtype={"char": str}).head(n)
        for f in df["file"]:
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src / f, dst / f)
        df.to_csv(dst / "index.csv", index=False)
        return dst_root

    return make
