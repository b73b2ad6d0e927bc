"""Hidden semi-Markov models for learning from demonstrations (pbdlib style, usable alone).

``HSMM(n_states).fit(demos)`` learns Gaussian states and durations; ``reference(n_steps,
start)`` reproduces per-step means and covariances; ``with_timing`` / ``with_means`` are the
knobs an outer search moves. Every bad input raises ``HSMMError`` (a ``ValueError``).
"""

from hsmm.errors import HSMMError
from hsmm.features import features_to_pose, pose_to_features, unwrap_heading
from hsmm.model import HSMM

__all__ = ["HSMM", "HSMMError", "features_to_pose", "pose_to_features", "unwrap_heading"]
