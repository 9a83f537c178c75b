"""The optional model parts (issue 8) and what switches them on: transient head, appearance
gains, sensor-site sampling, the scene analysis, and their plumbing through train and develop."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.model.appearance import APPEARANCE_RATIO, decide_appearance
from rawnerf.nerf.model.parts import Decision
from rawnerf.nerf.model.transient import decide_transients, min_region_px
from rawnerf.nerf.training.analysis import ProbeFit, appearance_evidence, transient_evidence
from rawnerf.nerf.model.appearance import AppearanceConfig, frame_gains, gains, init_appearance
from rawnerf.nerf.model.field import FieldConfig
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.sites import SiteLayout
from rawnerf.nerf.model.loss import TrainData
from rawnerf.nerf.training.step import init_state, make_train_step
from rawnerf.nerf.model.images import make_transient_renderer
from rawnerf.nerf.model.config import OptimConfig
from rawnerf.nerf.model.rawloss import LossWeighting, raw_loss
from rawnerf.nerf.model.rays import Intrinsics
from rawnerf.nerf.model.render import RenderConfig, SceneSpace, composite, terminated
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.model.config import model_from_json, model_to_json
from rawnerf.nerf.training.data import noise_profiles
from rawnerf.nerf.training.loop import train
from rawnerf.nerf.model.transient import (
    TransientConfig,
    composite_transient,
    masked_raw_loss,
    transient_loss,
    uncertainty_floor,
)
from rawnerf.rawio import Metadata
from rawnerf.synth.capture import make_capture, write_object_masks, write_true_poses
from rawnerf.synth.presets import preset_by_name

# --- sensor sites -----------------------------------------------------------------------------


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_site_layout_puts_each_channel_at_its_site(pattern: str) -> None:
    layout = SiteLayout.from_cfa(pattern)
    offsets, weights = np.asarray(layout.offsets), np.asarray(layout.weights)
    assert layout.count == 4 and weights.sum(axis=0).tolist() == [1.0, 1.0, 1.0]
    for k, letter in enumerate(pattern):
        dy, dx = divmod(k, 2)
        # Site (dy, dx) of the 2x2 tile: a quarter binned pixel left/up (0) or right/down (1).
        assert offsets[k].tolist() == [-0.25 if dx == 0 else 0.25, -0.25 if dy == 0 else 0.25]
        assert weights[k, "RGB".index(letter)] == (0.5 if letter == "G" else 1.0)
    # Binning four site values: R and B from their sites, G the mean of the two.
    site_values = jnp.asarray(np.arange(12, dtype=np.float32).reshape(4, 3))
    binned = np.asarray(layout.bin(site_values))
    r, b = pattern.index("R"), pattern.index("B")
    g = [k for k, c in enumerate(pattern) if c == "G"]
    assert binned.tolist() == [3.0 * r, (3.0 * g[0] + 1 + 3.0 * g[1] + 1) / 2, 3.0 * b + 2]
    with pytest.raises(ValueError, match="Bayer"):
        SiteLayout.from_cfa("RGBW")


def test_pixel_centre_layout_is_one_ray() -> None:
    layout = SiteLayout()
    rgb = jnp.asarray([[[0.2, 0.3, 0.4]]], jnp.float32)  # (1, K=1, 3)
    np.testing.assert_allclose(np.asarray(layout.bin(rgb)), [[0.2, 0.3, 0.4]])


# --- transient head ---------------------------------------------------------------------------


def _edges(r: int, s: int) -> jnp.ndarray:
    return jnp.broadcast_to(jnp.linspace(0.0, 1.0, s + 1, dtype=jnp.float32), (r, s + 1))


def test_empty_transient_field_leaves_the_static_composite() -> None:
    cfg = TransientConfig()
    key = jax.random.PRNGKey(0)
    density = jax.random.uniform(key, (5, 8), jnp.float32, 0.0, 20.0)
    radiance = jax.random.uniform(jax.random.fold_in(key, 1), (5, 8, 3), jnp.float32)
    u = _edges(5, 8)
    static = composite(density, radiance, u, jnp.zeros((5, 8), jnp.float32))
    both = composite_transient(density, radiance, jnp.zeros((5, 8)), radiance, jnp.ones((5, 8)), u, cfg)
    np.testing.assert_allclose(np.asarray(both["rgb"]), np.asarray(static["rgb"]), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(both["transient_opacity"]), 0.0)
    np.testing.assert_array_equal(np.asarray(both["uncertainty"]), 0.0)


def test_transient_composite_by_hand() -> None:
    """One interval of width 1: static density ln 2, transient ln 2 (each alpha 1/2, T = 1)."""
    cfg = TransientConfig(beta_min=0.1)
    ln2 = np.float32(np.log(2.0))
    out = composite_transient(
        jnp.full((1, 1), ln2), jnp.full((1, 1, 3), 2.0), jnp.full((1, 1), ln2), jnp.full((1, 1, 3), 4.0),
        jnp.full((1, 1), 0.6), _edges(1, 1), cfg,
    )  # fmt: skip
    # C = 1/2 * 2 + 1/2 * 4 = 3; A_t = 1/2; uncertainty above the floor = 1/2 * 0.6.
    np.testing.assert_allclose(np.asarray(out["rgb"]), [[3.0, 3.0, 3.0]], rtol=1e-6)
    assert float(out["transient_opacity"][0]) == pytest.approx(0.5, rel=1e-6)
    assert float(out["uncertainty"][0]) == pytest.approx(0.3, rel=1e-6)


def test_transient_composite_with_an_opaque_static_far_end() -> None:
    """The far end is the static background: it takes the light both fields leave, and
    none of it counts as transient opacity (nor would a transient at the far end)."""
    cfg = TransientConfig()
    density = jnp.asarray([[0.5, 1e-3]], jnp.float32)
    radiance = jnp.asarray([[[1.0, 1.0, 1.0], [0.0, 0.5, 2.0]]], jnp.float32)
    d_t = jnp.asarray([[0.5, 3.0]], jnp.float32)
    u = _edges(1, 2)
    both = composite_transient(density, radiance, d_t, jnp.full((1, 2, 3), 4.0), jnp.ones((1, 2)), u, cfg, terminated(u))
    width = float(u[0, 1] - u[0, 0])
    a = 1.0 - np.exp(-0.5 * width)  # each field's alpha in the first interval
    t = np.exp(-1.0 * width)  # the light both leave for the far end
    assert float(both["transient_opacity"][0]) == pytest.approx(a, rel=1e-5)
    np.testing.assert_allclose(np.asarray(both["rgb"][0]), a * 1.0 + a * 4.0 + t * np.asarray([0.0, 0.5, 2.0]), rtol=1e-5)
    static = composite(density, radiance, terminated(u), jnp.zeros((1, 2), jnp.float32))
    assert float(static["acc"][0]) == pytest.approx(1.0, abs=1e-6)

def test_transient_loss_formula_and_floor() -> None:
    cfg = TransientConfig(beta_min=0.1, lambda_u=0.01, binary_weight=0.05)
    residual = jnp.asarray([[0.2, -0.1, 0.0], [0.3, 0.3, 0.3]], jnp.float32)
    floor = jnp.asarray([0.1, 0.2], jnp.float32)
    uncertainty = jnp.asarray([0.0, 0.2], jnp.float32)  # beta = 0.1 and 0.4
    density = jnp.asarray([[1.0, 3.0]], jnp.float32)
    opacity = jnp.asarray([0.0, 0.5], jnp.float32)
    data = np.mean([
        2 * 0.1**2 * (np.mean([0.04, 0.01, 0.0]) / (2 * 0.1**2) + 0.0),
        2 * 0.2**2 * (0.09 / (2 * 0.4**2) + np.log(2.0)),
    ])  # fmt: skip
    expected = data + 2 * 0.1**2 * (0.01 * 2.0 + 0.05 * np.mean([0.0, 0.25]))
    got = transient_loss(residual, floor, uncertainty, density, opacity, cfg)
    assert float(got) == pytest.approx(expected, rel=1e-5)
    # At the floor, with no transient density, it is exactly the plain raw loss, whatever the floor.
    r = jnp.asarray([[0.5, 0.1, -0.2], [0.3, 0.0, 0.1]], jnp.float32)
    at_floor = transient_loss(r, jnp.asarray([0.1, 0.7]), jnp.zeros((2,)), jnp.zeros((2, 4)), jnp.zeros((2,)), cfg)
    assert float(at_floor) == pytest.approx(float(jnp.mean(jnp.square(r))), rel=1e-5)


def test_uncertainty_floor_is_the_relative_noise() -> None:
    """beta_0 = sqrt(mean_c (S x + O) w_c / (x + eps)^2), never below beta_min; beta_min without a profile."""
    cfg = TransientConfig(beta_min=0.1)
    pred = jnp.asarray([[0.01, 0.02, 0.01], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0]], jnp.float32)
    noise = jnp.broadcast_to(jnp.asarray([[1.6e-4, 8e-8]] * 3, jnp.float32), (3, 3, 2))
    weights = SiteLayout.from_cfa("RGGB").variance_weights()
    np.testing.assert_allclose(np.asarray(weights), [1.0, 0.5, 1.0])
    got = np.asarray(uncertainty_floor(pred, noise, weights, cfg))
    x = np.asarray(pred, np.float64)
    rel = (1.6e-4 * x + 8e-8) * np.asarray([1.0, 0.5, 1.0]) / (x + 1e-3) ** 2
    want = np.sqrt(np.maximum(rel.mean(-1), 0.01))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert got[0] > 0.1 and got[1] == pytest.approx(0.1)  # a noisy shadow vs a bright, clean pixel
    np.testing.assert_array_equal(np.asarray(uncertainty_floor(pred, None, weights, cfg)), np.float32(0.1))


@pytest.mark.parametrize("scale", [0.0, 1e-8, 1e4])
def test_transient_gradients_finite_at_extremes(scale: float) -> None:
    cfg = TransientConfig()

    def loss(log_d: jnp.ndarray) -> jnp.ndarray:
        d_t = jnp.exp(log_d)
        both = composite_transient(jnp.full((2, 4), scale), jnp.full((2, 4, 3), scale), d_t, jnp.full((2, 4, 3), 0.5),
                                   jnp.full((2, 4), 0.2), _edges(2, 4), cfg)  # fmt: skip
        residual = (both["rgb"] - 0.3) / (jax.lax.stop_gradient(both["rgb"]) + 1e-3)
        floor = jnp.full((2,), cfg.beta_min, jnp.float32)
        return transient_loss(residual, floor, both["uncertainty"], d_t, both["transient_opacity"], cfg)

    for start in (-30.0, 0.0, 12.0):
        g = jax.grad(loss)(jnp.full((2, 4), start, jnp.float32))
        assert np.all(np.isfinite(np.asarray(g))), (scale, start)


def test_surface_mask_is_the_composite_over_opacity() -> None:
    from rawnerf.nerf.model.maskhead import composite_mask, surface_mask

    weights = jnp.asarray([[0.1, 0.2, 0.0], [0.0, 0.0, 0.0]], jnp.float32)  # opacity 0.3, then nothing
    logits = jnp.asarray([[50.0, 0.0, -50.0], [50.0, 50.0, 50.0]], jnp.float32)
    # m = (1, 0.5, 0): composite 0.1 + 0.1 = 0.2 <= opacity 0.3; on the surface 0.2 / 0.3.
    np.testing.assert_allclose(np.asarray(composite_mask(weights, logits)), [0.2, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(surface_mask(weights, logits)), [2.0 / 3.0, 0.0], atol=1e-6)


# --- appearance -------------------------------------------------------------------------------


def test_appearance_gains_are_centred_per_channel() -> None:
    params = init_appearance(3)
    params = {"log_gain": params["log_gain"] + jnp.asarray([[0.1, 0.0, 0.0], [0.3, 0.2, 0.0], [0.5, 0.1, 0.0]], jnp.float32)}
    g = np.log(np.asarray(gains(params)))
    np.testing.assert_allclose(g.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_allclose(g[:, 0], [-0.2, 0.0, 0.2], atol=1e-6)
    out = jnp.ones((2, 3), jnp.float32) * frame_gains(params, jnp.asarray([0, 2], jnp.int32))
    np.testing.assert_allclose(np.log(np.asarray(out))[:, 0], [-0.2, 0.2], atol=1e-6)
    assert AppearanceConfig().weight > 0


# --- analysis ---------------------------------------------------------------------------------


def _frames(n: int, seed: int = 0, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """n (32, 48) renders of a smooth scene and noisy observations of them."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:32, 0:48].astype(np.float32)
    base = 0.2 + 0.1 * np.sin(xx / 7.0)[..., None] * np.ones(3, np.float32) + 0.05 * np.cos(yy / 5.0)[..., None]
    renders = np.repeat(base[None], n, axis=0).astype(np.float32)
    images = (renders + rng.normal(0.0, noise, renders.shape)).astype(np.float32)
    return images, renders


