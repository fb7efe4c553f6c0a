"""The trained SAC actor as a small file, and its deterministic forward pass in numpy.

stable-baselines3 saves a whole SAC (actor, twin critics, their targets, optimiser states:
~0.8 MB, pickled). Inference needs only the actor's mean action, so :func:`export_policy`
writes its six tensors to ``policy.safetensors`` (~70 KB) with the facts needed to check it,
plus ``policy_reference.safetensors``: 64 fixed observations and the actions SB3 itself
predicts for them (deterministic), so a test can see that this forward pass is SB3's.

Forward (SB3's SAC actor with ``net_arch=[h, h]``): ``a = tanh(W_mu relu(W_2 relu(W_1 o + b_1)
+ b_2) + b_mu)``, action in [-1, 1]^2.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from callibench.atomic import atomic_write_bytes

from .env import OBS_SIZE

__all__ = ["Actor", "PolicyFileError", "export_policy", "load_actor"]

_KEYS = ("actor.latent_pi.0.weight", "actor.latent_pi.0.bias", "actor.latent_pi.2.weight",
         "actor.latent_pi.2.bias", "actor.mu.weight", "actor.mu.bias")


class PolicyFileError(ValueError):
    """A policy file that cannot drive the droplet environment (missing, malformed, wrong sizes)."""


@dataclass
class Actor:
    """The deterministic SAC actor: weights as float32 numpy arrays (see the module docstring)."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    wmu: np.ndarray
    bmu: np.ndarray
    meta: dict

    @property
    def obs_size(self) -> int:
        return int(self.w1.shape[1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (..., 2) in [-1, 1] for observations (..., obs_size)."""
        h = np.maximum(np.asarray(obs, np.float32) @ self.w1.T + self.b1, 0.0)
        h = np.maximum(h @ self.w2.T + self.b2, 0.0)
        return np.tanh(h @ self.wmu.T + self.bmu)


def load_actor(path: str | Path) -> Actor:
    """Load ``policy.safetensors`` (or an SB3 SAC ``.zip``) -> :class:`Actor`.

    Raises :class:`PolicyFileError` naming the file when it is missing, lacks a tensor, or was
    trained for observations of another size than the environment's (8).
    """
    path = Path(path)
    if not path.is_file():
        raise PolicyFileError(f"{path}: policy file not found; train one with "
                              "`python -m callibench.baselines.callirewrite.train` and export it")
    if path.suffix == ".zip":
        tensors, meta = _from_sb3_zip(path)
    else:
        from safetensors import SafetensorError, safe_open
        from safetensors.numpy import load_file

        try:
            tensors = load_file(str(path))
            with safe_open(str(path), framework="numpy") as f:
                meta = dict(f.metadata() or {})
        except (SafetensorError, OSError, ValueError) as e:
            raise PolicyFileError(f"{path}: not a readable safetensors policy ({e})") from e
    missing = [k for k in _KEYS if k not in tensors]
    if missing:
        raise PolicyFileError(f"{path}: policy lacks tensors {missing}; export it with policy.export_policy")
    a = Actor(*(np.asarray(tensors[k], np.float32) for k in _KEYS), meta=meta)
    if a.obs_size != OBS_SIZE:
        raise PolicyFileError(
            f"{path}: policy takes observations of size {a.obs_size}, the droplet environment gives {OBS_SIZE} "
            "([period, r, l, theta/360, curvature, r', v_x, v_y]); retrain it on this environment"
        )
    if a.wmu.shape[0] != 2 or a.w2.shape[1] != a.w1.shape[0] or a.wmu.shape[1] != a.w2.shape[0]:
        raise PolicyFileError(f"{path}: policy tensor shapes do not chain (w1 {a.w1.shape}, w2 {a.w2.shape}, "
                              f"mu {a.wmu.shape}); expected a 2-layer MLP actor with 2 actions")
    return a


def _from_sb3_zip(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    from stable_baselines3 import SAC

    try:
        model = SAC.load(str(path), device="cpu")
    except Exception as e:  # SB3 raises many kinds for a bad zip
        raise PolicyFileError(f"{path}: not a stable-baselines3 SAC file ({type(e).__name__}: {e})") from e
    shape = model.observation_space.shape
    if shape != (OBS_SIZE,):
        raise PolicyFileError(f"{path}: policy takes observations of shape {shape}, the droplet environment "
                              f"gives ({OBS_SIZE},); retrain it on this environment")
    sd = {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}
    return sd, {"source": str(path)}


def export_policy(zip_path: str | Path, out: str | Path, reference: str | Path | None = None, extra: dict | None = None) -> Path:
    """Write the actor of an SB3 SAC zip to ``out`` (safetensors, atomically) and, when
    ``reference`` is given, 64 seeded observations with SB3's own deterministic actions."""
    from safetensors.numpy import save
    from stable_baselines3 import SAC

    model = SAC.load(str(zip_path), device="cpu")
    if model.observation_space.shape != (OBS_SIZE,):
        raise PolicyFileError(f"{zip_path}: observation shape {model.observation_space.shape}, expected ({OBS_SIZE},)")
    sd = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.policy.state_dict().items()}
    meta = {"obs_size": str(OBS_SIZE), "net_arch": json.dumps([int(sd[_KEYS[0]].shape[0]), int(sd[_KEYS[2]].shape[0])]),
            "algorithm": "stable-baselines3 SAC", **{k: str(v) for k, v in (extra or {}).items()}}
    atomic_write_bytes(out, save({k: np.ascontiguousarray(sd[k]) for k in _KEYS}, metadata=meta))
    if reference is not None:
        rng = np.random.default_rng(0)
        lo, hi = model.observation_space.low, model.observation_space.high
        obs = (lo + rng.random((64, OBS_SIZE)) * (hi - lo)).astype(np.float32)
        act, _ = model.predict(obs, deterministic=True)
        atomic_write_bytes(reference, save({"obs": obs, "act": np.asarray(act, np.float32)},
                                           metadata={"made_by": "policy.export_policy from " + Path(zip_path).name}))
    return Path(out)
