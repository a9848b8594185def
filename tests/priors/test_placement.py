"""Placement-independent completion: a view is moved to where the prior was trained to find the
object, so a box resting elsewhere on the grid floor completes as well as one where training put
it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clasp_perception.plugins.voxel_vae import iou
from clasp_perception.priors.data import box_block, front_end_offset, observe, place
from clasp_perception.priors.interface import load_prior
from clasp_perception.priors.placement import BACK_ROOM, Placement, placed_view, training_placement
from clasp_perception.priors.resample import orthographic_view
from clasp_perception.types import transform_points


def test_a_placement_moves_voxels_and_their_frame_together():
    grid = torch.zeros((8, 8, 8), dtype=torch.bool)
    grid[1, 2, 3] = grid[7, 0, 0] = True
    placement = Placement((2, -1, 0))
    moved = placement.apply(grid)
    assert moved.nonzero().tolist() == [[3, 1, 3]]  # (7, 0, 0) left the grid
    assert placement.back(moved).nonzero().tolist() == [[1, 2, 3]]
    T_world_grid = np.array([[0, -1, 0, 0.3], [1, 0, 0, -0.2], [0, 0, 1, 0.7], [0, 0, 0, 1]], dtype=float)
    voxel = 0.01
    before = transform_points(T_world_grid, (np.array([[1, 2, 3]]) + 0.5) * voxel)
    after = transform_points(placement.frame(T_world_grid, voxel), (np.array([[3, 1, 3]]) + 0.5) * voxel)
    np.testing.assert_allclose(after, before, atol=1e-12)


def _box_view(size, offset, resolution=64):
    target = place(box_block(size), resolution, offset)
    occ, _ = observe(target)
    return torch.as_tensor(target), torch.as_tensor(occ)


def test_a_view_where_training_puts_objects_is_not_moved():
    for size in [(5, 12, 8), (20, 9, 30), (2, 2, 2)]:
        offset = front_end_offset(box_block(size), 64, 0.007)
        _, occ = _box_view(size, offset)
        assert training_placement(occ, 0.007).shift == (0, 0, 0), size


def test_a_shifted_view_is_moved_back_to_the_training_placement_and_stays_inside():
    size = (10, 14, 12)
    home = front_end_offset(box_block(size), 64, 0.007)
    _, occ = _box_view(size, home + np.array([9, 7, 0]))
    assert training_placement(occ, 0.007).shift == (-9, -7, 0)
    _, nearer = _box_view(size, home + np.array([-9, 7, 0]))  # nearer the camera: moved back
    assert training_placement(nearer, 0.007).shift == (9, -7, 0)
    _, corner = _box_view((30, 30, 5), np.array([34, 34, 0]))  # as far back and left as fits
    placed = training_placement(corner, 0.007).apply(corner)
    assert placed.sum() == corner.sum()


@pytest.mark.parametrize("shift", [(3, 6), (2, -9), (4, -12), (0, 14), (-8, 5), (-14, -3)])  # home x is 42
def test_completion_does_not_depend_on_where_the_box_sits_on_the_floor(shift):
    """Mean-latent completions of boxes, mapped back onto each view's own voxels: the IoU with the
    truth of a view moved by (dx, dy) voxels (away from or towards the camera, or sideways) is
    within 0.05 of the unmoved one's."""
    prior = load_prior("pssnet", "pssnet_aab").eval()
    R = prior.resolution

    def completion_iou(target: torch.Tensor, occ: torch.Tensor) -> float:
        placement = training_placement(occ, prior.voxel_size)
        view_occ, view_free = orthographic_view(placement.apply(occ))
        with torch.no_grad():
            mean = prior.encode(view_occ[None].float(), view_free[None].float()).mean
            shape = placement.back(prior.decode(mean)[0])
        return float(iou(shape[None], target[None].float()))

    for size in [(16, 20, 10), (14, 10, 29), (10, 13, 18)]:
        home = front_end_offset(box_block(size), R, prior.voxel_size)
        unmoved = completion_iou(*_box_view(size, home, R))
        moved = completion_iou(*_box_view(size, home + np.array([*shift, 0]), R))
        assert abs(moved - unmoved) <= 0.05, (size, unmoved, moved)
        assert unmoved > 0.4, (size, unmoved)  # a completion worth comparing (0.53-0.81 here)


def test_stray_far_voxels_do_not_count_as_depth_and_the_far_end_keeps_room():
    """A box's front face with a thin strip of voxels far behind it along its top (what a camera a
    little above sees of a top face): placed as the face alone would be, unless that would push
    the strip to within BACK_ROOM of the grid's back."""
    size = (10, 14, 12)
    home = front_end_offset(box_block(size), 64, 0.007)
    _, face = _box_view(size, home + np.array([-20, 0, 0]))
    with_strip = face.clone()
    front, y = int(face.nonzero()[:, 0].min()), int(face.nonzero()[:, 1].min())
    with_strip[front + 8, y : y + 6, 12] = True  # 6 columns above the 14 × 12 face: under the 90th percentile
    assert training_placement(with_strip, 0.007).shift == training_placement(face, 0.007).shift == (20, 0, 0)
    with_strip[front + 30, y : y + 6, 13] = True  # the strip reaches 30 voxels back
    room = 64 - 1 - round(BACK_ROOM / 0.007) - (front + 30)
    assert training_placement(with_strip, 0.007).shift == (room, 0, 0)


def test_a_placed_view_equals_the_view_of_the_placed_shape():
    """Moving a view equals viewing the moved object: occupied and free agree, including the
    columns that enter the grid (free throughout or in front of their surface)."""
    size = (8, 12, 10)
    home = front_end_offset(box_block(size), 64, 0.007)
    target = place(box_block(size), 64, home + np.array([10, 9, 0]))
    occ, free = observe(target)
    placement, placed_occ, placed_free = placed_view(
        load_prior("pssnet", "pssnet_aab"), torch.as_tensor(occ), torch.as_tensor(free)
    )
    expected_occ, expected_free = observe(place(box_block(size), 64, home))
    assert placement.shift == (-10, -9, 0)
    assert torch.equal(placed_occ, torch.as_tensor(expected_occ))
    assert torch.equal(placed_free, torch.as_tensor(expected_free))