def _cameras(n: int) -> np.ndarray:
    """(n, 4, 4) forward-facing cameras on a 2-row grid, looking down -z."""
    m = np.repeat(np.eye(4)[None], n, axis=0)
    m[:, 0, 3] = np.arange(n) // 2 * 0.1
    m[:, 1, 3] = np.arange(n) % 2 * 0.1
    return m


def _fit(images: np.ndarray, renders: np.ndarray, saturated: np.ndarray | None = None,
         groups: np.ndarray | None = None) -> ProbeFit:  # fmt: skip
    n = images.shape[0]
    sat = np.zeros(images.shape[:3], bool) if saturated is None else saturated
    return ProbeFit(images, renders, sat, np.zeros(n, int) if groups is None else groups, None, _cameras(n), 200)


def _transients(fit: ProbeFit, names: list[str]) -> tuple[np.ndarray, Decision]:
    ev = transient_evidence(fit)
    return ev.region_px, decide_transients(ev.region_px, ev.frame_px, names, "auto", fit.steps)


def test_analysis_finds_a_region_in_few_frames() -> None:
    images, renders = _frames(10)
    images[3, 5:17, 10:22] = [0.9, 0.1, 0.1]  # a red square in frame 3 only (9 % of its pixels)
    images[7, 20:24, 30:35] += 0.5  # and a small bright one in frame 7 (1.3 %)
    names = [f"IMG_{i}" for i in range(10)]
    region, d = _transients(_fit(images, renders), names)
    assert np.flatnonzero(region >= min_region_px(32 * 48)).tolist() == [3, 7] and region[3] >= 144
    assert d.on and "2 of 10" in d.reason and "IMG_3" in d.reason
    # Forced choices do not look at the data.
    assert decide_transients(None, 0, names, "off", 0).on is False
    assert decide_transients(None, 0, names, "on", 0).reason == "--transients on"


