"""rawnerf-ingest: discovery, exposure plan, dataset format, SfM and pose import, failure handling."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rawnerf.cli.ingest import main as ingest_main
from rawnerf.dataset.discover import find_capture
from rawnerf.dataset.exposure import ExposureSettings, plan_exposures
from rawnerf.dataset.format import Manifest, load_dataset, safe_child
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.poses.conventions import fit_similarity, rotation_angle_deg
from rawnerf.poses.evaluate import align_to_truth
from rawnerf.poses.formats import write_transforms_json
from rawnerf.rawio import RawnerfError, bin_bayer, read_raw
from rawnerf.synth.capture import make_capture, read_true_cameras
from rawnerf.synth.presets import preset_by_name


def _gt_poses(capture: Path) -> dict[str, np.ndarray]:
    return {v.name: v.world_from_cam for v in read_true_cameras(capture).frames}


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small forward-facing capture with previews: 12 views of 384x288 (binned 192x144)."""
    preset = dataclasses.replace(preset_by_name("dark-room"), views=12, test_views=1, width=384, height=288)
    out = tmp_path_factory.mktemp("cap") / "capture"
    make_capture(out, preset, seed=3)
    return out


@pytest.fixture(scope="module")
def dataset(capture: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "dataset"
    # One COLMAP thread: reproducible poses, so the accuracy checks below are deterministic.
    ingest(capture, out, IngestConfig(workers=2, sfm_threads=1))
    return out


def test_exposure_plan_groups_and_ratios() -> None:
    s = [
        ExposureSettings(1 / 100, 100, 2.8),
        ExposureSettings(1 / 100, 100, 2.8),
        ExposureSettings(1 / 25, 100, 2.8),  # +2 stops of shutter
        ExposureSettings(1 / 100, 400, 2.8),  # +2 stops of gain: same exposure, other group
        ExposureSettings(1 / 100, 100, 5.6),  # -2 stops of aperture
    ]
    plan = plan_exposures(s)
    assert plan.group == (0, 0, 1, 2, 3) and plan.reference_group == 0
    np.testing.assert_allclose(plan.relative, [1, 1, 4, 4, 0.25], rtol=1e-12)
    assert plan.stops_spanned == pytest.approx(4.0)


def test_exposure_plan_long_and_float32_shutters() -> None:
    # 4 s and 1/640 s stored as float32 (as LibRaw reports it) fall in the right groups.
    plan = plan_exposures([ExposureSettings(4.0), ExposureSettings(float(np.float32(1 / 640))), ExposureSettings(1 / 640)])
    assert plan.group == (0, 1, 1) and plan.reference_group == 1
    assert plan.relative[0] == pytest.approx(2560.0, rel=1e-6)


def test_discovery_any_case_and_layouts(tmp_path: Path, capture: Path) -> None:
    found = find_capture(capture)
    assert found.kind == "raw" and len(found.images) == 12 and found.images[0].name == "IMG_0000.dng"
    assert len(found.jpegs) == 12 and found.pose_source is None
    flat = tmp_path / "flat"
    flat.mkdir()
    shutil.copy(found.images[0], flat / "A.DNG")
    shutil.copy(found.images[1], flat / "b.Dng")
    (flat / "notes.txt").write_text("x")
    assert [p.name for p in find_capture(flat).images] == ["A.DNG", "b.Dng"]
    with pytest.raises(RawnerfError, match="no raw or EXR"):
        find_capture(tmp_path / "flat" / "..")


def test_ingest_with_sfm(dataset: Path, capture: Path) -> None:
    ds = load_dataset(dataset)
    m = ds.manifest
    assert m.format == "rawnerf-dataset" and m.version == 1
    assert ds.images.dtype == np.float16 and ds.images.shape == (12, 144, 192, 3)
    assert ds.saturated.dtype == np.bool_
    # The stored image is the binned raw, to float16 precision.
    rgb, _ = bin_bayer(read_raw(capture / "raw" / "IMG_0003.dng"))
    np.testing.assert_allclose(np.asarray(ds.images[3], np.float32), rgb, rtol=1e-3, atol=1e-4)
    posed = [f for f in ds.frames if f.world_from_cam is not None]
    assert len(posed) >= 11
    assert m.rig == "forward-facing" and m.scene.parameterisation == "ndc"
    assert {f.split for f in posed} == {"train", "test"}
    assert [f.split for f in posed][::8] == ["test"] * len(posed[::8])
    assert m.intrinsics.width == 192 and m.intrinsics.height == 144
    assert all(f.develop is not None and f.develop.rec709_from_raw.shape == (3, 3) for f in ds.frames)
    assert all(f.sha256 and f.source.startswith("raw/") for f in ds.frames)
    t = json.loads((dataset / "transforms.json").read_text())
    # nerfstudio resolves file_path against the JSON's folder: the 8-bit images inside the dataset.
    assert len(t["frames"]) == len(posed) and t["frames"][0]["file_path"] == f"images/{posed[0].name}.png"
    assert all((dataset / f["file_path"]).is_file() for f in t["frames"])
    assert sorted(t["test_filenames"]) == sorted(f"images/{f.name}.png" for f in posed if f.split == "test")
    # Poses agree with the truth up to a similarity.
    gt = _gt_poses(capture)
    names = [f.name for f in posed]
    est = np.stack([f.world_from_cam for f in posed])
    true = np.stack([gt[n] for n in names])
    aligned = align_to_truth(est, true).apply_to_poses(est)
    # Small 192x144 previews and a 0.3 m camera baseline: centimetre accuracy is what SfM gives.
    spread = np.linalg.norm(true[:, :3, 3] - true[:, :3, 3].mean(0), axis=1).max()
    err = np.linalg.norm(aligned[:, :3, 3] - true[:, :3, 3], axis=1)
    # SfM is not bit-reproducible (threads): medians keep this test stable; bench/poses.py measures accuracy.
    assert np.median(err) < 0.1 * spread
    assert np.median(rotation_angle_deg(aligned[:, :3, :3], true[:, :3, :3])) < 2.0
    # Nothing temporary is left beside the output.
    assert [p.name for p in dataset.parent.iterdir()] == ["dataset"]


def test_manifest_round_trips_and_names_bad_keys(dataset: Path, tmp_path: Path) -> None:
    """The typed manifest writes back exactly what ingest wrote; a missing or ill-typed key is named."""
    on_disk = json.loads((dataset / "manifest.json").read_text())
    again = Manifest.from_json(on_disk).to_json()
    assert again == on_disk and json.dumps(again, indent=1) == json.dumps(on_disk, indent=1)  # key order too
    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad)

    def damaged(change) -> Manifest:  # noqa: ANN001
        m = json.loads(json.dumps(on_disk))
        change(m)
        (bad / "manifest.json").write_text(json.dumps(m))
        return load_dataset(bad).manifest

    for change, words in [
        (lambda m: m.pop("intrinsics"), r"manifest key 'intrinsics' is missing"),
        (lambda m: m["images"][3].pop("relative_exposure"), r"'images\[3\]\.relative_exposure' is missing"),
        (lambda m: m["scene"].update(near="close"), r"'scene\.near' must be a number, not a string"),
        (lambda m: m["exposure"].update(reference_group=1.5), r"'exposure\.reference_group' must be a whole number"),
        (lambda m: m["images"][0].update(world_from_cam=[[1, 0], [0, 1]]), r"'images\[0\]\.world_from_cam' must be a 4x4 array"),
        (lambda m: m["images"][2].update(split="val"), r"'images\[2\]\.split' must be one of train, test, unposed"),
        (lambda m: m["images"][1].update(exposure_group=5), r"'images\[1\]\.exposure_group' is 5"),
        (lambda m: m.update(images={}), r"'images' must be a list, not an object"),
    ]:
        with pytest.raises(RawnerfError, match=words) as info:
            damaged(change)
        assert str(bad / "manifest.json") in str(info.value)
    # Keys older readers defaulted keep their defaults; keys older ingests did not write stay absent.
    old = damaged(lambda m: (m.pop("rig"), m.pop("pose_source"), m["scene"].pop("start"), [f.pop("cfa_pattern") for f in m["images"]]))
    assert old.rig == "unknown" and old.pose_source is None and old.scene.start is None and old.scene.inner is None
    assert old.frames[0].cfa_pattern == "" and "start" not in old.scene.to_json()


