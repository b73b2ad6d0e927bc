"""HSMM duration statistics, checked exactly on demonstrations whose state paths are known."""

from __future__ import annotations

import numpy as np
import pytest

from hsmm import HSMM
from hsmm.durations import segment_durations

MEANS = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]])
RUNS = [(10, 20, 15), (14, 26, 15)]  # steps in each state, per demonstration


def test_segment_durations_are_the_run_lengths():
    paths = [np.array([0, 0, 0, 1, 1, 2]), np.array([0, 0, 1, 1, 1, 1, 2, 2])]
    mean, std, count = segment_durations(paths, 4)
    np.testing.assert_array_equal(count, [2, 2, 2, 0])
    np.testing.assert_allclose(mean[:3], [2.5, 3.0, 1.5])
    np.testing.assert_allclose(std[:3], [0.5, 1.0, 0.5])
    assert np.isnan(mean[3]) and np.isnan(std[3])


@pytest.fixture(scope="module")
def fitted() -> HSMM:
    """Three well separated states visited for exactly ``RUNS`` steps (noise 0.05 m)."""
    rng = np.random.default_rng(0)
    demos = [
        np.repeat(MEANS, runs, axis=0) + rng.normal(0.0, 0.05, (sum(runs), 2)) for runs in RUNS
    ]
    return HSMM(3, random_state=0).fit(demos)


def test_fitted_duration_means_and_stds_are_exact(fitted):
    runs = np.array(RUNS, dtype=float)
    np.testing.assert_allclose(fitted.means_, MEANS, atol=0.05)
    np.testing.assert_allclose(fitted.duration_means_, runs.mean(axis=0), atol=1e-9)
    # population std of the runs, floored at min_duration_std (1 step) for the constant state
    expected_std = np.maximum(runs.std(axis=0), fitted.min_duration_std)
    np.testing.assert_allclose(fitted.duration_stds_, expected_std, atol=1e-9)
    np.testing.assert_allclose(fitted.duration_stds_, [2.0, 3.0, 1.0])
