"""Pose refinement (nerf/poserefine.py): the correction's algebra, its decision, and what
training and evaluation do with it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rawnerf.nerf.model.poserefine import decide_pose_refinement
from rawnerf.nerf.model.config import OptimConfig
from rawnerf.nerf.training.optim import make_optimizer
from rawnerf.nerf.model.poserefine import (
    AlignConfig,
    PoseRefineConfig,
    align_poses,
    init_pose_refinement,
    pose_penalty,
    refine_poses,
    rotation_from_vector,
)


@pytest.mark.parametrize("scale", [0.0, 1e-7, 1e-4, 0.02, 1.0, 3.0])
def test_rotation_from_vector_matches_scipy(scale: float) -> None:
    rng = np.random.default_rng(0)
    omega = (rng.normal(size=(5, 3)) * scale).astype(np.float32)
    got = np.asarray(rotation_from_vector(jnp.asarray(omega)))
    want = Rotation.from_rotvec(omega.astype(np.float64)).as_matrix()
    np.testing.assert_allclose(got, want, atol=2e-6)
    np.testing.assert_allclose(got @ np.swapaxes(got, -1, -2), np.broadcast_to(np.eye(3), got.shape), atol=2e-6)


def test_rotation_gradient_is_finite_at_zero() -> None:
    """The corrections start at 0: the gradient there must be the cross-product one, not NaN."""
    v = jnp.asarray([0.0, 0.0, 1.0], jnp.float32)
    grad = jax.jacobian(lambda w: rotation_from_vector(w) @ v)(jnp.zeros(3, jnp.float32))
    # d(R v)/d omega at 0 is -[v]_x: rotating the z axis about x tips it to -y, about y to +x.
    want = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(grad), want, atol=1e-6)


def _pose(rotvec: tuple[float, float, float], centre: tuple[float, float, float]) -> np.ndarray:
    m = np.eye(4, dtype=np.float32)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = centre
    return m


def test_refine_poses_by_hand() -> None:
    """Zero leaves a pose; a correction turns the camera about its centre and moves it along its own axes."""
    pose = _pose((0.0, np.pi / 2, 0.0), (1.0, 2.0, 3.0))  # camera x axis points along world -z
    same = np.asarray(refine_poses(jnp.asarray(pose), jnp.zeros(6, jnp.float32)))
    np.testing.assert_allclose(same, pose, atol=1e-6)
    moved = np.asarray(refine_poses(jnp.asarray(pose), jnp.asarray([0, 0, 0, 0.5, 0, 0], jnp.float32)))
    np.testing.assert_allclose(moved[:3, 3], [1.0, 2.0, 2.5], atol=1e-6)  # half a unit along its own x
    np.testing.assert_allclose(moved[:3, :3], pose[:3, :3], atol=1e-6)
    turned = np.asarray(refine_poses(jnp.asarray(pose), jnp.asarray([0, 0, 0.1, 0, 0, 0], jnp.float32)))
    np.testing.assert_allclose(turned[:3, 3], pose[:3, 3], atol=1e-6)
    want = pose[:3, :3] @ Rotation.from_rotvec([0, 0, 0.1]).as_matrix()
    np.testing.assert_allclose(turned[:3, :3], want, atol=1e-6)
    np.testing.assert_array_equal(turned[3], [0, 0, 0, 1])


def test_pose_penalty_and_init() -> None:
    params = init_pose_refinement(4)
    assert params["delta"].shape == (4, 6) and params["delta"].dtype == jnp.float32
    assert float(pose_penalty(params, PoseRefineConfig())) == 0.0
    params = {"delta": jnp.full((4, 6), 0.1, jnp.float32)}
    assert float(pose_penalty(params, PoseRefineConfig(weight=2.0))) == pytest.approx(2.0 * 0.01, rel=1e-5)


def test_align_poses_finds_the_minimum_of_its_loss() -> None:
    """The aligner only sees a loss of the corrections: on a quadratic bowl it must reach the bottom."""
    target = jnp.asarray([[0.01, -0.02, 0.005, 0.03, 0.0, -0.01], [0.0, 0.004, 0.0, -0.02, 0.01, 0.0]], jnp.float32)

    def loss(delta: jnp.ndarray, fixed: jnp.ndarray, key: jax.Array) -> jnp.ndarray:
        return jnp.sum(jnp.square(delta - fixed))

    delta = align_poses(loss, target, 2, jax.random.PRNGKey(0), AlignConfig(steps=300))
    np.testing.assert_allclose(np.asarray(delta), np.asarray(target), atol=1e-3)


def test_pose_corrections_learn_late_and_slowly() -> None:
    """The pose group waits ``pose_delay`` of the run and steps at ``pose_lr_scale`` of the field's rate."""
    cfg = OptimConfig(total_steps=100, warmup_steps=1, pose_delay=0.2, pose_lr_scale=0.05)
    opt = make_optimizer(cfg, part_groups=("pose",))
    params = {"field": {"w": jnp.zeros(3, jnp.float32)}, "calibration": jnp.zeros((1, 3), jnp.float32), "pose": init_pose_refinement(2)}
    grads = jax.tree_util.tree_map(jnp.ones_like, params)
    state = opt.init(params)
    with jax.numpy_dtype_promotion("standard"):
        for step in range(25):
            updates, state = opt.update(grads, state, params)
            if step < 19:
                assert float(jnp.max(jnp.abs(updates["pose"]["delta"]))) == 0.0
    field_step = float(jnp.abs(updates["field"]["w"][0]))
    pose_step = float(jnp.abs(updates["pose"]["delta"][0, 0]))
    assert pose_step == pytest.approx(0.05 * field_step, rel=1e-3)


def test_pose_refinement_decision() -> None:
    assert decide_pose_refinement("on").on
    assert not decide_pose_refinement("off").on
    auto = decide_pose_refinement("auto")
    assert not auto.on and "30 %" in auto.reason  # off, with the measured reason