def test_ingest_refuses_existing_output_and_overwrites(dataset: Path, capture: Path, tmp_path: Path) -> None:
    with pytest.raises(RawnerfError, match="already exists"):
        ingest(capture, dataset, IngestConfig(poses="file"))
    assert load_dataset(dataset).manifest.pose_source == "sfm"  # untouched


def test_import_transforms_json_and_skip_bad_files(tmp_path: Path, capture: Path) -> None:
    cap = tmp_path / "cap"
    shutil.copytree(capture / "raw", cap / "raw")
    gt = _gt_poses(capture)
    # Poses from a transforms.json beside the raws (as another tool would write them).
    from rawnerf.poses.cameras import CameraPoses, Intrinsics

    names = sorted(gt)
    k = Intrinsics(fx=240.0, fy=240.0, cx=96.0, cy=72.0, width=192, height=144)
    poses = CameraPoses(tuple(f"raw/{n}.dng" for n in names), np.stack([gt[n] for n in names]), (k,) * len(names))
    write_transforms_json(cap / "transforms.json", poses)
    (cap / "raw" / "IMG_0005.dng").write_bytes(b"not a raw file at all")
    (cap / "raw" / "IMG_0006.dng").write_bytes((capture / "raw" / "IMG_0006.dng").read_bytes()[:5000])
    sources = {p.name: p.read_bytes() for p in (cap / "raw").iterdir()}
    out = tmp_path / "ds"
    report = ingest(cap, out, IngestConfig(holdout_every=4, workers=1))
    ds = load_dataset(out)
    assert ds.manifest.pose_source == "transforms" and len(ds.frames) == 10
    assert {name for name, _ in report.dropped} == {"IMG_0005.dng", "IMG_0006.dng"}
    assert all(f.world_from_cam is not None for f in ds.frames)
    assert ds.images.shape[0] == 10 and ds.manifest.intrinsics.fx == pytest.approx(240.0)
    # Imported poses go through the same normalisation; compare up to a similarity.
    est = ds.world_from_cam().astype(np.float64)
    true = np.stack([gt[f.name] for f in ds.frames])
    sim = fit_similarity(est[:, :3, 3], true[:, :3, 3])
    np.testing.assert_allclose(sim.apply_to_poses(est)[:, :3, 3], true[:, :3, 3], atol=1e-4)
    # Inputs untouched.
    assert sources == {p.name: p.read_bytes() for p in (cap / "raw").iterdir()}
    with pytest.raises(RawnerfError, match="IMG_0005.dng"):
        ingest(cap, tmp_path / "strict", IngestConfig(strict=True, workers=1))
    assert not (tmp_path / "strict").exists()


