"""Columns one object hides from another: unknown in the encoder's view for a prior that reads
unknown columns (ShapePrior.unknown_columns), free as before for one that does not."""

import numpy as np
import torch
from boxprior import BoxPrior

from clasp_perception.clasp.scene import Scene
from clasp_perception.priors.resample import orthographic_view
from clasp_perception.types import ObjectObservation, VoxelGrid

R = 16


def face(object_id: int, x_offset: float, j: slice) -> ObjectObservation:
    """A face seen at i = 2 (columns j, k 0..5) on a unit-voxel R³ grid placed at x_offset."""
    occ = torch.zeros((R,) * 3, dtype=torch.bool)
    occ[2, j, 0:6] = True
    free = torch.zeros_like(occ)
    free[:2] = True
    T = np.eye(4)
    T[0, 3] = x_offset
    points = np.array([[x_offset + 2.5, (j.start + j.stop) / 2, 2.0]], dtype=np.float32)
    return ObjectObservation(object_id, VoxelGrid(occ, 1.0, T), VoxelGrid(free, 1.0, T), points)


def views(unknown_columns: bool):
    prior = BoxPrior(R)
    prior.unknown_columns = unknown_columns
    # the front face covers columns j 3..9 of both grids; the back object, 4 voxels behind, shows j 6..12
    scene = Scene([face(1, 0.0, slice(3, 10)), face(2, 4.0, slice(6, 13))], prior)
    return scene.objects


def test_columns_the_front_object_hides_become_unknown_in_the_back_objects_view():
    front, back = views(unknown_columns=True)
    plain = orthographic_view(back.view_occupied)[1]
    # hidden: the front face's columns j 3..9, k 0..5, grown by one column; unknown where the back view saw nothing
    hidden = torch.zeros((R, R), dtype=torch.bool)
    hidden[2:11, 0:7] = True
    unknown = hidden & ~back.view_occupied.any(0)
    assert unknown.sum() == 4 * 7 + 5 * 1  # j 2..5 for k 0..6, and j 6..10 at k = 6
    assert not back.view_free[:, unknown].any()
    assert torch.equal(back.view_free[:, ~unknown], plain[:, ~unknown])
    # the back object hides nothing of the front one: it lies behind it
    assert torch.equal(front.view_free, orthographic_view(front.view_occupied)[1])


def test_a_prior_trained_on_unoccluded_views_reads_every_unseen_column_as_free():
    for o in views(unknown_columns=False):
        assert torch.equal(o.view_free, orthographic_view(o.view_occupied)[1])
