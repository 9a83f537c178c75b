"""Object masks: synthetic masks, ingest with --masks (fractions, resolutions, failures), the mask head's math."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tifffile
from PIL import Image

from rawnerf.cli.ingest import main as ingest_main
from rawnerf.cli.synth import main as synth_main
from rawnerf.dataset.format import Manifest, load_dataset
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.model.maskhead import composite_mask, init_mask_head, mask_iou, mask_logits, mask_loss
from rawnerf.rawio import RawnerfError
from rawnerf.synth.capture import make_capture, object_mask, write_object_masks, write_true_poses
from rawnerf.synth.files import capture_files
from rawnerf.synth.presets import preset_by_name

OBJECTS = ("ball", "crate")
BINNED = (24, 32)  # (H, W) of the 64x48 mosaic


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6-view 64x48 dark-room capture with its true poses and masks of the ball and the crate in masks/."""
    preset = dataclasses.replace(preset_by_name("dark-room"), views=6, test_views=1, width=64, height=48, jpeg=False)
    out = tmp_path_factory.mktemp("cap") / "capture"
    make_capture(out, preset, seed=1)
    write_true_poses(out)
    write_object_masks(out, OBJECTS)
    return out


def _ingest(capture: Path, out: Path, masks: Path | None) -> Path:
    ingest(capture, out, IngestConfig(workers=1, holdout_every=3, masks=masks))
    return out


def _truth(capture: Path, name: str) -> np.ndarray:
    return object_mask(capture, name, OBJECTS).astype(np.float32)


def _copy_masks(capture: Path, dest: Path) -> Path:
    shutil.copytree(capture / "masks", dest)
    return dest


def test_synthetic_masks_match_object_ids(capture: Path) -> None:
    names = sorted(p.name for p in (capture / "masks").iterdir())
    assert names == [f"IMG_{i:04d}.png" for i in range(6)]
    ids = np.asarray(Image.open(capture_files(capture).view("IMG_0002").object_ids))
    mask = np.asarray(Image.open(capture / "masks" / "IMG_0002.png"))
    assert mask.shape == BINNED and mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    # The dark room's ball is object 12 and its crate 11 (capture.json "objects").
    objects = {o["name"]: o["id"] for o in json.loads(capture_files(capture).manifest.read_text())["objects"]}
    assert (objects["crate"], objects["ball"]) == (11, 12)
    np.testing.assert_array_equal(mask == 255, (ids == 11) | (ids == 12))
    assert 0 < np.count_nonzero(mask) < mask.size
    # A test view's truth for IoU comes from the same files.
    assert object_mask(capture, "TEST_0000", ["ball"]).shape == BINNED
    with pytest.raises(RawnerfError, match=r"unknown object 'teapot'; the capture's objects are floor, back-wall, .*ball"):
        write_object_masks(capture, ["ball", "teapot"], capture.parent / "never")
    assert not (capture.parent / "never").exists()
    with pytest.raises(RawnerfError, match="not empty"):
        write_object_masks(capture, ["ball"])


def test_ingest_stores_mask_fractions(capture: Path, tmp_path: Path) -> None:
    ds = load_dataset(_ingest(capture, tmp_path / "ds", capture / "masks"))
    assert ds.masks is not None and ds.masks.shape == (6, *BINNED) and ds.masks.dtype == np.float16
    fractions = []
    for i, frame in enumerate(ds.frames):
        truth = _truth(capture, frame.name)
        np.testing.assert_array_equal(np.asarray(ds.masks[i], np.float32), truth)
        assert frame.mask is not None and frame.mask.file == f"{frame.name}.png" and len(frame.mask.sha256) == 64
        assert frame.mask.fraction == pytest.approx(float(truth.mean(dtype=np.float64)), abs=1e-12)
        fractions.append(truth.mean(dtype=np.float64))
    m = ds.manifest
    assert m.masks_file == "masks.npy" and m.masks_source == str((capture / "masks").resolve())
    assert m.mask_mean_fraction == pytest.approx(float(np.mean(fractions)), rel=1e-9)
    assert m.mask_mean_fraction is not None and 0.05 < m.mask_mean_fraction < 0.5


