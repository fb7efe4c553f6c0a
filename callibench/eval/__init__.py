"""The evaluation core: splits, the per-sample runner, the result-row schema, predictions,
``check-results`` and Table I.

* :mod:`.splits` loads a split (CalliTraj roots, the font script sets, own-image folders);
* :mod:`.runner` runs one sample through named stages into one row (used by
  ``callibench evaluate``, the robot replay and Table I);
* :mod:`.results` is the one row schema, its file names, JSONL I/O and line grouping;
* :mod:`.predictions` is the ``.npz`` prediction format and :class:`~.predictions.PredictionDirMethod`;
* :mod:`.check` is ``callibench check-results``;
* :mod:`.table1` and :mod:`.fidelity` make Table I and its surrogate-vs-particle report.

Importing this package imports none of them: take what you use from the submodule.
"""
