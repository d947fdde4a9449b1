"""The constant-speed front (rl/front.py): dominated points left out, linear between corners, fraction below."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stability_nav.errors import ConfigError
from stability_nav.rl.front import speed_front

# (time to goal s, measured C3) of five constant speeds; the 12 s point is beaten by the 11 s one (faster, less C3)
TIMES = [7.6, 9.0, 11.0, 12.0, 20.6]
C3 = [0.19, 0.12, 0.05, 0.07, 0.01]


def test_the_front_keeps_the_undominated_points_and_is_non_increasing():
    front = speed_front(TIMES[::-1], C3[::-1])  # any order
    np.testing.assert_array_equal(front.time_s, [7.6, 9.0, 11.0, 20.6])
    np.testing.assert_array_equal(front.c3, [0.19, 0.12, 0.05, 0.01])
    t = np.linspace(5.0, 20.6, 200)
    assert np.all(np.diff(front.at(t)) <= 1e-12)


def test_the_front_is_linear_between_corners_flat_before_and_undefined_after():
    front = speed_front(TIMES, C3)
    assert front.at(8.3) == pytest.approx(0.155)  # halfway between (7.6, 0.19) and (9.0, 0.12)
    assert front.at(15.8) == pytest.approx(0.03)  # halfway between (11.0, 0.05) and (20.6, 0.01)
    assert front.at(12.0) == pytest.approx(0.05 - 0.04 / 9.6)  # the dominated point's time: on the line, below it
    assert front.at(5.0) == pytest.approx(0.19) and front.at(20.6) == pytest.approx(0.01)
    assert math.isnan(front.at(25.0))
    np.testing.assert_allclose(front.at([7.6, 9.0]), [0.19, 0.12])


def test_below_is_the_fraction_of_the_fronts_c3():
    front = speed_front(TIMES, C3)
    assert front.below(8.3, 0.155 * 0.75) == pytest.approx(0.25)  # a quarter less C3 than the front there
    assert front.below(9.0, 0.18) == pytest.approx(-0.5)  # above the front: negative
    assert front.below(12.0, 0.07) < 0  # the dominated reference itself lies above the front
    np.testing.assert_allclose(front.below([7.6, 11.0], [0.19, 0.05]), [0.0, 0.0], atol=1e-12)
    assert math.isnan(front.below(30.0, 0.0)) and math.isnan(front.below(9.0, math.nan))


def test_points_without_a_value_are_left_out_and_a_single_point_is_a_front():
    front = speed_front([7.6, None, math.nan, 20.6], [0.19, 0.1, 0.05, None])
    np.testing.assert_array_equal(front.time_s, [7.6])
    assert front.at(7.0) == pytest.approx(0.19) and math.isnan(front.at(8.0))
    with pytest.raises(ConfigError, match="one value per point"):
        speed_front([1.0, 2.0], [0.1])
    with pytest.raises(ConfigError, match="at least one"):
        speed_front([None], [0.1])
