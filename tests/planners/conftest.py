"""Small cost maps for the planner tests (20 m x 20 m at 0.1 m unless said otherwise)."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.planners.costmap import StabilityCostmap

SPEEDS = (0.5, 1.0, 1.5)


def block_costmap(block_r=(0.2, 0.5, 0.9), wall=False, gap=True) -> StabilityCostmap:
    """Free ground (r = 0) with a rough block x 8..12 m, y 4..16 m where only 0.5 m/s stays under 0.3.

    ``wall`` adds an untraversable strip at x 9.5..10.5 m below the block (y 0..4 m); without ``gap`` it also
    closes the ground above the block (y 16..20 m), cutting start from goal.
    """
    inst = np.zeros((3, 200, 200), np.float32)
    inst[:, 40:160, 80:120] = np.asarray(block_r, np.float32)[:, None, None]
    if wall:
        inst[:, 0:40, 95:105] = 1.0
        if not gap:
            inst[:, 160:200, 95:105] = 1.0
    return StabilityCostmap(SPEEDS, inst, 0.1, frame_id="map")


@pytest.fixture
def block():
    return block_costmap()
