"""``oracle``: a reference that returns the recorded trajectory of the sample.

Its /s rows measure what the simulator makes of the true motion (the ceiling a 6-DoF
method can reach under /s), and its trajectory metrics are perfect by construction.
"""

from __future__ import annotations

import numpy as np

from ..canvas import Canvas
from ..methods import EvalSample, Method
from ..trajectory import Trajectory

__all__ = ["OracleMethod"]


class OracleMethod(Method):
    """Returns ``reference.trajectory`` unchanged; fails on splits without recorded trajectories."""

    name = "oracle"
    version = "1"
    output = "6dof"
    uses_reference = True

    def predict(
        self, image: np.ndarray, canvas: Canvas, *, sample_id: str, reference: EvalSample | None = None
    ) -> Trajectory:
        """The recorded Trajectory of ``reference`` (t s, pos mm, quat xyzw)."""
        if reference is None or reference.trajectory is None:
            raise ValueError(f"sample {sample_id!r} has no recorded trajectory; the oracle needs a CalliTraj split")
        return reference.trajectory
