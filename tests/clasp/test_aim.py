"""L_occ aimed by the joint torques (beyond the paper): the log-weights the scene gives each CHS
voxel, against the formula computed by hand on hand-made grids."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clasp_perception.clasp.run import RunSettings
from clasp_perception.clasp.scene import ObjectEvidence, Scene
from clasp_perception.errors import ClaspError
from clasp_perception.recording import CHS_COLOR, CHS_FAINT_COLOR, chs_colors

R = 4


def evidence(chs: torch.Tensor, residual: torch.Tensor | None, swept: torch.Tensor) -> ObjectEvidence:
    """One object's evidence with one contact: its CHS and a residual grid, kept as the scene keeps them."""
    empty = torch.zeros((R,) * 3, dtype=torch.bool)
    o = ObjectEvidence(1, np.eye(4), 0.01, empty, empty, empty, empty, empty)
    scene = Scene.__new__(Scene)  # add_evidence and aim_weights read the objects' evidence only
    scene.objects, scene.contacts, scene.measurements = [o], [], 0
    scene.add_evidence([swept], [chs], 0, residuals=[residual])
    return o


def test_weights_fall_with_the_residual_above_the_least_over_every_grid_and_skip_swept_voxels():
    first, second = torch.zeros((R,) * 3, dtype=torch.bool), torch.zeros((R,) * 3, dtype=torch.bool)
    first[0, 0, :3] = True  # flattened 0, 1, 2
    second[1, 1, 1:3] = True  # flattened 21, 22
    r1 = torch.full((R,) * 3, float("inf"))
    r1[0, 0, :3] = torch.tensor([0.05, 0.03, 0.02])
    r2 = torch.full((R,) * 3, float("inf"))
    r2[1, 1, 1:3] = torch.tensor([0.04, 0.01])
    swept = torch.zeros((R,) * 3, dtype=torch.bool)
    swept[0, 0, 2] = True  # swept since the contact: no longer a hypothesis
    scene = Scene.__new__(Scene)  # aim_weights reads the objects' evidence only
    scene.objects = [evidence(first, r1, swept), evidence(second, r2, torch.zeros_like(swept))]
    w1, w2 = scene.aim_weights(0, 0.01)
    # r_min = 0.01 on the second grid; weights −½((r − 0.01)/0.01)²
    torch.testing.assert_close(w1, torch.tensor([-8.0, -2.0]))
    torch.testing.assert_close(w2, torch.tensor([-4.5, 0.0]))
    # with swept: every voxel of the CHS as it was measured, r_min over them all (rerun's shading)
    w1, w2 = scene.aim_weights(0, 0.01, swept=True)
    torch.testing.assert_close(w1, torch.tensor([-8.0, -2.0, -0.5]))
    torch.testing.assert_close(w2, torch.tensor([-4.5, 0.0]))
    # a CHS not localized by torques (a contact flag alone, or evidence as points) weighs nothing
    scene.objects[1].chs_residual = [None]
    assert scene.objects[0].chs_residual[0].tolist() == pytest.approx([0.05, 0.03, 0.02])  # only the CHS voxels
    w1, w2 = scene.aim_weights(0, 0.01)
    torch.testing.assert_close(w1, torch.tensor([-2.0, 0.0]))
    torch.testing.assert_close(w2, torch.zeros(2))


def test_aim_needs_the_localized_chs_and_a_scale_of_at_least_zero():
    with pytest.raises(ClaspError, match="--aim needs the CHS localized"):
        RunSettings(aim=0.01, torque_tolerance=None).check()
    with pytest.raises(ClaspError, match="--aim"):
        RunSettings(aim=-1.0).check()
    assert RunSettings(aim=0.01).projection().aim == 0.01


def test_rerun_shades_the_chs_from_faint_to_full_by_the_torque_weight():
    colors = chs_colors(np.array([0.0, 1.0, 0.5, 2.0, -1.0]))
    faint, full = np.array(CHS_FAINT_COLOR), np.array(CHS_COLOR)
    assert colors.dtype == np.uint8 and colors.shape == (5, 3)
    assert (colors[0] == faint).all() and (colors[1] == full).all()
    assert (colors[2] == np.round((faint + full) / 2)).all()
    assert (colors[3] == full).all() and (colors[4] == faint).all()  # clipped to [0, 1]
