"""check_prior_holds names the axis, the side and the cause of points outside the prior's grid."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from clasp_perception.clasp.scene import check_prior_holds
from clasp_perception.errors import ClaspError

PRIOR = SimpleNamespace(name="pssnet", resolution=32, voxel_size=0.014)  # 0.448 m per axis


def observation(points) -> SimpleNamespace:
    return SimpleNamespace(object_id=3, T_world_grid=np.eye(4), points_world=np.asarray(points, dtype=float))


def test_points_inside_the_grid_pass():
    check_prior_holds(observation([[0.1, 0.1, 0.0], [0.4, 0.4, 0.4]]), PRIOR)


def test_points_below_the_floor_are_named_as_such():
    with pytest.raises(ClaspError) as err:
        check_prior_holds(observation([[0.1, 0.1, -0.007], [0.3, 0.3, 0.3], [0.2, 0.2, 0.1]]), PRIOR)
    message = str(err.value)
    assert "object 3: its visible points reach outside the grid along z from -0.007 to 0.300 m" in message
    assert "1 of 3 points lie below the grid floor" in message and "0 to 0.448 m per axis" in message


def test_an_object_too_big_names_the_axis():
    with pytest.raises(ClaspError, match="along x from 0.000 to 0.500 m \\(grid frame\\)") as err:
        check_prior_holds(observation([[0.0, 0.1, 0.1], [0.5, 0.2, 0.2]]), PRIOR)
    assert "below the grid floor" not in str(err.value)
