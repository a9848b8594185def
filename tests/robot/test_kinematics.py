"""robot.kinematics (numpy, the CPU path of RobotModel.forward_kinematics and jacobian) against
pytorch-kinematics (RobotModel.*_reference), on the shipped iiwa14 and a test arm with a
prismatic joint and a fixed tip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from clasp_perception.robot.model import RobotModel

THREE_LINK = Path(__file__).parent / "data" / "three_link" / "urdf" / "three_link.urdf"


@pytest.fixture(scope="module", params=["iiwa14", "three_link"])
def model(request):
    return RobotModel.load("iiwa14" if request.param == "iiwa14" else THREE_LINK)


def configurations(model, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(model.lower, model.upper, size=(n, model.n_joints))


def test_poses_of_every_link_agree_with_pytorch_kinematics(model):
    q = configurations(model, 50)
    fast, reference = model.forward_kinematics(q), model.forward_kinematics_reference(q)
    assert list(fast) == list(reference) == model.link_names
    for link in model.link_names:
        assert fast[link].dtype == torch.float64 and fast[link].shape == (50, 4, 4)
        assert torch.allclose(fast[link], reference[link], atol=1e-12, rtol=0), link
    q32 = torch.tensor(q, dtype=torch.float32)
    for link, T in model.forward_kinematics(q32).items():
        assert T.dtype == torch.float32
        assert torch.allclose(T.double(), reference[link], atol=1e-6), link


@pytest.mark.parametrize("per_row", [False, True])
def test_point_jacobians_and_poses_agree_with_pytorch_kinematics(model, per_row):
    q = configurations(model, 20, seed=1)
    rng = np.random.default_rng(2)
    for link in model.link_names:
        points = rng.normal(scale=0.1, size=(20, 3) if per_row else (3,))
        J, T = model.jacobian(q, link, points, with_pose=True)
        J_ref, T_ref = model.jacobian_reference(q, link, points, with_pose=True)
        assert J.shape == (20, 6, model.n_joints) and T.shape == (20, 4, 4)
        assert torch.allclose(J, J_ref, atol=1e-12, rtol=0), link
        assert torch.allclose(T, T_ref, atol=1e-12, rtol=0), link
    # the base moves with no joint
    assert not model.jacobian(q, model.base_link, np.zeros(3)).any()


def test_autograd_takes_the_reference_path_and_gives_its_gradient(model):
    q = torch.tensor(configurations(model, 3, seed=3), requires_grad=True)
    tip = model.link_names[-1]
    model.forward_kinematics(q)[tip][:, :3, 3].sum().backward()
    J = model.jacobian(q.detach(), tip, np.zeros(3))
    assert torch.allclose(q.grad, J[:, :3].sum(dim=1), atol=1e-10)
    with torch.no_grad():  # nothing recorded: the numpy path, on a tensor that requires grad
        assert torch.equal(model.forward_kinematics(q)[tip], model.forward_kinematics(q.detach())[tip])
