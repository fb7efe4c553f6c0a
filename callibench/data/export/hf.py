"""CalliTraj roots -> a Hugging Face ``datasets.DatasetDict`` saved with ``save_to_disk``.

One row per written character, one ``Dataset`` per split of the root (train, val, test,
collected, any other split, and ``unassigned`` for logs in none). Columns:

- ``sample_id``, ``character``, ``script``, ``calligrapher`` (str), ``synthetic`` (bool);
- ``t`` (T,) float64 s; ``pos`` (T, 3) float64 mm (the paper frame); ``quat`` (T, 4) float64
  xyzw; ``contact`` (T,) int8 with 1 / 0 on / off the paper and -1 where the log has no
  contact channel;
- ``scan``: the scan as a ``datasets.Image`` (the PNG bytes as stored), or None;
- ``metadata``: the log's whole ``callitraj`` metadata record as a JSON string.

Load with ``datasets.load_from_disk(OUT)``; ``ds["collected"].with_format("torch")`` gives
tensors.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .staging import collect_samples, staged_output

__all__ = ["export_hf", "hf_features"]


def hf_features() -> Any:
    """The ``datasets.Features`` of every split."""
    from datasets import Array2D, Features, Image, Sequence, Value

    return Features({
        "sample_id": Value("string"), "character": Value("string"), "script": Value("string"),
        "calligrapher": Value("string"), "synthetic": Value("bool"),
        "t": Sequence(Value("float64")),
        "pos": Array2D(shape=(None, 3), dtype="float64"),
        "quat": Array2D(shape=(None, 4), dtype="float64"),
        "contact": Sequence(Value("int8")),
        "scan": Image(),
        "metadata": Value("string"),
    })


def export_hf(root: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False) -> dict[str, int]:
    """Write ``root`` as a ``DatasetDict`` folder ``out``; returns samples per split.

    Every log is read first (a bad log stops the export before anything is written);
    ``out`` appears only when complete.
    """
    from datasets import Dataset, DatasetDict

    samples, order = collect_samples(Path(root))
    columns: dict[str, dict[str, list[Any]]] = {}
    for split, s in samples:
        tr, m = s.trajectory, s.meta
        c = columns.setdefault(split, {k: [] for k in hf_features()})
        c["sample_id"].append(m.sample_id)
        c["character"].append(m.character)
        c["script"].append(m.script)
        c["calligrapher"].append(m.calligrapher)
        c["synthetic"].append(bool(m.synthetic))
        c["t"].append(tr.t)
        c["pos"].append(tr.pos)
        c["quat"].append(tr.quat)
        c["contact"].append(np.full(len(tr), -1, np.int8) if tr.contact is None else tr.contact.astype(np.int8))
        c["scan"].append(None if s.scan_png is None else {"bytes": s.scan_png, "path": None})
        c["metadata"].append(json.dumps(m.to_record(), sort_keys=True, ensure_ascii=False))
    features = hf_features()
    dd = DatasetDict({split: Dataset.from_dict(cols, features=features) for split, cols in columns.items()})
    with staged_output(out, overwrite=overwrite) as stage:
        dd.save_to_disk(str(stage))
    return {k: len(v) for k, v in dd.items()}
