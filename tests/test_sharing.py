"""Sharing strategies: which agents' samples a learner's model sees."""

from __future__ import annotations

import numpy as np

from fleet_rl.fleet.sharing import most_similar


def test_most_similar_picks_the_highest_correlation():
    c = np.array(
        [[1.0, 0.9, 0.95, 0.2], [0.9, 1.0, 0.5, 0.1], [0.95, 0.5, 1.0, 0.3], [0.2, 0.1, 0.3, 1.0]],
    )
    assert most_similar(c, (0, 1, 2, 3), 0) == (2, 0.95)
    assert most_similar(c, (0, 1, 2, 3), 3) == (2, 0.3)
