"""``callirewrite``: CalliRewrite (Luo et al., ICRA 2024) rebuilt from its paper: coarse strokes
from the ink (:mod:`.coarse`), per-stroke refinement by a SAC policy with the droplet tool
(:mod:`.env`, :mod:`.train`), inference in :mod:`.method`. The registry imports :mod:`.method`
by name; nothing is imported here (torch and stable-baselines3 load only when asked for)."""