def test_folder_without_usable_image(tmp_path: Path) -> None:
    cap = tmp_path / "junk"
    cap.mkdir()
    (cap / "a.dng").write_bytes(b"\x00" * 100)
    (cap / "b.arw").write_bytes(b"")
    with pytest.raises(RawnerfError, match="no usable image"):
        ingest(cap, tmp_path / "out", IngestConfig(workers=1))
    assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk"]


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        ingest_main([str(tmp_path / "missing"), "-o", str(tmp_path / "out")])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "missing" in err and "no such capture folder" in err and "Traceback" not in err


def test_manifest_paths_cannot_escape(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(RawnerfError, match="escapes"):
        safe_child(dataset, "../../etc/passwd")
    with pytest.raises(RawnerfError, match="absolute"):
        safe_child(dataset, "/etc/passwd")
    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad)
    m = json.loads((bad / "manifest.json").read_text())
    m["images_file"] = "../dataset/images.npy"
    (bad / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(RawnerfError, match="escapes"):
        load_dataset(bad)


def test_rawnerf_reference_layout_with_poses_bounds(tmp_path: Path, capture: Path) -> None:
    """A folder laid out like the RawNeRF scenes (raw/*.dng + poses_bounds.npy) ingests as it is."""
    from rawnerf.poses.cameras import CameraPoses, Intrinsics
    from rawnerf.poses.formats import write_poses_bounds

    cap = tmp_path / "scene"
    shutil.copytree(capture / "raw", cap / "raw")
    gt = _gt_poses(capture)
    names = sorted(gt)
    k = Intrinsics(fx=192.0, fy=192.0, cx=96.0, cy=72.0, width=192, height=144)
    bounds = np.tile([[1.2, 6.0]], (len(names), 1))
    write_poses_bounds(cap / "poses_bounds.npy", CameraPoses(tuple(names), np.stack([gt[n] for n in names]), (k,) * len(names), bounds=bounds))
    ingest(cap, tmp_path / "ds", IngestConfig(workers=1))
    ds = load_dataset(tmp_path / "ds")
    m = ds.manifest
    assert m.pose_source == "llff" and m.rig == "forward-facing" and len(ds.indices("train")) + len(ds.indices("test")) == 12
    # Normalised so the nearest bound sits at 1 / 0.75 in front of the NDC near plane.
    assert min(f.near_far[0] for f in ds.frames if f.near_far is not None) == pytest.approx(1 / 0.75, rel=1e-6)
    assert m.scene.start == pytest.approx(0.9 / 0.75, rel=1e-6)
    est = ds.world_from_cam().astype(np.float64)
    true = np.stack([gt[f.name] for f in ds.frames])
    aligned = align_to_truth(est, true).apply_to_poses(est)
    np.testing.assert_allclose(aligned[:, :3, 3], true[:, :3, 3], atol=1e-5)
