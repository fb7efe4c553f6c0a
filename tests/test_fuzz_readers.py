"""Property-based fuzzing of the MCAP reader, the CSV converter and the bag converter (issue 14).

Each drawn case comes from tests/fuzzkit.py with a verdict from the documented rules; the
property: the outcome is the package's own error or a correct acceptance, never a traceback
and never silent wrong data. The fast runs keep `make test` short; `pytest -m fuzz` runs the
same properties for many more examples (CALLIBENCH_FUZZ_EXAMPLES, default 5000).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzzkit as fk

FAST = settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
LONG = settings(max_examples=int(os.environ.get("CALLIBENCH_FUZZ_EXAMPLES", "5000")), deadline=None,
                suppress_health_check=list(HealthCheck))


def _check(case: fk.Case) -> None:
    with tempfile.TemporaryDirectory() as d:
        cat, detail = fk.outcome(case, Path(d))
    assert cat in ("ok", "clean error"), f"{case.name} ({case.verdict}): {cat}: {detail}"


_TMP = Path(tempfile.mkdtemp(prefix="fuzz-base-"))


def _mcap(seed: int) -> None:
    rng = np.random.default_rng(seed)
    _check(fk.mcap_byte_case(rng, _TMP, seed) if rng.random() < 0.6 else fk.mcap_struct_case(rng, _TMP, seed))


def _csv(seed: int) -> None:
    _check(fk.csv_case(np.random.default_rng(seed), seed))


def _bag(seed: int) -> None:
    _check(fk.bag_case(np.random.default_rng(seed), seed, _TMP))


SEEDS = st.integers(0, 2**32 - 1)


@FAST
@given(SEEDS)
def test_mcap_reader_never_crashes_or_lies(seed: int) -> None:
    _mcap(seed)


@FAST
@given(SEEDS)
def test_csv_converter_never_crashes_or_lies(seed: int) -> None:
    _csv(seed)


@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(SEEDS)
def test_bag_converter_never_crashes_or_lies(seed: int) -> None:
    _bag(seed)


@FAST
@given(st.text(max_size=30))
def test_csv_any_cell_text_is_refused_or_read_exactly(cell: str) -> None:
    """Any text in a position cell: a clean error, or the float Python reads from it, in mm."""
    from callibench.data.convert import ConversionError

    text, rel, pos, quat = fk.csv_text()
    lines = text.splitlines()
    cells = lines[3].split(",")
    cells[1] = cell.replace(",", "").replace("\n", "").replace("\r", "").replace('"', "")
    lines[3] = ",".join(cells)
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "c.csv"
        src.write_text("\n".join(lines) + "\n", encoding="utf-8")
        try:
            r = fk._convert_csv(src, Path(d) / "c.mcap")
        except ConversionError:
            return
        from callibench.data.mcap_io import read_sample

        got = read_sample(r.path).trajectory.pos[2, 0]
        assert got == pytest.approx(float(cells[1].strip()), abs=1e-9)


@pytest.mark.fuzz
@LONG
@given(SEEDS)
def test_fuzz_long_mcap(seed: int) -> None:
    _mcap(seed)


@pytest.mark.fuzz
@LONG
@given(SEEDS)
def test_fuzz_long_csv(seed: int) -> None:
    _csv(seed)


@pytest.mark.fuzz
@LONG
@given(SEEDS)
def test_fuzz_long_bag(seed: int) -> None:
    _bag(seed)