def test_full_resolution_masks_give_the_same_dataset(capture: Path, tmp_path: Path) -> None:
    """Masks of the raw active area, in several formats, reduce by the 2x2 mean to the binned ones."""
    folder = tmp_path / "full"
    folder.mkdir()
    for i in range(6):
        name = f"IMG_{i:04d}"
        full = np.kron(_truth(capture, name), np.ones((2, 2), np.float32)) > 0  # (48, 64)
        if i == 0:  # 8-bit grey PNG
            Image.fromarray(np.where(full, 255, 0).astype(np.uint8)).save(folder / f"{name}.png")
        elif i == 1:  # 16-bit RGB TIFF: a value of 1 of 65535 is nonzero, so it is the object
            tifffile.imwrite(folder / f"{name}.tif", np.repeat(full[..., None], 3, axis=2).astype(np.uint16))
        elif i == 2:  # RGBA PNG: white everywhere, the alpha channel says where the object is
            rgba = np.full((*full.shape, 4), 255, np.uint8)
            rgba[..., 3] = np.where(full, 255, 0)
            Image.fromarray(rgba).save(folder / f"{name}.PNG")
        elif i == 3:  # 16-bit grey PNG with an odd last row and column, which binning drops
            odd = np.zeros((49, 65), np.uint16)
            odd[:48, :64] = full * 40000
            odd[48, :] = odd[:, 64] = 1
            Image.fromarray(odd).save(folder / f"{name}.png")
        else:
            Image.fromarray(np.where(full, 255, 0).astype(np.uint8)).save(folder / f"{name}.tiff")
    # One site of a background tile of frame 4 is the object: a quarter of that pixel.
    name = "IMG_0004"
    full = np.asarray(Image.open(folder / f"{name}.tiff")).copy()
    rows, cols = np.nonzero(_truth(capture, name) == 0)
    full[2 * rows[0] + 1, 2 * cols[0]] = 255
    Image.fromarray(full).save(folder / f"{name}.tiff")
    binned = load_dataset(_ingest(capture, tmp_path / "binned", capture / "masks"))
    from_full = load_dataset(_ingest(capture, tmp_path / "from_full", folder))
    expected = np.asarray(binned.masks, np.float32)
    expected[4, rows[0], cols[0]] = 0.25
    np.testing.assert_array_equal(np.asarray(from_full.masks, np.float32), expected)
    np.testing.assert_array_equal(np.asarray(from_full.images), np.asarray(binned.images))
    assert [f.mask.file for f in from_full.frames if f.mask is not None][1:3] == ["IMG_0001.tif", "IMG_0002.PNG"]


def _refused(capture: Path, masks: Path, out: Path, match: str) -> str:
    with pytest.raises(RawnerfError, match=match) as info:
        _ingest(capture, out, masks)
    message = str(info.value)
    assert "\n" not in message
    # The ingest's atomic directory left nothing: no dataset, no temporary, no lock.
    assert not out.exists() and not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]
    return message


