"""nerf: the raw loss, exposure model, rendering maths, calibration recovery, checkpoints and resume."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.nerf.training.checkpoint import list_checkpoints, load_latest_checkpoint, save_checkpoint
from rawnerf.nerf.model.field import FieldConfig, level_resolutions, total_variation
from rawnerf.nerf.outputs.metrics import affine_fit, psnr, raw_psnr, ssim
from rawnerf.nerf.training import step as model_module
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.training.data import mean_radiance
from rawnerf.nerf.model.config import OptimConfig
from rawnerf.nerf.training.optim import log_linear_schedule, schedule_of
from rawnerf.nerf.model.camera import expose
from rawnerf.nerf.model.rawloss import LossWeighting, raw_loss, weighted_residual
from rawnerf.nerf.model.rays import Intrinsics, contract, pixel_rays, rays_to_ndc
from rawnerf.nerf.model.render import (
    RenderConfig,
    SceneSpace,
    composite,
    distortion_loss,
    far_end_share,
    ray_points,
    terminated,
)


def test_raw_loss_equals_formula_by_hand() -> None:
    pred = jnp.asarray([[0.5, 0.0, 1.0]], jnp.float32)
    target = jnp.asarray([[0.4, 0.01, 1.0]], jnp.float32)
    expected = np.mean([((0.5 - 0.4) / 0.501) ** 2, ((0.0 - 0.01) / 0.001) ** 2, 0.0])
    assert float(raw_loss(pred, target)) == pytest.approx(expected, rel=1e-5)


def test_raw_loss_gradient_uses_stopped_weight() -> None:
    # d/dp ((p - y) / (sg(p) + eps))^2 = 2 (p - y) / (p + eps)^2, the weight not differentiated.
    p, y = 0.2, 0.1
    g = jax.grad(lambda x: raw_loss(x[None, None], jnp.asarray([[y]], jnp.float32)))(jnp.float32(p))
    assert float(g) == pytest.approx(2 * (p - y) / (p + 1e-3) ** 2, rel=1e-5)


def test_raw_loss_minimiser_is_the_noisy_mean() -> None:
    """Unbiased: for noisy samples of a dark value the loss is stationary at their mean.

    Were the weight 1/(y_hat + eps) differentiated too, the minimum would move away
    from the mean and bias dark regions.
    """
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(0.002, 0.01, size=(20000, 1)), jnp.float32)
    mean = float(jnp.mean(y))
    grad = jax.grad(lambda c: raw_loss(jnp.full((20000, 1), c), y))
    assert abs(float(grad(jnp.float32(mean)))) < 1e-3 * abs(float(grad(jnp.float32(mean + 0.002))))
    assert float(grad(jnp.float32(mean - 0.001))) < 0 < float(grad(jnp.float32(mean + 0.001)))


@pytest.mark.parametrize("power", [0.5, 1.0, 1.5])
def test_weighted_loss_minimiser_is_the_noisy_mean_at_any_power(power: float) -> None:
    rng = np.random.default_rng(1)
    y = jnp.asarray(rng.normal(0.002, 0.01, size=(20000, 1)), jnp.float32)  # dark: the batch mean is near 0
    mean, w = float(jnp.mean(y)), LossWeighting(power=power)
    grad = jax.grad(lambda c: raw_loss(jnp.full((20000, 1), c), y, w))
    assert abs(float(grad(jnp.float32(mean)))) < 1e-3 * abs(float(grad(jnp.float32(mean + 0.002))))
    assert float(grad(jnp.float32(mean - 0.001))) < 0 < float(grad(jnp.float32(mean + 0.001)))


def test_loss_weighting_by_hand() -> None:
    # Two pixels, at 2 % and at half of white, each 10 % too bright; the batch's mean
    # target is the level where every power weighs a pixel as RawNeRF's loss does.
    truth = jnp.asarray([[0.02], [0.5]], jnp.float32)
    pred, eps = truth * 1.1, 1e-3
    level = float(jnp.mean(truth)) + eps
    np.testing.assert_array_equal(weighted_residual(pred, truth, LossWeighting(power=2.0)),
                                  (pred - truth) * (1.0 / (pred + eps)))  # fmt: skip
    for power in (0.5, 1.0, 1.5):
        r = np.asarray(weighted_residual(pred, truth, LossWeighting(power=power)))[:, 0].astype(np.float64)
        want = (np.asarray(pred - truth)[:, 0] * level ** (power / 2 - 1) / (np.asarray(pred)[:, 0] + eps) ** (power / 2))
        np.testing.assert_allclose(r, want, rtol=1e-5)
        # The bright pixel's share of the squared error grows as the power falls:
        # RawNeRF's weighs it ~600x less than the dark one, power 1 ~25x less.
        ratio = (r[0] / r[1]) ** 2 * (0.05 / 0.002) ** 2  # the weights alone: the residuals divided out
        assert ratio == pytest.approx(((0.55 + eps) / (0.022 + eps)) ** power, rel=1e-4)
    # Predictions at the batch's mean target weigh the same at every power.
    target = jnp.asarray([[0.2], [0.4]], jnp.float32)
    at_level = jnp.full((2, 1), 0.3, jnp.float32)
    for power in (0.5, 1.0, 1.5):
        assert float(raw_loss(at_level, target, LossWeighting(power=power))) == pytest.approx(
            float(raw_loss(at_level, target)), rel=1e-5)


@pytest.mark.parametrize("power", [1.0, 2.0])
@pytest.mark.parametrize("value", [0.0, 1e-8, 0.5, 1.0, 40.0])
@pytest.mark.parametrize("exposure", [1e-4, 1.0, 1e4])
def test_gradients_finite_at_extremes(value: float, exposure: float, power: float) -> None:
    rgb = jnp.full((4, 3), value, jnp.float32)
    calib = jnp.zeros((2, 3), jnp.float32)

    def loss(rgb: jnp.ndarray, calib: jnp.ndarray) -> jnp.ndarray:
        pred = expose(rgb, jnp.full((4,), exposure, jnp.float32), calib, jnp.asarray([0, 1, 1, 0], jnp.int32), 0)
        return raw_loss(pred, jnp.full((4, 3), 0.3, jnp.float32), LossWeighting(power=power))

    l, grads = jax.value_and_grad(loss, argnums=(0, 1))(rgb, calib)
    assert bool(jnp.isfinite(l)) and all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    # The reference group's calibration never moves.
    assert float(jnp.abs(grads[1][0]).sum()) == 0.0


def test_expose_clips_at_white_and_holds_reference() -> None:
    calib = jnp.asarray([[0.5, 0.5, 0.5], [0.1, -0.2, 0.0]], jnp.float32)
    out = expose(jnp.full((2, 3), 0.4, jnp.float32), jnp.asarray([1.0, 4.0], jnp.float32), calib, jnp.asarray([0, 1], jnp.int32), 0)
    np.testing.assert_allclose(np.asarray(out), [[0.4, 0.4, 0.4], [1.0, 1.0, 1.0]], rtol=1e-6)
    out = expose(jnp.full((1, 3), 0.1, jnp.float32), jnp.asarray([2.0], jnp.float32), calib, jnp.asarray([1], jnp.int32), 0)
    np.testing.assert_allclose(np.asarray(out), [[0.22, 0.16, 0.2]], rtol=1e-6)


def test_composite_by_hand() -> None:
    density = jnp.asarray([[0.0, 1e6, 5.0]], jnp.float32)
    radiance = jnp.asarray([[[9.0, 9.0, 9.0], [0.25, 0.5, 1.0], [7.0, 7.0, 7.0]]], jnp.float32)
    edges = jnp.asarray([[0.0, 0.1, 0.2, 0.3]], jnp.float32)
    depth = jnp.asarray([[1.0, 2.0, 3.0]], jnp.float32)
    out = composite(density, radiance, edges, depth)
    np.testing.assert_allclose(np.asarray(out["rgb"]), [[0.25, 0.5, 1.0]], rtol=1e-5)
    assert float(out["acc"][0]) == pytest.approx(1.0) and float(out["depth"][0]) == pytest.approx(2.0)


def test_distortion_loss_matches_quadratic_form() -> None:
    rng = np.random.default_rng(1)
    w = rng.random((3, 6)).astype(np.float32) / 6
    t = np.sort(rng.random((3, 7)).astype(np.float32), axis=1)
    m, d = 0.5 * (t[:, 1:] + t[:, :-1]), t[:, 1:] - t[:, :-1]
    ref = np.mean([(w[r][:, None] * w[r][None, :] * np.abs(m[r][:, None] - m[r][None, :])).sum() + (w[r] ** 2 * d[r]).sum() / 3 for r in range(3)])
    assert float(distortion_loss(jnp.asarray(w), jnp.asarray(t))) == pytest.approx(float(ref), rel=1e-5)


def test_ndc_maps_near_plane_and_infinity() -> None:
    k = Intrinsics(100.0, 100.0, 32.0, 24.0, 64, 48)
    o, d = pixel_rays(k, jnp.eye(4, dtype=jnp.float32)[None].repeat(2, 0), jnp.asarray([31.5, 0.0], jnp.float32), jnp.asarray([23.5, 0.0], jnp.float32))
    on, dn = rays_to_ndc(o, d, k, near=1.0)
    assert float(on[0, 2]) == pytest.approx(-1.0) and float((on + dn)[0, 2]) == pytest.approx(1.0)
    # A world point at depth 3 on the first ray lands at NDC z = 1 - 2 near / 3.
    t = (1 - 2 / 3 - on[0, 2]) / dn[0, 2]
    assert float(t) == pytest.approx((1 - 2 / 3 + 1) / 2, rel=1e-5)


def test_contract_keeps_unit_ball_and_bounds_infinity() -> None:
    x = jnp.asarray([[0.3, -0.2, 0.1], [1e6, 0.0, 0.0], [0.0, -3.0, 0.0]], jnp.float32)
    y = np.asarray(contract(x))
    np.testing.assert_allclose(y[0], [0.15, -0.1, 0.05], rtol=1e-6)
    assert np.linalg.norm(y[1]) == pytest.approx(1.0, abs=1e-5) and np.linalg.norm(y[2]) == pytest.approx((2 - 1 / 3) / 2, rel=1e-6)


def test_contract_samples_are_linear_to_inner_then_uniform_in_disparity() -> None:
    # Cameras 2.25 from the centre of a content-sized unit sphere: the linear half reaches 3.25.
    space = SceneSpace("contract", 0.5, 1000.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6), inner=3.25)
    origins = jnp.asarray([[0.0, 0.0, 2.25]], jnp.float32)
    directions = jnp.asarray([[0.0, 0.0, -1.0]], jnp.float32)
    mid = jnp.asarray([[0.0, 0.25, 0.5, 0.75, 1.0]], jnp.float32)
    pts, depth = ray_points(space, origins, directions, mid)
    # 1 / (1/3.25 + 0.5 (1/1000 - 1/3.25)) at three quarters: the midpoint in disparity.
    np.testing.assert_allclose(np.asarray(depth)[0], [0.5, 1.875, 3.25, 1.0 / (0.5 / 3.25 + 0.5 / 1000.0), 1000.0], rtol=1e-4)  # float32 disparity
    # The sample at the centre of the sphere (depth 2.25 lies between the 2nd and 3rd) stays uncontracted.
    _, centre = ray_points(space, origins, directions, jnp.asarray([[(2.25 - 0.5) / (2 * (3.25 - 0.5))]], jnp.float32))
    assert float(centre[0, 0]) == pytest.approx(2.25, rel=1e-5)
    np.testing.assert_allclose(np.asarray(pts)[0, 2], [0.0, 0.0, -0.5], atol=1e-6)  # depth 3.25: on the unit sphere


def _constant_scene(groups: np.ndarray, truth_scale: np.ndarray, relative: np.ndarray, value: np.ndarray) -> TrainData:
    """Frames of a uniform, diffuse scene: each frame's pixels = value x exposure x true channel scale."""
    n = len(groups)
    images = np.empty((n, 6, 8, 3), np.float16)
    for i in range(n):
        images[i] = (value * relative[i] * truth_scale[groups[i]])[None, None, :]
    poses = np.tile(np.eye(4, dtype=np.float32)[None], (n, 1, 1))
    return TrainData(jnp.asarray(images), jnp.asarray(poses), jnp.asarray(relative, jnp.float32), jnp.asarray(groups, jnp.int32))


