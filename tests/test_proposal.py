"""Proposal sampling: the interlevel loss by hand, resampling onto a surface, and a field that learns through it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rawnerf.nerf.model.field import FieldConfig
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.model.config import OptimConfig
from rawnerf.nerf.training.presets import preset
from rawnerf.nerf.model.proposal import (
    ProposalConfig,
    init_proposal,
    interlevel_loss,
    query_proposal_density,
    resample_edges,
)
from rawnerf.nerf.model.rays import Intrinsics, pixel_rays
from rawnerf.nerf.model.render import RenderConfig, SceneSpace, composite_weights, render_rays, sample_along_rays
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.plan import model_for_run
from rawnerf.nerf.model.config import model_from_json, model_to_json


def test_interlevel_loss_by_hand() -> None:
    """Zero where the proposal bounds the field; max(0, w - bound)^2 / w where it does not."""
    edges_p = jnp.asarray([[0.0, 0.25, 0.5, 0.75, 1.0]], jnp.float32)
    weights_p = jnp.asarray([[0.1, 0.6, 0.2, 0.1]], jnp.float32)
    # Field intervals: [0, 0.3] overlaps proposal bins 0 and 1 (bound 0.7); [0.3, 0.5] bin 1 (0.6);
    # [0.5, 1] bins 2 and 3 (0.3).
    edges = jnp.asarray([[0.0, 0.3, 0.5, 1.0]], jnp.float32)
    weights = jnp.asarray([[0.2, 0.9, 0.5]], jnp.float32)
    want = (0.9 - 0.6) ** 2 / 0.9 + (0.5 - 0.3) ** 2 / 0.5
    assert float(interlevel_loss(edges, weights, edges_p, weights_p)) == pytest.approx(want, rel=1e-5)
    assert float(interlevel_loss(edges_p, weights_p, edges_p, weights_p)) == pytest.approx(0.0, abs=1e-7)
    # The field's weights are read without gradient: only the proposal learns from it.
    g_field, g_prop = jax.grad(lambda w, wp: interlevel_loss(edges, w, edges_p, wp), argnums=(0, 1))(weights, weights_p)
    np.testing.assert_array_equal(np.asarray(g_field), 0.0)
    assert float(g_prop[0, 1]) < 0.0 and float(g_prop[0, 0]) == 0.0  # more mass in bin 1 lowers it; bin 0 bounds nothing short


def test_resampling_puts_the_samples_on_the_proposed_surface() -> None:
    edges_p = jnp.broadcast_to(jnp.linspace(0.0, 1.0, 65, dtype=jnp.float32)[None], (3, 65))
    weights_p = jnp.zeros((3, 64), jnp.float32).at[:, 40].set(1.0)  # a thin surface in [0.625, 0.640625]
    for key in (None, jax.random.PRNGKey(0)):
        edges = np.asarray(resample_edges(key, edges_p, weights_p, 33, padding=0.01))
        assert np.all(np.diff(edges, axis=-1) >= 0.0) and np.all(edges[:, 0] == 0.0) and np.all(edges[:, -1] == 1.0)
        mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
        near = np.mean((mids > 0.6) & (mids < 0.66))  # the surface, with the 2-tap blur's neighbours
        assert near > 0.6, near  # uniform sampling would put 6 % there


def test_proposal_learns_an_envelope_of_a_surface() -> None:
    """Taught by the interlevel loss alone, the proposal grid finds a wall and resampling puts the samples on it."""
    proposal = ProposalConfig(samples=32, resolution=8)
    space = SceneSpace("box", 0.1, 2.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6))
    r = 64
    xy = jax.random.uniform(jax.random.PRNGKey(0), (r, 2), jnp.float32, -0.5, 0.5)
    origins = jnp.concatenate([xy, jnp.ones((r, 1), jnp.float32)], axis=-1)
    directions = jnp.broadcast_to(jnp.asarray([0.0, 0.0, -1.0], jnp.float32), (r, 3))
    # The field's weight: all of it in the interval holding the wall at z = 0 (t = 1, u = 0.9 / 1.9).
    fine = jnp.broadcast_to(jnp.linspace(0.0, 1.0, 65, dtype=jnp.float32)[None], (r, 65))
    wall = int(0.9 / 1.9 * 64)
    target = jnp.zeros((r, 64), jnp.float32).at[:, wall].set(0.95)

    def loss(params: dict, key: jax.Array) -> jnp.ndarray:
        u_p, pts_p, _ = sample_along_rays(space, origins, directions, proposal.samples, key)
        weights_p = composite_weights(query_proposal_density(params, proposal, pts_p), u_p)
        return interlevel_loss(fine, target, u_p, weights_p)

    params = init_proposal(proposal)
    opt = optax.chain(optax.scale_by_adam(), optax.scale(-0.1))
    opt_state = opt.init(params)

    @jax.jit
    def step(params: dict, opt_state: optax.OptState, key: jax.Array) -> tuple[dict, optax.OptState, jnp.ndarray]:
        value, g = jax.value_and_grad(loss)(params, key)
        with jax.numpy_dtype_promotion("standard"):  # optax's Adam raises a float to an int32 count
            updates, opt_state = opt.update(g, opt_state)
        return optax.apply_updates(params, updates), opt_state, value

    first = None
    for i in range(200):
        params, opt_state, value = step(params, opt_state, jax.random.PRNGKey(i))
        first = float(value) if first is None else first
    assert float(value) < 0.05 * first

    @jax.jit
    def resampled(params: dict) -> jnp.ndarray:
        u_p, pts_p, _ = sample_along_rays(space, origins, directions, proposal.samples, None)
        weights_p = composite_weights(query_proposal_density(params, proposal, pts_p), u_p)
        return resample_edges(None, u_p, weights_p, 17, proposal.padding)

    edges = np.asarray(resampled(params))
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    near = np.mean(np.abs(mids - 0.9 / 1.9) < 0.1, axis=-1)
    assert np.all(near > 0.5), near  # uniform samples: 20 % within 0.1 of the wall


def test_field_with_proposal_trains_and_saves() -> None:
    """A model with a proposal grid trains, fits a flat scene, keeps its two losses apart and round-trips its config."""
    rng = np.random.default_rng(0)
    h, w = 6, 8
    intr = Intrinsics(8.0, 8.0, 4.0, 3.0, w, h)
    images = np.full((2, h, w, 3), 0.2, np.float32) + rng.normal(0, 1e-3, (2, h, w, 3)).astype(np.float32)
    poses = np.tile(np.eye(4, dtype=np.float32)[None], (2, 1, 1))
    data = TrainData(jnp.asarray(images), jnp.asarray(poses), jnp.ones((2,), jnp.float32), jnp.zeros((2,), jnp.int32))
    space = SceneSpace("box", 0.1, 2.0, intr)
    cfg = ModelConfig(
        field=FieldConfig(resolution=(8, 8, 8), levels=1, features=4, hidden=8),
        render=RenderConfig(samples=8, proposal=ProposalConfig(samples=32, resolution=8)),
        optim=OptimConfig(lr_init=5e-2, lr_final=5e-3, warmup_steps=10, total_steps=200),
        rays_per_step=64,
    )
    assert model_from_json(model_to_json(cfg)) == cfg
    saved_before_proposals = model_to_json(cfg)
    del saved_before_proposals["render"]["proposal"]
    assert model_from_json(saved_before_proposals).render.proposal is None
    state = init_state(jax.random.PRNGKey(0), cfg, 1, np.full(3, 0.2, np.float32))
    start = state.params
    pose = jnp.broadcast_to(jnp.asarray(poses[0]), (w, 4, 4))
    origins, directions = pixel_rays(intr, pose, jnp.arange(w, dtype=jnp.float32) + 0.5, jnp.full((w,), 3.5, jnp.float32))
    # Each learns from its own loss only: the proposal from the interlevel loss, the field from the colour.
    def losses(field: dict) -> tuple[jnp.ndarray, jnp.ndarray]:
        out = render_rays(field, cfg.field, space, cfg.render, origins, directions, jax.random.PRNGKey(5))
        return out["proposal_loss"], jnp.mean(jnp.square(out["rgb"] - 0.3))

    # A denser field than the flat proposal expects, so the proposal's loss is not 0. (Jitted: op by
    # op, the render and its gradients compile some 300 small programs.)
    dense = {**start["field"], "bias": start["field"]["bias"].at[0].add(5.0)}
    value, g_prop = jax.jit(jax.value_and_grad(lambda f: losses(f)[0]))(dense)
    g_rgb = jax.jit(jax.grad(lambda f: losses(f)[1]))(dense)
    assert float(value) > 1e-4
    for k in g_prop:
        leaves_p, leaves_c = jax.tree_util.tree_leaves(g_prop[k]), jax.tree_util.tree_leaves(g_rgb[k])
        if k == "proposal":
            assert all(np.all(np.asarray(g) == 0.0) for g in leaves_c)
            assert any(np.any(np.asarray(g) != 0.0) for g in leaves_p)
        else:
            assert all(np.all(np.asarray(g) == 0.0) for g in leaves_p), k
            assert any(np.any(np.asarray(g) != 0.0) for g in leaves_c), k
    step = make_train_step(cfg, space, reference_group=0)
    key = jax.random.PRNGKey(1)
    for _ in range(200):
        state, metrics = step(state, data, key)
    assert not bool(metrics["skipped"])

    out = jax.jit(lambda f: render_rays(f, cfg.field, space, cfg.render, origins, directions, None))(state.params["field"])
    assert float(jnp.max(jnp.abs(out["rgb"] - 0.2))) < 0.02
    assert np.isfinite(float(out["proposal_loss"]))
    uniform = dataclasses.replace(cfg.render, proposal=None)
    assert "proposal_loss" not in jax.eval_shape(lambda f: render_rays(f, cfg.field, space, uniform, origins, directions, None), state.params["field"])


def test_every_preset_samples_by_its_proposal_grid_unless_told_otherwise() -> None:
    for name in ("fast", "balanced", "quality"):
        assert preset(name).render.proposal == ProposalConfig()
    fast = preset("fast")
    uniform = model_for_run(fast, RunConfig(sampler="uniform"))
    assert uniform.render.proposal is None
    assert model_for_run(uniform, RunConfig(sampler="proposal")).render.proposal == ProposalConfig()
    assert model_for_run(fast, RunConfig()).render.proposal == ProposalConfig()
    # The choice survives a saved config, so a resumed run samples as it trained.
    assert model_from_json(model_to_json(uniform)).render.proposal is None
    assert model_from_json(model_to_json(fast)).render.proposal == ProposalConfig()
