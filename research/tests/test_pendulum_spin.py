"""research/pendulum_spin.py: an episode held up is not counted as spinning, one that still turns is."""

from __future__ import annotations

import numpy as np

from research.pendulum_spin import END, spin_figures


def test_spin_figures_tell_a_held_pendulum_from_a_spinning_one() -> None:
    held = np.r_[np.linspace(0.0, 6.0, 100), np.full(END, 0.1)]  # swung up fast, then held at the top
    spinning = np.r_[np.linspace(0.0, 8.0, 100), np.full(END, -7.5)]  # still turning at the end
    figures = spin_figures([held, spinning])
    assert figures["max_abs_velocity"] == [6.0, 8.0]
    assert figures["end_abs_velocity"] == [0.1, 7.5]
    assert figures["spinning"] == 1
