"""Forward-mode derivatives of the NMPC prediction (HorizonRollout.jet, MPCObjective.second_order)
against autograd: the paper arm, several capsules per link (C ≠ n), another arm (n = 3), the
learned model's analytic tangents and the central-difference fallback of other models."""

import numpy as np
import pytest
import torch

from nnmpc.mpc.costs import CostContext, paper_cost
from nnmpc.mpc.objective import MPCObjective
from nnmpc.mpc.rollout import HorizonRollout, MPCProblem, Obstacles
from nnmpc.predictors.first_order import FirstOrderJointModel
from nnmpc.predictors.joint_mlp import JointMLPPredictor
from nnmpc.robot import build_robot
from nnmpc.robot.collision import CapsuleSet, chain_capsules
from nnmpc.robot.description import load_description
from nnmpc.robot.kinematics import SerialChainKinematics

F64 = torch.float64

_INERTIA = '<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>'
THREE_JOINTS = f"""<?xml version="1.0"?>
<robot name="three">
  <link name="world"/>
  <link name="l1">{_INERTIA}</link>
  <link name="l2">{_INERTIA}</link>
  <link name="l3">{_INERTIA}</link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="world"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0.05 0.3" rpy="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="10"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.35 0 0"/>
    <axis xyz="1 0 1"/><limit lower="-3" upper="3" effort="10" velocity="10"/></joint>
  <joint name="tipj" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.25 0.02 0"/></joint>
</robot>
"""


def two_capsules_per_link(description) -> SerialChainKinematics:
    """Each link as two capsules (its halves, radii 0.02 … 0.04 m), as the robot API allows: C = 2n."""
    chain = chain_capsules(description, 0.03)
    radii = np.linspace(0.02, 0.04, 2 * description.n_joints)
    items = []
    for j, (start, end) in zip(chain.links, chain.points, strict=True):
        mid = 0.5 * (start + end)
        items += [(j, start, mid, radii[2 * j], f"l{j}/a"), (j, mid, end, radii[2 * j + 1], f"l{j}/b")]
    return SerialChainKinematics(description, CapsuleSet.of(items))


def _problem(kin, n, batch=3, n_p=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    theta = 0.8 * torch.randn(batch, n, generator=g, dtype=F64)
    theta_prev = theta - 0.05 * torch.randn(batch, n, generator=g, dtype=F64)
    ee = kin.ee_position(theta)
    desired = ee[:, None] + 0.1 * torch.randn(batch, n_p, 3, generator=g, dtype=F64)
    sph = ee[:, None, None] + 0.15 * torch.randn(batch, n_p, 2, 3, generator=g, dtype=F64)
    elbow = kin.frames(theta).origins[:, 1]  # a sphere and a box around joint 2: penetrating pairs
    sph[:, :, 1] = elbow[:, None] + 0.01
    boxes = torch.stack([torch.tensor([0.3, -0.2, 0.2], dtype=F64).expand(batch, 3), elbow - 0.02], 1)
    obs = Obstacles(sph, torch.tensor([0.05, 0.08], dtype=F64), boxes,
                    torch.tensor([[0.07, 0.1, 0.05], [0.1, 0.1, 0.1]], dtype=F64))
    return MPCProblem(theta, theta_prev, desired, obs, 3.0 * torch.randn(batch, n, generator=g, dtype=F64))


def _kinematics(kind, tmp_path):
    if kind == "paper":
        return build_robot().kinematics
    if kind == "capsules":
        return two_capsules_per_link(build_robot().description)
    path = tmp_path / "three.urdf"
    path.write_text(THREE_JOINTS)
    return SerialChainKinematics(load_description(path), 0.03)


def _model(name, n):
    if name == "mlp":
        g = torch.Generator().manual_seed(1)
        m = JointMLPPredictor(n_joints=n, hidden=6, inputs="paper+prev_voltage", dtype=F64, generator=g)
        with torch.no_grad():
            m.W1.mul_(3.0)  # strongly nonlinear
        return m.freeze_hidden()
    return FirstOrderJointModel([0.9] * n, [0.01] * n)


@pytest.mark.parametrize("kind", ["paper", "capsules", "three"])
@pytest.mark.parametrize("model_name", ["mlp", "first_order"])
def test_jet_is_the_prediction_and_its_jacobian(kind, model_name, tmp_path):
    kin = _kinematics(kind, tmp_path)
    n = kin.n_joints
    roll = HorizonRollout(_model(model_name, n), kin, horizon=4, control_horizon=2)
    problem = _problem(kin, n)
    plan = (torch.rand(3, 2, n, generator=torch.Generator().manual_seed(2), dtype=F64) * 2 - 1) * 20
    seed = 20.0 * torch.eye(2 * n, dtype=F64).view(1, 2, n, 2 * n)  # plan = 20·x
    pred, jet = roll.jet(problem, plan, seed)
    ref = roll(problem, plan)
    assert bool((ref.distances < 0).any())  # penetrating pairs are covered too
    fd_model = model_name == "first_order"  # central differences: rounding ~1e-11
    tol = {"atol": 1e-8 if fd_model else 1e-12, "rtol": 0.0}
    for name in ("theta", "ee", "distances", "clearance"):
        torch.testing.assert_close(getattr(pred, name), getattr(ref, name), atol=1e-13, rtol=0)
        jac = torch.autograd.functional.jacobian(lambda x, f=name: getattr(roll(problem, 20 * x), f).sum(0),
                                                 plan / 20)  # (*field, B, 2, n)
        jac = jac.movedim(-3, 0).flatten(-2)
        got = jet.clearance(pred) if name == "clearance" else getattr(jet, name)
        torch.testing.assert_close(got, jac, **tol)
    assert jet.distances.shape == (3, 4, kin.capsule_radii.shape[0], 4, 2 * n)


def test_objective_second_order_gradient_is_autograd(tmp_path):
    kin = _kinematics("capsules", tmp_path)
    robot = build_robot()
    obj = MPCObjective(_model("mlp", 4), kin, paper_cost(CostContext.of(robot, 0.5)), 4, 2)
    problem = _problem(kin, 4, seed=5)
    plan = (torch.rand(3, 2, 4, generator=torch.Generator().manual_seed(6), dtype=F64) * 2 - 1) * 24
    ev, grad, hess = obj.second_order(problem, plan, torch.eye(8, dtype=F64).view(1, 2, 4, 8))
    p = plan.clone().requires_grad_(True)
    total = obj(problem, p).total
    (auto,) = torch.autograd.grad(total.sum(), p)
    torch.testing.assert_close(ev.total, total.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(grad, auto.flatten(1), atol=1e-10, rtol=1e-10)
    assert hess.shape == (3, 8, 8) and torch.allclose(hess, hess.transpose(1, 2))
    with pytest.raises(ValueError, match="plan_tangent"):
        obj.second_order(problem, plan, torch.eye(8, dtype=F64).view(1, 8, 8))
