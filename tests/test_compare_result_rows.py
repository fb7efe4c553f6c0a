"""scripts/compare_result_rows.py: pairs a rerun with its committed line by sample and applies the /s
tolerance to IoU, clDice and PSNR only."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location("compare_result_rows", Path(__file__).resolve().parents[1] / "scripts" / "compare_result_rows.py")
crr = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(crr)


def _row(sid: str, **metrics) -> dict:
    return {"sample_id": sid, "metrics": metrics}


def test_max_deltas_pairs_by_sample_and_counts_none_mismatches():
    committed = [_row("a", iou=0.5, psnr=10.0, enc=None), _row("b", iou=0.7, psnr=12.0, enc=0.3)]
    rerun = [_row("b", iou=0.7015, psnr=12.01, enc=None), _row("a", iou=0.4999, psnr=10.0, enc=None)]
    d = crr.max_deltas(committed, rerun)
    assert d["iou"]["sample_id"] == "b" and d["iou"]["max_abs"] == pytest.approx(0.0015) and d["iou"]["n"] == 2
    assert d["psnr"]["max_abs"] == pytest.approx(0.01)
    assert d["enc"]["none_mismatch"] == 1 and d["enc"]["n"] == 0  # b lost its value; a had none on both sides


def test_unknown_sample_is_refused_with_its_name():
    with pytest.raises(ValueError, match="'z'"):
        crr.max_deltas([_row("a", iou=0.5)], [_row("z", iou=0.5)])
