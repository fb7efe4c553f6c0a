"""Bridges from CalliTraj roots to the formats robot-learning code reads.

- :mod:`.lerobot`: a LeRobot dataset (v3.0 layout) and back (``callibench export lerobot``,
  ``callibench convert lerobot``).
- :mod:`.hf`: a Hugging Face ``datasets`` DatasetDict saved with ``save_to_disk``
  (``callibench export hf``).

Both need the ``bridges`` extra (pyarrow, datasets). Every export is written into a staging
folder beside the target and renamed into place when complete, so a failed export leaves
nothing behind.
"""

from .staging import ExportError, collect_samples, staged_output

__all__ = ["ExportError", "collect_samples", "staged_output"]
