"""The RawNeRF reference baseline: encoding, importance resampling, the train step and the renderer."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.model.proposal import resample_edges, stratified_edges
from rawnerf.nerf.model.rays import Intrinsics, pixel_rays
from bench.reference import (
    PAPER_REFERENCE,
    ReferenceConfig,
    encoding_width,
    init_reference,
    make_reference_renderer,
    make_reference_step,
    positional_encoding,
    reference_config,
    render_reference_rays,
)
from rawnerf.nerf.model.render import SceneSpace, parameter_range, ray_points, sample_along_rays, sample_edges

#: A small network with the reference's structure (skip, bottleneck, colour branch), for speed.
TINY = ReferenceConfig(
    position_frequencies=4, direction_frequencies=2, depth=4, width=32, skip_layer=2, colour_width=16,
    coarse_samples=8, fine_samples=8, rays_per_step=32,
)  # fmt: skip
INTR = Intrinsics(fx=6.0, fy=6.0, cx=3.0, cy=2.0, width=6, height=4)
SPACE = SceneSpace(parameterisation="ndc", near=1.0, far=1e6, intrinsics=INTR, start=1.5)


def test_positional_encoding_shape_and_values() -> None:
    x = np.array([[0.5, -1.0, 2.0], [0.0, 0.25, -0.75]], np.float32)
    enc = np.asarray(positional_encoding(jnp.asarray(x), 3))
    assert enc.shape == (2, 21) and enc.dtype == np.float32 and encoding_width(3, 3) == 21
    expected = np.concatenate([x] + [np.sin(2.0**k * x) for k in range(3)] + [np.cos(2.0**k * x) for k in range(3)], axis=-1)
    np.testing.assert_allclose(enc, expected, atol=1e-6)
    # Leading axes pass through; the paper's 10 and 4 octaves give 63 and 27 channels.
    assert positional_encoding(jnp.zeros((4, 5, 3), jnp.float32), 10).shape == (4, 5, 63)
    assert encoding_width(3, 4) == 27
    assert PAPER_REFERENCE.coarse_samples == PAPER_REFERENCE.fine_samples == 128


def test_resampling_is_sorted_within_the_interval_and_follows_the_weights() -> None:
    edges = stratified_edges(4, 32, None)
    np.testing.assert_allclose(np.asarray(edges[0]), np.linspace(0.0, 1.0, 33), atol=1e-7)
    weights = jnp.zeros((4, 32), jnp.float32).at[:, 20].set(1.0)
    for key in (None, jax.random.PRNGKey(3)):
        new = np.asarray(resample_edges(key, edges, weights, 65))
        assert new.shape == (4, 65) and new.dtype == np.float32
        assert np.all(np.diff(new, axis=-1) >= 0.0)
        np.testing.assert_allclose(new[:, 0], 0.0, atol=1e-7)
        np.testing.assert_allclose(new[:, -1], 1.0, atol=1e-6)
        mid = 0.5 * (new[:, 1:] + new[:, :-1])
        # Blurred weights put 2 of 2.32 units of mass in bins 19..21 (padding 0.01 in each of 32).
        near_peak = np.mean((mid >= 19 / 32) & (mid <= 22 / 32))
        assert 0.8 < near_peak < 0.95, near_peak
    # Uniform weights give back uniform edges exactly (deterministic positions).
    flat = np.asarray(resample_edges(None, edges, jnp.ones((4, 32), jnp.float32), 17))
    np.testing.assert_allclose(flat, np.broadcast_to(np.linspace(0.0, 1.0, 17), (4, 17)), atol=1e-6)
    # Stratified coarse edges are jittered, ordered and span [0, 1].
    jittered = np.asarray(stratified_edges(4, 32, jax.random.PRNGKey(1)))
    assert np.all(np.diff(jittered, axis=-1) >= 0.0) and np.all(jittered[:, [0, -1]] == [0.0, 1.0])
    assert not np.allclose(jittered, np.asarray(edges))


@pytest.mark.parametrize("parameterisation", ["ndc", "contract", "box"])
def test_samples_and_points_agree_with_the_fast_renderer(parameterisation: str) -> None:
    near = 1.0 if parameterisation == "ndc" else 0.5
    space = SceneSpace(parameterisation=parameterisation, near=near, far=8.0, intrinsics=INTR, start=2.0)
    poses = jnp.broadcast_to(jnp.eye(4, dtype=jnp.float32).at[:3, 3].set(jnp.asarray([0.1, -0.2, 0.3], jnp.float32)), (3, 4, 4))
    o, d = pixel_rays(INTR, poses, jnp.asarray([0.0, 2.5, 5.0], jnp.float32), jnp.asarray([0.0, 1.0, 3.0], jnp.float32))
    u, pts, depth = sample_along_rays(space, o, d, 16, None)
    edges = sample_edges(space, 3, 16, None)
    np.testing.assert_allclose(np.asarray(edges), np.asarray(u), atol=1e-6)
    lo, hi = parameter_range(space)
    if parameterisation == "ndc":  # from depth 2 (start) to 8 (far): NDC 1 - 1/z
        assert (lo, hi) == (0.5, 0.875)
    else:
        assert (lo, hi) == (0.0, 1.0)
    jittered = np.asarray(sample_edges(space, 3, 16, jax.random.PRNGKey(0)))
    assert np.all(np.diff(jittered, axis=-1) >= 0) and np.allclose(jittered[:, [0, -1]], [lo, hi])
    mine, my_depth = ray_points(space, o, d, 0.5 * (edges[:, 1:] + edges[:, :-1]))
    np.testing.assert_allclose(np.asarray(mine), np.asarray(pts), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(my_depth), np.asarray(depth), rtol=1e-6)


def _tiny_data() -> TrainData:
    rng = np.random.default_rng(0)
    poses = np.stack([np.eye(4, dtype=np.float32)] * 2)
    poses[1, 0, 3] = 0.05
    return TrainData(
        images=jnp.asarray(rng.uniform(0.0, 0.2, (2, 4, 6, 3)).astype(np.float16)),
        world_from_cam=jnp.asarray(poses),
        relative_exposure=jnp.asarray([1.0, 0.5], jnp.float32),
        group=jnp.asarray([0, 1], jnp.int32),
    )


def test_reference_step_runs_under_strict_promotion_with_finite_gradients() -> None:
    assert jax.config.jax_numpy_dtype_promotion == "strict"  # conftest
    cfg = reference_config(20, TINY)
    assert cfg.optim.lr_init == 1e-3 and cfg.optim.lr_final == 1e-5 and cfg.optim.warmup_steps == 2
    data = _tiny_data()
    state = init_reference(jax.random.PRNGKey(0), cfg, num_groups=2, radiance=np.array([0.1, 0.1, 0.1]))
    assert state.params["calibration"].shape == (2, 3)
    assert len(state.params["field"]["coarse"]["trunk"]) == 4
    assert state.params["field"]["fine"]["trunk"][2]["w"].shape == (32 + encoding_width(3, 4), 32)  # skip
    step = make_reference_step(cfg, SPACE, reference_group=0)
    key = jax.random.PRNGKey(7)
    s = state
    losses = []
    for _ in range(3):
        s, m = step(s, data, key)
        assert not bool(m["skipped"])
        losses.append(float(m["loss"]))
    assert np.all(np.isfinite(losses)) and losses[0] > 0 and int(s.step) == 3
    # A step that is not skipped had finite gradients; they reach every layer of both MLPs
    # (Adam moves a parameter only where its gradient is non-zero).
    for p in ("coarse", "fine"):
        for path in (("trunk", 0, "w"), ("trunk", 3, "b"), ("density", "w"), ("colour_hidden", "w"), ("colour", "b")):
            old, new = state.params["field"][p], s.params["field"][p]
            for k in path:
                old, new = old[k], new[k]
            assert new.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(new)))
            assert not np.array_equal(np.asarray(old), np.asarray(new)), (p, path)
    assert np.any(np.asarray(s.params["calibration"]) == 0.0)  # the reference group's row stays at 0


def test_reference_renderer_gives_full_images() -> None:
    cfg = dataclasses.replace(TINY, fine_samples=12)
    state = init_reference(jax.random.PRNGKey(2), cfg, 1, np.array([0.2, 0.1, 0.05]))
    render = make_reference_renderer(cfg, SPACE, chunk=16)  # 24 pixels: one padded chunk
    pose = np.eye(4, dtype=np.float32)
    out = render(state.params["field"], pose)
    assert set(out) == {"rgb", "depth", "acc"}
    assert out["rgb"].shape == (4, 6, 3) and out["depth"].shape == (4, 6) and out["acc"].shape == (4, 6)
    assert all(v.dtype == np.float32 and np.all(np.isfinite(v)) for v in out.values())
    assert np.all((out["acc"] >= 0.0) & (out["acc"] <= 1.0 + 1e-6))
    # Deterministic, and pixel by pixel the same as rendering the rays directly.
    again = render(state.params["field"], pose)
    np.testing.assert_array_equal(out["rgb"], again["rgb"])
    o, d = pixel_rays(INTR, jnp.broadcast_to(jnp.asarray(pose), (1, 4, 4)), jnp.asarray([4.0], jnp.float32), jnp.asarray([2.0], jnp.float32))
    direct = jax.jit(lambda f: render_reference_rays(f, cfg, SPACE, o, d, None)["fine"]["rgb"])(state.params["field"])
    np.testing.assert_allclose(out["rgb"][2, 4], np.asarray(direct)[0], rtol=1e-5)
