"""research/episode_means.py: window means stay inside an episode and skip rows of weight 0."""

from __future__ import annotations

import numpy as np

from research.episode_means import window_means


def test_window_means_stay_in_their_episode_and_skip_infinite_rows() -> None:
    scores = np.array([1.0, 3.0, -np.inf, 5.0, 10.0, 20.0])
    ids = np.array([0, 0, 0, 0, 1, 1])
    means = window_means(scores, ids, half=1)
    assert means.tolist() == [2.0, 2.0, 4.0, 5.0, 15.0, 15.0]  # row 2's window is rows 1-3, its own -inf left out
    assert window_means(np.array([-np.inf, 2.0]), np.array([0, 1]), half=3).tolist() == [-np.inf, 2.0]
