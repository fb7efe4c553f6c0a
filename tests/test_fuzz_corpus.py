"""The crafted corpus of issue 14: one case per defect class (logs, CSV, bags, archives,
batches); each must end in the package's named error, a warning, or a correct acceptance."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

import fuzzkit as fk

_TMP = Path(tempfile.mkdtemp(prefix="crafted-"))
CASES = fk.crafted_cases(_TMP)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_crafted_case(case: fk.Case, tmp_path: Path) -> None:
    cat, detail = fk.outcome(case, tmp_path)
    assert cat in ("ok", "clean error"), f"{case.name} ({case.verdict}): {cat}: {detail}"
    if case.verdict in ("error",):
        assert cat == "clean error"
