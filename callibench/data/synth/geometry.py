"""CalliTraj-synth orientation helpers: a brush pose from (tilt, lean azimuth, roll).

Same convention as :func:`callibench.sim.scenes.brush_quat`, vectorised: the handle leans
by ``tilt`` rad toward the paper-plane azimuth ``azimuth`` rad (from +x), after a roll of
the brush about its own axis by ``roll`` rad. Identity = vertical brush.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["lean_quat"]


def lean_quat(tilt: np.ndarray | float, azimuth: np.ndarray | float, roll: np.ndarray | float) -> np.ndarray:
    """Unit quaternions xyzw, shape (..., 4) for broadcast inputs of shape (...), or (4,) for scalars."""
    tilt, azimuth, roll = np.broadcast_arrays(
        np.asarray(tilt, float), np.asarray(azimuth, float), np.asarray(roll, float)
    )
    shape = tilt.shape
    t, a, r = tilt.ravel(), azimuth.ravel(), roll.ravel()
    # Rotating e_z about (-sin a, cos a, 0) by +tilt moves the handle's top toward azimuth a.
    axis = np.stack([-np.sin(a), np.cos(a), np.zeros_like(a)], axis=-1)
    lean = Rotation.from_rotvec(axis * t[:, None])
    spin = Rotation.from_rotvec(np.stack([np.zeros_like(r), np.zeros_like(r), r], axis=-1))
    q = (lean * spin).as_quat()
    return q.reshape(shape + (4,))