def test_calibration_recovers_injected_miscalibration() -> None:
    """+-20% per-channel shutter errors of a 3-group bracket are learned to within 2%."""
    truth = np.asarray([[1.0, 1.0, 1.0], [1.2, 0.8, 1.1], [0.85, 1.15, 0.9]], np.float32)
    groups = np.asarray([0, 0, 1, 1, 2, 2])
    relative = np.asarray([1.0, 1.0, 4.0, 4.0, 0.25, 0.25], np.float32)
    data = _constant_scene(groups, truth, relative, np.asarray([0.08, 0.1, 0.06], np.float32))
    cfg = ModelConfig(
        field=FieldConfig(resolution=(4, 4, 4), levels=1, features=4, hidden=0),
        render=RenderConfig(samples=8),
        optim=OptimConfig(lr_init=5e-2, lr_final=5e-3, warmup_steps=10, total_steps=600, calibration_lr_scale=0.5),
        rays_per_step=256,
    )
    space = SceneSpace("box", 0.1, 2.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6))
    state = init_state(jax.random.PRNGKey(0), cfg, 3, mean_radiance(data))
    step = make_train_step(cfg, space, reference_group=0)
    key = jax.random.PRNGKey(1)
    for _ in range(600):
        state, metrics = step(state, data, key)
    learned = 1.0 + np.asarray(state.params["calibration"])
    np.testing.assert_allclose(learned[1:], truth[1:], rtol=0.02)
    np.testing.assert_array_equal(np.asarray(state.params["calibration"])[0], 0.0)
    assert not bool(metrics["skipped"])