def test_bad_masks_are_refused_naming_the_file(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "ds"
    out.parent.mkdir()
    _refused(capture, tmp_path / "nowhere", out, "nowhere: no such mask folder")
    (tmp_path / "file.png").write_bytes(b"x")
    _refused(capture, tmp_path / "file.png", out, "file.png: is not a folder")

    missing = _copy_masks(capture, tmp_path / "missing")
    for n in (2, 5):
        (missing / f"IMG_000{n}.png").unlink()
    msg = _refused(capture, missing, out, "no mask for 2 of the 6 posed images: IMG_0002, IMG_0005")
    assert msg.startswith(str(missing))

    wrong = _copy_masks(capture, tmp_path / "wrong")
    Image.fromarray(np.zeros((24, 31), np.uint8)).save(wrong / "IMG_0003.png")
    expected = r"expected 32x24 \(the binned images\) or 64x48 \(the raw active area\)"
    _refused(capture, wrong, out, rf"IMG_0003.png: mask is 31x24, {expected}")
    Image.fromarray(np.zeros((32, 24), np.uint8)).save(wrong / "IMG_0003.png")
    _refused(capture, wrong, out, "IMG_0003.png: mask is 24x32.*looks rotated by 90 degrees")

    garbage = _copy_masks(capture, tmp_path / "garbage")
    (garbage / "IMG_0001.png").write_bytes(b"not an image at all" * 10)
    _refused(capture, garbage, out, "IMG_0001.png: unreadable mask image")
    (garbage / "IMG_0001.png").write_bytes((capture / "masks" / "IMG_0001.png").read_bytes()[:60])
    _refused(capture, garbage, out, "IMG_0001.png: damaged or truncated PNG mask")
    (garbage / "IMG_0001.png").write_bytes(b"")
    _refused(capture, garbage, out, r"IMG_0001.png: empty file \(0 bytes\)")

    twice = _copy_masks(capture, tmp_path / "twice")
    shutil.copy(twice / "IMG_0004.png", twice / "IMG_0004.jpg")
    _refused(capture, twice, out, "two masks for IMG_0004: IMG_0004.jpg and IMG_0004.png")

    empty = tmp_path / "empty"
    empty.mkdir()
    for i in range(6):
        Image.fromarray(np.zeros(BINNED, np.uint8)).save(empty / f"IMG_{i:04d}.png")
    _refused(capture, empty, out, "all 6 masks are empty")
    for i in range(6):
        Image.fromarray(np.full(BINNED, 7, np.uint8)).save(empty / f"IMG_{i:04d}.png")
    _refused(capture, empty, out, "all 6 masks are full")


def test_cli_masks_error_is_one_line(capture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        ingest_main([str(capture), "-o", str(tmp_path / "ds"), "--masks", str(tmp_path / "none"), "--workers", "1"])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err == f"rawnerf-ingest: error: {tmp_path / 'none'}: no such mask folder"
    with pytest.raises(SystemExit) as info:
        ingest_main([str(capture), "-o", str(tmp_path / "ds"), "--masks", str(capture / "masks"), "--workers", "1"])
    assert info.value.code == 0
    assert "object masks: 6 stored" in capsys.readouterr().out
    assert load_dataset(tmp_path / "ds").masks is not None


def test_dropped_and_unposed_frames_need_no_mask(capture: Path, tmp_path: Path) -> None:
    cap = tmp_path / "cap"
    shutil.copytree(capture, cap)
    (cap / "raw" / "IMG_0005.dng").write_bytes(b"not a raw file")  # dropped: unreadable
    transforms = json.loads((cap / "transforms.json").read_text())
    transforms["frames"] = [f for f in transforms["frames"] if "IMG_0004" not in f["file_path"]]
    (cap / "transforms.json").write_text(json.dumps(transforms))  # IMG_0004 stays unposed
    for n in (4, 5):
        (cap / "masks" / f"IMG_000{n}.png").unlink()
    report = ingest(cap, tmp_path / "ds", IngestConfig(workers=1, holdout_every=3, masks=cap / "masks"))
    assert report.masks == 4
    ds = load_dataset(tmp_path / "ds")
    assert [f.name for f in ds.frames] == [f"IMG_{i:04d}" for i in range(5)]
    assert ds.frames[4].split == "unposed" and ds.frames[4].mask is None
    on_disk = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert on_disk["images"][4]["mask"] is None and Manifest.from_json(on_disk).to_json() == on_disk
    assert ds.masks is not None and ds.masks.shape == (5, *BINNED) and not np.any(ds.masks[4])
    np.testing.assert_array_equal(np.asarray(ds.masks[3], np.float32), _truth(capture, "IMG_0003"))


def test_dataset_without_masks(capture: Path, tmp_path: Path) -> None:
    ds = load_dataset(_ingest(capture, tmp_path / "plain", None))
    on_disk = json.loads((tmp_path / "plain" / "manifest.json").read_text())
    assert ds.masks is None and ds.manifest.masks_file is None and ds.frames[0].mask is None
    assert "masks_file" not in on_disk and "mask" not in on_disk["images"][0]  # readers without masks see nothing new
    with_masks = _ingest(capture, tmp_path / "masked", capture / "masks")
    np.save(with_masks / "masks.npy", np.zeros((6, 24, 30), np.float16))
    with pytest.raises(RawnerfError, match=r"masks.npy: shape \(6, 24, 30\) float16 disagrees with the manifest \(6, 24, 32\)"):
        load_dataset(with_masks)


def test_synth_cli_mask_objects(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["--views", "2", "--test-views", "0", "--width", "32", "--height", "24", "--no-jpeg", "--threads", "1"]
    with pytest.raises(SystemExit) as info:
        synth_main([str(tmp_path / "bad"), *base, "--mask-objects", "ball", "unicorn"])
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert "unknown object 'unicorn'" in err and "crate" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()  # refused before rendering
    with pytest.raises(SystemExit) as info:
        synth_main([str(tmp_path / "cap"), *base, "--mask-objects", "floor"])
    assert info.value.code == 0
    masks = sorted((tmp_path / "cap" / "masks").iterdir())
    assert [p.name for p in masks] == ["IMG_0000.png", "IMG_0001.png"]
    floor = np.asarray(Image.open(masks[0])) == 255
    np.testing.assert_array_equal(floor, object_mask(tmp_path / "cap", "IMG_0000", ["floor"]))
    assert floor.shape == (12, 16) and floor.any() and not floor.all()


# --- the mask head ---------------------------------------------------------------------------------------


def test_composite_mask_by_hand() -> None:
    weights = jnp.asarray([[0.5, 0.25, 0.0], [0.1, 0.2, 0.3]], jnp.float32)
    logits = jnp.asarray([[0.0, math.log(3.0), 5.0], [-math.log(4.0), 0.0, math.log(9.0)]], jnp.float32)
    # sigmoid: 0.5, 0.75, (any: zero weight) | 0.2, 0.5, 0.9
    got = jax.jit(composite_mask)(weights, logits)
    assert got.dtype == jnp.float32 and got.shape == (2,)
    np.testing.assert_allclose(got, [0.5 * 0.5 + 0.25 * 0.75, 0.1 * 0.2 + 0.2 * 0.5 + 0.3 * 0.9], rtol=1e-6)
    # Never above the ray's opacity, whatever the logits.
    assert np.all(np.asarray(composite_mask(weights, jnp.full((2, 3), 50.0, jnp.float32))) <= np.asarray(weights.sum(1)) + 1e-7)


def test_mask_loss_by_hand() -> None:
    p = jnp.asarray([0.5, 0.8], jnp.float32)
    t = jnp.asarray([1.0, 0.25], jnp.float16)  # as the dataset stores them
    expected = -(math.log(0.5) + 0.25 * math.log(0.8) + 0.75 * math.log(0.2)) / 2  # 0.978006
    got = jax.jit(mask_loss)(p, t)
    assert got.dtype == jnp.float32 and got.shape == ()
    assert float(got) == pytest.approx(expected, rel=1e-5)
    assert float(mask_loss(jnp.asarray([0.3], jnp.float32), jnp.asarray([0.3], jnp.float32))) == pytest.approx(
        -(0.3 * math.log(0.3) + 0.7 * math.log(0.7)), rel=1e-5
    )


def test_mask_loss_is_finite_at_the_extremes() -> None:
    p = jnp.asarray([0.0, 1.0, 0.0, 1.0, 1.0000001], jnp.float32)
    t = jnp.asarray([0.0, 1.0, 1.0, 0.0, 1.0], jnp.float32)
    loss, grad = jax.jit(jax.value_and_grad(mask_loss))(p, t)
    # Right rays cost ~eps, the two confidently wrong ones log(1e-6) = -13.8 each, over 5 rays.
    assert float(loss) == pytest.approx(2 * 13.8155 / 5, rel=1e-3)
    g = np.asarray(grad)
    assert np.all(np.isfinite(g)) and g[2] < -1e4 and g[3] > 1e4  # wrong rays are pushed hard, not ignored
    # Through the composite, with saturated logits.
    weights = jnp.asarray([[0.7, 0.3], [1.0, 0.0], [0.2, 0.2]], jnp.float32)
    logits = jnp.asarray([[50.0, -50.0], [-50.0, 50.0], [50.0, 50.0]], jnp.float32)
    target = jnp.asarray([0.0, 1.0, 0.5], jnp.float32)

    def loss_of(lg: jnp.ndarray) -> jnp.ndarray:
        return mask_loss(composite_mask(weights, lg), target)

    value, g_logits = jax.jit(jax.value_and_grad(loss_of))(logits)
    assert np.isfinite(float(value)) and np.all(np.isfinite(np.asarray(g_logits)))


def test_fresh_head_predicts_the_mean_fraction() -> None:
    params = init_mask_head(jax.random.PRNGKey(0), 8, 0.2)
    assert params["weight"].dtype == jnp.float32 and params["weight"].shape == (8,)
    features = jax.random.normal(jax.random.PRNGKey(1), (6, 8), jnp.float32)
    logits = jax.jit(mask_logits)(params, features)
    assert logits.shape == (6,) and logits.dtype == jnp.float32
    np.testing.assert_allclose(jax.nn.sigmoid(logits), 0.2, rtol=1e-6)
    weights = jnp.asarray([[0.5, 0.5, 0.0], [0.25, 0.25, 0.0]], jnp.float32)
    np.testing.assert_allclose(composite_mask(weights, logits.reshape(2, 3)), [0.2, 0.1], rtol=1e-6)  # acc x 0.2
    # The weights learn from the first step (features x error).
    g = jax.grad(lambda w: mask_loss(composite_mask(weights, mask_logits({**params, "weight": w}, features).reshape(2, 3)),
                                     jnp.asarray([1.0, 0.0], jnp.float32)))(params["weight"])  # fmt: skip
    assert np.any(np.asarray(g) != 0)
    assert np.isfinite(float(init_mask_head(jax.random.PRNGKey(0), 4, 0.0)["bias"]))


def test_mask_iou_cases() -> None:
    iou = jax.jit(mask_iou)
    truth = np.zeros((4, 4), bool)
    truth[:2, :2] = True  # 4 pixels
    prob = np.zeros((4, 4), np.float32)
    assert float(iou(jnp.asarray(prob), jnp.asarray(np.zeros((4, 4), bool)))) == 1.0  # both empty
    assert float(iou(jnp.asarray(prob), jnp.asarray(truth))) == 0.0  # nothing predicted
    prob[:2, :2] = 0.9
    assert float(iou(jnp.asarray(prob), jnp.asarray(truth))) == 1.0
    prob[0, 0] = 0.4  # below the threshold
    prob[3, 3] = 0.5  # at the threshold counts
    got = iou(jnp.asarray(prob), jnp.asarray(truth))
    assert got.dtype == jnp.float32 and float(got) == pytest.approx(3 / 5)
    assert float(mask_iou(jnp.asarray(prob), jnp.asarray(truth), threshold=0.3)) == pytest.approx(4 / 5)
    prob[:] = 0.0
    prob[2:, 2:] = 1.0
    assert float(iou(jnp.asarray(prob), jnp.asarray(truth))) == 0.0  # disjoint


def test_jpeg_masks_ignore_compression_ringing(capture: Path, tmp_path: Path) -> None:
    from rawnerf.dataset.decode import read_mask

    for i in range(3):
        truth = _truth(capture, f"IMG_{i:04d}")
        path = tmp_path / f"IMG_{i:04d}.jpg"
        Image.fromarray(np.where(truth > 0, 255, 0).astype(np.uint8)).save(path, quality=75)
        ringing = (np.asarray(Image.open(path)) > 0) != (truth > 0)
        assert ringing.any()  # "nonzero is the object" would grow the mask here
        np.testing.assert_array_equal(read_mask(path, BINNED, True), truth)