def test_analysis_finds_a_region_in_every_frame() -> None:
    """Every frame its own coloured square, 1.3 % of the frame, each somewhere else: on (a share
    of the frame, or 'most frames have outliers', would have called it the probe's misfit)."""
    images, renders = _frames(10, seed=5)
    for i in range(10):
        y, x = 3 + 7 * i % 22, 4 + 13 * i % 36  # neighbouring cameras' squares sit apart
        images[i, y : y + 4, x : x + 5] = [0.1, 0.8, 0.1]
    region, d = _transients(_fit(images, renders), [str(i) for i in range(10)])
    assert (region >= min_region_px(32 * 48)).all() and d.on and "10 of 10" in d.reason


def test_analysis_tests_the_signed_residual() -> None:
    """What the probe paints nearly right but in one colour counts; blur, which is too bright and
    too dark by turns, and the frame's rim do not."""
    images, renders = _frames(10, seed=4)
    # Frame 2: fine texture the probe rendered as its mean (|residual| 0.15, 75 % of the level).
    checker = (np.indices((12, 12)).sum(axis=0) // 2 % 2 * 2 - 1).astype(np.float32)
    images[2, 8:20, 8:20] += 0.15 * checker[..., None]
    # Frame 6: a square the probe painted to within 15 % in red (0.03 on a level of 0.2).
    images[6, 10:16, 30:36, 0] += 0.03
    # Frame 8: a bright band on the frame's top rows only.
    images[8, 0:2, 10:30] += 0.5
    region, d = _transients(_fit(images, renders), [str(i) for i in range(10)])
    least = min_region_px(32 * 48)
    assert region[2] < least and region[6] >= least and region[8] == 0, region
    assert d.on and "1 of 10" in d.reason


def test_analysis_keeps_transients_off_for_noise_and_shared_misfit() -> None:
    for noise in (0.001, 0.01, 0.05):  # ISO 100 to beyond 102400 at this level
        images, renders = _frames(10, seed=1, noise=noise)
        region, d = _transients(_fit(images, renders), [str(i) for i in range(10)])
        assert region.max() < min_region_px(32 * 48) and not d.on, noise
    # The same misfit in every frame (e.g. a lamp the short probe has not fitted): the neighbours share it.
    images[:, 2:12, 2:12] += 0.6
    region, d = _transients(_fit(images, renders), [str(i) for i in range(10)])
    assert not d.on and "neighbouring cameras do not share" in d.reason
    # Saturated pixels say nothing: a saturated square is not an outlier.
    images, renders = _frames(10, seed=2)
    images[4, 5:17, 10:22] = 1.0
    sat = np.zeros(images.shape[:3], bool)
    sat[4, 5:17, 10:22] = True
    assert transient_evidence(_fit(images, renders, sat)).region_px.max() == 0


def _appearance(fit: ProbeFit) -> tuple[float, Decision]:
    ev = appearance_evidence(fit)
    return ev.ratio, decide_appearance(ev.spread, ev.null, "auto", fit.steps)


def test_appearance_null_is_what_noise_gives() -> None:
    """Without a per-frame change the spread is what the noise makes (ratio about 1), at any noise."""
    for noise in (0.001, 0.01, 0.05):
        images, renders = _frames(24, seed=3, noise=noise)
        ratio, d = _appearance(_fit(images, renders))
        assert 0.3 < ratio < 2.0 and not d.on, (noise, ratio)


def test_appearance_from_gains_not_groups_or_pose() -> None:
    images, renders = _frames(24, seed=3)
    groups = np.repeat([0, 1, 2], 8)
    # Per-group brightness is the exposure calibration's business, not appearance.
    assert not _appearance(_fit(images * np.float32(1.2) ** groups[:, None, None, None], renders, groups=groups))[1].on
    # A brightness error that follows the camera's pose is the probe's misfit (neighbours share it).
    trend = (1 + 0.5 * _cameras(24)[:, 0, 3]).astype(np.float32)
    assert not _appearance(_fit(images * trend[:, None, None, None], renders))[1].on
    # +-3 % per frame and channel, beyond any group: on.
    rng = np.random.default_rng(4)
    flicker = images * rng.uniform(0.97, 1.03, (24, 1, 1, 3)).astype(np.float32)
    ratio, d = _appearance(_fit(flicker, renders, groups=groups))
    assert ratio > APPEARANCE_RATIO and d.on and "a colour gain is learned per image" in d.reason
    # Forced choices do not look at the data.
    assert decide_appearance(None, 0.0, "on", 0).on and not decide_appearance(None, 0.0, "auto", 0).on


# --- through train, resume and develop ----------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_transients(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("transients")
    p = dataclasses.replace(preset_by_name("transients"), views=6, test_views=0, width=96, height=72, jpeg=False, transients=2)
    make_capture(root / "capture", p, seed=2)
    write_true_poses(root / "capture")
    write_object_masks(root / "capture", ["crate", "ball"])
    ingest(root / "capture", root / "dataset", IngestConfig(workers=1, holdout_every=3, poses="file", masks=root / "capture" / "masks"))
    return root / "dataset"


def test_forced_parts_train_resume_and_render(tiny_transients: Path, tmp_path: Path) -> None:
    from rawnerf.nerf.outputs.evaluate import evaluate_run
    from rawnerf.nerf.outputs.export import ExportOptions, export_views
    from rawnerf.nerf.training.rundir import load_run

    notes: list[str] = []
    run = RunConfig(steps=20, log_every=10, checkpoint_every=10, rays_per_step=1024, transients="on", appearance="on",
                    sampler="uniform")  # the sampler is not what this tests; stratified samples compile faster
    result = train(tiny_transients, tmp_path / "run", run, on_note=notes.append)
    model = result.model
    assert model.transient is not None and model.appearance is not None and model.mask is not None
    assert model.sites.count == 4 and model.white == 1.0
    assert {"transient", "appearance"} <= set(result.state.params) and "mask" in result.state.params["field"]
    assert result.state.params["transient"]["embedding"].shape[0] == result.state.params["appearance"]["log_gain"].shape[0]
    assert any(n.startswith("transients: on (--transients on)") for n in notes)
    assert any(n.startswith("masks: on") for n in notes)
    # The saved config round-trips, so --resume rebuilds the same model.
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert model_from_json(saved["model"]) == model == model_from_json(model_to_json(model))
    half = train(tiny_transients, tmp_path / "part", run, stop_after=10)
    resumed = train(tiny_transients, tmp_path / "part", run, resume=True)
    assert half.step == 10 and resumed.step == 20
    for a, b in zip(jax.tree_util.tree_leaves(result.state.params), jax.tree_util.tree_leaves(resumed.state.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)

    metrics = evaluate_run(result)
    assert 0.0 <= metrics["held_out"]["mask_iou"] <= 1.0
    assert [m["name"] for m in metrics["transient_masks"]]  # the synthetic bars of the training frames
    assert {d["part"] for d in metrics["analysis"]} >= {"transients", "appearance", "masks"}

    loaded = load_run(tmp_path / "run")
    records = export_views(loaded, tmp_path / "renders", ExportOptions(views="train"))
    files = set(records[0]["files"])
    name = records[0]["name"]
    assert {f"{name}_transient_mask.png", f"{name}_transient_opacity.exr", f"{name}_mask.png", f"{name}_mask.exr"} <= files
    for f in files:
        assert (tmp_path / "renders" / f).is_file()
    render = make_transient_renderer(loaded.model, loaded.space)
    out = render(loaded.params, loaded.dataset.world_from_cam()[loaded.dataset.indices("train")[0]], 0)
    assert out["transient_opacity"].shape == out["rgb"].shape[:2]
    assert np.all((out["transient_opacity"] >= 0) & (out["transient_opacity"] <= 1 + 1e-6))


def test_parts_off_do_not_exist(nano_dataset: Path, tmp_path: Path) -> None:
    """Forced off (and too short to probe), the optional parts have no parameters at all."""
    notes: list[str] = []
    # The session's nano dataset at 256 rays, as the suite's other short runs: their compiled step serves.
    run = RunConfig(steps=20, rays_per_step=256, transients="off", appearance="auto")
    result = train(nano_dataset, tmp_path / "run", run, on_note=notes.append)
    assert result.model.transient is None and result.model.appearance is None
    assert set(result.state.params) == {"field", "calibration"}
    assert any(n.startswith("appearance: off (no probe") for n in notes)
    # A model without parts keeps the exact initial field it always had (the run's key).
    plain = init_state(jax.random.PRNGKey(0), ModelConfig(), 1)
    with_parts = init_state(jax.random.PRNGKey(0), dataclasses.replace(ModelConfig(), transient=TransientConfig()), 1, num_frames=3)
    for a, b in zip(jax.tree_util.tree_leaves(plain.params["field"]), jax.tree_util.tree_leaves(with_parts.params["field"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="num_frames"):
        init_state(jax.random.PRNGKey(0), dataclasses.replace(ModelConfig(), appearance=AppearanceConfig()), 1)


def test_noise_profiles_from_the_frames_metadata() -> None:
    """One pair for all planes is broadcast to R, G, B; one frame without a profile means none."""
    one = Metadata(noise_profile=((1e-4, 2e-8),))
    three = Metadata(noise_profile=((1e-4, 1e-8), (2e-4, 2e-8), (3e-4, 3e-8)))
    got = np.asarray(noise_profiles([one, three]))
    assert got.shape == (2, 3, 2) and got.dtype == np.float32
    np.testing.assert_allclose(got[0], [[1e-4, 2e-8]] * 3)
    np.testing.assert_allclose(got[1, :, 0], [1e-4, 2e-4, 3e-4])
    assert noise_profiles([one, Metadata()]) is None
    assert noise_profiles([one, None]) is None  # a frame without metadata (an EXR)
    assert noise_profiles([one, Metadata(noise_profile=((1e-4, 0.0),) * 2)]) is None  # neither 1 nor 3 pairs


def test_uncertainty_above_the_floor_needs_transient_opacity() -> None:
    """beta_i <= beta_max, so a ray's uncertainty is at most beta_max * A_t (no cheap haze of doubt)."""
    from rawnerf.nerf.model.transient import init_transient, query_transient

    cfg = TransientConfig(beta_max=1.0)
    key = jax.random.PRNGKey(3)
    params = init_transient(key, cfg, feature_width=8, num_frames=2)
    params["b2"] = params["b2"].at[4].set(50.0)  # as unsure as the head can be
    points = jax.random.uniform(key, (6, 8, 3), jnp.float32, -1.0, 1.0)
    features = jax.random.normal(jax.random.fold_in(key, 1), (6, 8, 8), jnp.float32)
    d_t, c_t, beta = query_transient(params, cfg, points, features, jnp.asarray([0, 1, 0, 1, 0, 1], jnp.int32))
    assert float(jnp.max(beta)) <= cfg.beta_max and float(jnp.min(beta)) > 0.0
    out = composite_transient(jnp.ones((6, 8)), jnp.ones((6, 8, 3)), d_t, c_t, beta, _edges(6, 8), cfg)
    assert np.all(np.asarray(out["uncertainty"]) <= cfg.beta_max * np.asarray(out["transient_opacity"]) + 1e-7)


def test_masked_raw_loss_leaves_out_the_masked_pixels() -> None:
    """Plain raw loss where A_t <= mask_threshold, nothing above it, no gradient into the mask."""
    cfg = TransientConfig(mask_threshold=0.5)
    pred = jnp.asarray([[0.1, 0.2, 0.3], [0.5, 0.5, 0.5], [1e-8, 0.0, 1.0]], jnp.float32)
    target = jnp.asarray([[0.12, 0.2, 0.27], [0.0, 1.0, 0.2], [0.01, 0.0, 1.0]], jnp.float32)
    opacity = jnp.asarray([0.1, 0.9, 0.5], jnp.float32)
    r = (np.asarray(pred, np.float64) - np.asarray(target)) / (np.asarray(pred, np.float64) + 1e-3)
    want = (np.sum(r[0] ** 2) + np.sum(r[2] ** 2)) / 9.0  # the masked pixel still counts in the mean
    assert float(masked_raw_loss(pred, target, opacity, cfg)) == pytest.approx(want, rel=1e-5)
    assert float(masked_raw_loss(pred, target, jnp.zeros((3,)), cfg)) == pytest.approx(float(raw_loss(pred, target)), rel=1e-6)
    g_pred, g_opacity = jax.grad(lambda p, a: masked_raw_loss(p, target, a, cfg), argnums=(0, 1))(pred, opacity)
    np.testing.assert_array_equal(np.asarray(g_pred)[1], 0.0)
    assert np.all(np.isfinite(np.asarray(g_pred))) and np.any(np.asarray(g_pred)[0] != 0.0)
    np.testing.assert_array_equal(np.asarray(g_opacity), 0.0)


@pytest.mark.parametrize("density_bias", [-30.0, 30.0])
def test_static_field_learns_only_from_its_own_render(density_bias: float) -> None:
    """A head that masks nothing leaves every field and calibration update as it is without a head; one that masks all stops them."""
    rng = np.random.default_rng(0)
    images = rng.uniform(0.05, 0.3, (3, 6, 8, 3)).astype(np.float32)
    poses = np.tile(np.eye(4, dtype=np.float32)[None], (3, 1, 1))
    # Two exposure groups, so group 1's calibration learns (from the first step).
    data = TrainData(jnp.asarray(images), jnp.asarray(poses), jnp.ones((3,), jnp.float32), jnp.asarray([0, 1, 1], jnp.int32))
    space = SceneSpace("box", 0.1, 2.0, Intrinsics(8.0, 8.0, 4.0, 3.0, 8, 6))
    plain = ModelConfig(
        field=FieldConfig(resolution=(4, 4, 4), levels=1, features=4, hidden=8),
        render=RenderConfig(samples=8),
        optim=OptimConfig(warmup_steps=1, total_steps=10, transient_delay=0.0, calibration_delay=0.0),
        rays_per_step=32,
    )
    with_head = dataclasses.replace(plain, transient=TransientConfig(grid=4, density_bias=density_bias))
    key = jax.random.PRNGKey(1)
    fields = []
    for cfg in (plain, with_head):
        state = init_state(jax.random.PRNGKey(0), cfg, 2, num_frames=3)
        start = {k: state.params[k] for k in ("field", "calibration")}
        step = make_train_step(cfg, space, reference_group=0)
        for _ in range(3):
            state, metrics = step(state, data, key)
            assert not bool(metrics["skipped"])
        fields.append({k: state.params[k] for k in ("field", "calibration")})
    assert float(jnp.max(jnp.abs(fields[0]["calibration"][1]))) > 0.0  # the plain model's calibration learnt
    moved = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(fields[0]), jax.tree_util.tree_leaves(start))]
    assert max(moved) > 1e-4  # the plain field did learn
    for plain_leaf, head_leaf, start_leaf in zip(*(jax.tree_util.tree_leaves(f) for f in (*fields, start))):
        if density_bias < 0:  # transparent head: A_t ~ 1e-13, nothing masked
            np.testing.assert_allclose(np.asarray(head_leaf), np.asarray(plain_leaf), rtol=1e-5, atol=1e-7)
        else:  # opaque head over every pixel: the static field gets no gradient at all
            np.testing.assert_array_equal(np.asarray(head_leaf), np.asarray(start_leaf))


def test_saved_configs_keep_their_far_end() -> None:
    """A run saved before the opaque far interval resumes with open rays; new ones keep theirs."""
    saved = model_to_json(ModelConfig())
    assert model_from_json(saved).render.far == "opaque"
    del saved["render"]["far"]
    assert model_from_json(saved).render.far == "open"


def test_saved_configs_keep_their_far_end_price() -> None:
    """Presets round-trip their far-end price; a run saved before it resumes with the far end free."""
    from rawnerf.nerf.training.presets import PRESET_FAR_END_WEIGHT, preset

    saved = model_to_json(preset("fast"))
    assert model_from_json(saved).far_end_weight == PRESET_FAR_END_WEIGHT
    del saved["far_end_weight"], saved["render"]["far"]
    old = model_from_json(saved)
    assert old.far_end_weight == 0.0 and old.render.far == "open"


def test_saved_configs_keep_their_loss_weighting() -> None:
    """A run saved before the weighting was a setting resumes with RawNeRF's loss; the presets' round-trip."""
    from rawnerf.nerf.training.presets import preset

    fast = preset("fast")
    assert fast.loss.power == 1.5 and model_from_json(model_to_json(fast)).loss == fast.loss
    saved = model_to_json(fast)
    del saved["loss"]
    assert model_from_json(saved).loss == LossWeighting()  # power 2: RawNeRF's


def test_transient_composite_with_open_static_edges_is_unchanged() -> None:
    key = jax.random.PRNGKey(3)
    d_s, d_t = (jax.random.uniform(jax.random.fold_in(key, k), (4, 6), jnp.float32, 0.0, 5.0) for k in (0, 1))
    c = jax.random.uniform(jax.random.fold_in(key, 2), (4, 6, 3), jnp.float32)
    u = _edges(4, 6)
    plain = composite_transient(d_s, c, d_t, c, jnp.ones((4, 6)), u, TransientConfig())
    same = composite_transient(d_s, c, d_t, c, jnp.ones((4, 6)), u, TransientConfig(), u)
    for k in plain:
        np.testing.assert_array_equal(np.asarray(plain[k]), np.asarray(same[k]))