def test_nan_step_is_skipped() -> None:
    cfg = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), features=4, hidden=8), render=RenderConfig(samples=4), rays_per_step=16)
    data = _constant_scene(np.zeros(2, int), np.ones((1, 3), np.float32), np.ones(2, np.float32), np.full(3, 0.1, np.float32))
    bad = data._replace(images=data.images.at[0, 0, 0, 0].set(jnp.nan))
    bad = bad._replace(images=jnp.full_like(bad.images, jnp.nan))
    space = SceneSpace("box", 0.1, 2.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6))
    state = init_state(jax.random.PRNGKey(0), cfg, 1)
    new, metrics = make_train_step(cfg, space, 0)(state, bad, jax.random.PRNGKey(0))
    assert bool(metrics["skipped"]) and int(new.step) == 1
    for a, b in zip(jax.tree_util.tree_leaves(new.params), jax.tree_util.tree_leaves(state.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_models_that_differ_only_in_their_schedule_share_one_compiled_step() -> None:
    # A run stretched to a time budget, or restored at a lower rate, must not compile its step
    # again, and each must still train at its own rate: Adam's first step moves every parameter
    # with a gradient by the learning rate (warm-up of one step: lr_init at step 0).
    base = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), features=4, hidden=8), render=RenderConfig(samples=4), rays_per_step=16,
                       optim=OptimConfig(lr_init=1e-2, lr_final=1e-3, warmup_steps=1, total_steps=100))  # fmt: skip
    slower = dataclasses.replace(base, optim=dataclasses.replace(base.optim, lr_init=1e-3, lr_final=1e-4, total_steps=700))
    data = _constant_scene(np.zeros(2, int), np.ones((1, 3), np.float32), np.ones(2, np.float32), np.full(3, 0.1, np.float32))
    space = SceneSpace("box", 0.1, 2.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6))
    state = init_state(jax.random.PRNGKey(0), base, 1)
    key = jax.random.PRNGKey(1)

    def largest_move(new) -> float:  # noqa: ANN001
        pairs = zip(jax.tree_util.tree_leaves(new.params["field"]), jax.tree_util.tree_leaves(state.params["field"]))
        return max(float(jnp.max(jnp.abs(a - b))) for a, b in pairs)

    fast, _ = make_train_step(base, space, 0)(state, data, key)
    compiled = model_module._model_step._cache_size()
    slow, _ = make_train_step(slower, space, 0)(state, data, key)
    assert model_module._model_step._cache_size() == compiled
    assert largest_move(fast) == pytest.approx(1e-2, rel=1e-4) and largest_move(slow) == pytest.approx(1e-3, rel=1e-4)


def test_checkpoint_round_trip_and_fallback(tmp_path: Path) -> None:
    cfg = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), features=4, hidden=8))
    state = init_state(jax.random.PRNGKey(3), cfg, 2)
    key = jax.random.PRNGKey(7)
    for s in (10, 20, 30, 40):
        save_checkpoint(tmp_path, state._replace(step=jnp.asarray(s, jnp.int32)), key, s, keep=3)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["ckpt_00000020.npz", "ckpt_00000030.npz", "ckpt_00000040.npz"]
    loaded, key_data, step = load_latest_checkpoint(tmp_path, state)
    assert step == 40 and int(loaded.step) == 40
    np.testing.assert_array_equal(key_data, np.asarray(key))
    # Corrupt the newest: the previous one is used, with a warning.
    newest = list_checkpoints(tmp_path)[-1]
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="checksum"):
        _, _, step = load_latest_checkpoint(tmp_path, state)
    assert step == 30


def test_metrics_against_known_values() -> None:
    rng = np.random.default_rng(0)
    y = rng.random((40, 50, 3)).astype(np.float32)
    # An affine copy scores perfectly after the fit; plain PSNR of a constant offset is known.
    assert raw_psnr(2.0 * y + 0.1, y) > 100
    assert psnr(y + 0.01, y) == pytest.approx(40.0, abs=1e-3)
    np.testing.assert_allclose(affine_fit(0.5 * y - 0.2, y), y, atol=1e-5)
    from skimage.metrics import structural_similarity

    z = np.clip(y + rng.normal(0, 0.1, y.shape), 0, 1).astype(np.float32)
    ref = structural_similarity(y, z, channel_axis=2, data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert ssim(y, z) == pytest.approx(ref, abs=0.01)


def test_opaque_far_interval_ends_every_ray() -> None:
    # A nearly empty ray: with an open end its light escapes; with the opaque end the
    # last sample takes all the light the ones before it left.
    density = jnp.asarray([[0.5, 0.5, 1e-6]], jnp.float32)
    radiance = jnp.asarray([[[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.0, 0.5, 2.0]]], jnp.float32)
    edges = jnp.asarray([[0.0, 0.1, 0.2, 0.3]], jnp.float32)
    depth = jnp.asarray([[1.0, 2.0, 3.0]], jnp.float32)
    open_ = composite(density, radiance, edges, depth)
    closed = composite(density, radiance, terminated(edges), depth)
    t_last = np.exp(-0.1)  # light left after the two samples of optical depth 0.05 each
    assert float(open_["acc"][0]) == pytest.approx(1.0 - t_last, abs=1e-5)
    assert float(closed["acc"][0]) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(np.asarray(closed["rgb"][0]), (1.0 - t_last) + t_last * np.asarray([0.0, 0.5, 2.0]), rtol=1e-5)
    grads = jax.grad(lambda d: composite(d, radiance, terminated(edges), depth)["rgb"].sum())(density)
    assert bool(jnp.all(jnp.isfinite(grads)))


def test_grid_pyramid_halves_from_the_finest_level() -> None:
    cfg = FieldConfig(resolution=(128, 96, 64), levels=3)
    assert level_resolutions(cfg) == [(32, 24, 16), (64, 48, 32), (128, 96, 64)]


def test_total_variation_of_a_ramp_by_hand() -> None:
    # One dense 8x6x4 level whose 2 features rise by 0.5 a cell along x (and are flat along
    # y and z): every +x neighbour differs by 0.5 in each feature, the others by 0, so the
    # mean squared difference is 0.25 along x and the sum over x, y and z is 0.25.
    res = (8, 6, 4)
    cfg = FieldConfig(resolution=res, levels=1, features=2)
    ix = np.arange(res[0], dtype=np.float32)[:, None, None] * np.ones(res, np.float32)
    table = jnp.asarray(np.stack([0.5 * ix, -0.5 * ix + 3.0], axis=-1).reshape(-1, 2))
    key = jax.random.PRNGKey(0)
    assert float(total_variation({"tables": [table]}, cfg, key)) == pytest.approx(0.25, rel=1e-6)
    assert float(total_variation({"tables": [jnp.full_like(table, 2.0)]}, cfg, key)) == 0.0
    # A hashed level has no grid neighbourhood: it adds nothing.
    hashed = FieldConfig(resolution=res, levels=1, features=2, hash_size=64)
    assert float(total_variation({"tables": [table[:64]]}, hashed, key)) == 0.0


def test_learning_rate_schedule_warms_up_then_decays_log_linearly() -> None:
    cfg = OptimConfig(lr_init=1e-2, lr_final=1e-4, warmup_steps=10, total_steps=100)
    lr = log_linear_schedule(schedule_of(cfg))
    assert float(lr(jnp.asarray(0.0))) == pytest.approx(1e-3, rel=1e-5)  # a tenth of the way up the warm-up
    assert float(lr(jnp.asarray(50.0))) == pytest.approx(1e-3, rel=1e-5)  # halfway in log between 1e-2 and 1e-4
    assert float(lr(jnp.asarray(100.0))) == pytest.approx(1e-4, rel=1e-5)
    late = log_linear_schedule(schedule_of(cfg), scale=0.5, delay=20)
    assert float(late(jnp.asarray(10.0))) == 0.0  # not started
    assert float(late(jnp.asarray(29.0))) == pytest.approx(0.5 * 1e-2 * (1e-2) ** (29 / 100), rel=1e-5)


def test_far_end_price_moves_light_from_the_background_onto_the_surface() -> None:
    # Two rays whose first sample is a half-transparent surface: the opaque far end takes
    # the light left behind it, and far_end_share is that share, 1 - scene opacity.
    density = jnp.asarray([[np.log(2.0) / 0.1, 1e-6, 1e-6], [np.log(4.0) / 0.1, 1e-6, 1e-6]], jnp.float32)
    edges = terminated(jnp.asarray([[0.0, 0.1, 0.2, 0.3]] * 2, jnp.float32))
    radiance = jnp.ones((2, 3, 3), jnp.float32)
    depth = jnp.asarray([[1.0, 2.0, 3.0]] * 2, jnp.float32)
    out = composite(density, radiance, edges, depth)
    assert float(far_end_share(out["weights"])) == pytest.approx((0.5 + 0.25) / 2, rel=1e-4)
    # Its gradient raises the surface's density: paying for the background makes the field place it.
    grad = jax.grad(lambda d: far_end_share(composite(d, radiance, edges, depth)["weights"]))(density)
    assert float(grad[0, 0]) < 0.0 and float(grad[1, 0]) < 0.0


def test_far_end_price_needs_an_opaque_far_end() -> None:
    space = SceneSpace("ndc", 1.0, 10.0, Intrinsics(fx=8.0, fy=8.0, cx=4.0, cy=4.0, width=8, height=8), start=1.0)
    cfg = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), hidden=8), render=RenderConfig(samples=4, far="open"),
                      rays_per_step=16, far_end_weight=0.1)
    with pytest.raises(ValueError, match="opaque far end"):
        make_train_step(cfg, space, 0)
