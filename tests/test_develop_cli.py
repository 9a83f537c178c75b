"""Tests of the ``rawnerf-develop`` command on small synthetic DNGs and EXRs."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from bench.colour_oracle import raw_from_rec709
from rawnerf.cli.develop import DevelopConfig, main, plan_jobs, run
from rawnerf.isp.colour_dng import D65_XY, neutral_from_white_xy, profile_from_metadata
from rawnerf.rawio import Metadata, RawnerfError, read_exr, write_dng, write_exr

CM_D65 = np.array([[0.664, -0.1847, -0.0503], [-0.5238, 1.301, 0.2474], [-0.0993, 0.1673, 0.6527]], np.float32)


def camera_metadata(orientation: int = 1) -> Metadata:
    meta = Metadata(
        make="rawnerf", model="cli-test", color_matrix_1=CM_D65, calibration_illuminant_1=21,
        exposure_time_s=0.01, iso=200.0, f_number=2.8, orientation=orientation, is_dng=True, matrix_source="dng",
    )  # fmt: skip
    neutral = neutral_from_white_xy(profile_from_metadata(meta), np.array(D65_XY))
    return dataclasses.replace(meta, as_shot_neutral=neutral.astype(np.float32))


def scene(height: int, width: int) -> np.ndarray:
    """(height, width, 3) float32 linear Rec.709: colour ramps, and a neutral ramp 0..0.625 in rows 17-19."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    image = np.stack([x / width, y / height, 1 - x / width], axis=-1) * np.float32(0.4) + np.float32(0.05)
    image[17:20] = (np.linspace(0, 1.25, width, dtype=np.float32) * np.float32(0.5))[None, :, None]
    return image


def make_dng(path: Path, orientation: int = 1, height: int = 24, width: int = 40) -> Path:
    write_dng(path, raw_from_rec709(scene(height, width), camera_metadata(orientation)))
    return path


def config(*inputs: Path, output: Path, **changes) -> DevelopConfig:
    return DevelopConfig(inputs=tuple(inputs), output=output, **changes)


def read_png(path: Path) -> np.ndarray:
    """PNG pixels at their stored depth (Pillow would reduce 16-bit RGB to 8 bits)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = inp.read_image(0, 0, 0, spec.nchannels, spec.format)
    inp.close()
    return np.asarray(pixels).reshape(spec.height, spec.width, spec.nchannels)


def test_one_dng_to_png(tmp_path, capsys):
    src = make_dng(tmp_path / "a.dng")
    before = src.read_bytes()
    assert run(config(src, output=tmp_path / "out" / "a.png")) == 0
    image = read_png(tmp_path / "out" / "a.png")
    assert image.shape == (24, 40, 3) and image.dtype == np.uint8
    assert 100 < image.mean() < 200  # auto-exposure put the 97th percentile at white
    assert src.read_bytes() == before
    out = capsys.readouterr().out
    assert "a.dng" in out and "Mpix/s" in out


def test_folder_to_several_formats_with_options(tmp_path):
    shots = tmp_path / "shots"
    shots.mkdir()
    make_dng(shots / "a.dng")
    make_dng(shots / "b.dng")
    cfg = config(shots, output=tmp_path / "dev", format=("png", "exr", "tif"), ev=(-1.0,), tonemap="reinhard",
                 bit_depth=16, exr_pixel="float", auto_exposure_percentile=0.0)  # fmt: skip
    assert run(cfg) == 0
    for stem in ("a", "b"):
        png = read_png(tmp_path / "dev" / f"{stem}.png")
        assert png.dtype == np.uint16 and png.shape == (24, 40, 3)
        linear, attrs = read_exr(tmp_path / "dev" / f"{stem}.exr")
        assert attrs["rawnerf:exposure_gain"] == 0.5
        # The chart was made at half brightness: EV -1 leaves its neutral ramp at a quarter.
        np.testing.assert_allclose(linear[17:20, 0:30].mean(axis=(0, 2)).max(), 0.25 * 30 / 39 * 1.25, rtol=0.05)
        import tifffile

        assert tifffile.imread(tmp_path / "dev" / f"{stem}.tif").dtype == np.uint16


def test_bad_input_is_skipped_and_reported(tmp_path, capsys):
    shots = tmp_path / "shots"
    shots.mkdir()
    make_dng(shots / "good.dng")
    (shots / "broken.dng").write_bytes(b"not a raw file at all")
    status = run(config(shots, output=tmp_path / "dev"))
    assert status == 1
    lines = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(lines) == 1 and lines[0].startswith("rawnerf-develop: error:")
    assert "broken.dng" in lines[0] and lines[0].endswith("(skipped)")
    assert (tmp_path / "dev" / "good.png").is_file() and not (tmp_path / "dev" / "broken.png").exists()


def test_exr_input_to_png(tmp_path):
    linear = np.random.default_rng(0).random((10, 12, 3), dtype=np.float32) * np.float32(0.8)
    write_exr(tmp_path / "render.exr", linear)
    assert run(config(tmp_path / "render.exr", output=tmp_path / "render.png", auto_exposure_percentile=0.0)) == 0
    from rawnerf.isp import linear_to_display_codes

    half = read_exr(tmp_path / "render.exr")[0]
    expected = linear_to_display_codes(half, 8)
    assert np.abs(read_png(tmp_path / "render.png").astype(int) - expected).max() <= 1


def test_half_exr_overflow_warns_on_one_line(tmp_path, capsys):
    hot = np.full((4, 6, 3), 2e5, np.float32)
    write_exr(tmp_path / "hot.exr", hot, pixel_type="float")
    assert run(config(tmp_path / "hot.exr", output=tmp_path / "out.exr", auto_exposure_percentile=0.0)) == 0
    warning = [line for line in capsys.readouterr().err.splitlines() if "warning:" in line]
    assert len(warning) == 1 and "exceed the half-float range" in warning[0]
    back, _ = read_exr(tmp_path / "out.exr")
    assert np.all(np.isfinite(back)) and back.max() == 2e5


def test_orientation_matches_libraw(tmp_path):
    import rawpy

    src = make_dng(tmp_path / "portrait.dng", orientation=6)
    assert run(config(src, output=tmp_path / "p.tif", white_balance="daylight", auto_exposure_percentile=0.0)) == 0
    import tifffile

    ours = tifffile.imread(tmp_path / "p.tif")
    with rawpy.imread(str(src)) as r:
        ref = r.postprocess(half_size=True, use_camera_wb=True, no_auto_bright=True, gamma=(2.4, 12.92), output_bps=16)
    assert ours.shape == ref.shape == (40, 24, 3)
    assert np.abs(ours.astype(float) - ref).mean() < 200  # same picture, same way up (16-bit codes)


def test_option_errors_print_one_line(tmp_path, capsys):
    src = make_dng(tmp_path / "a.dng")
    other = make_dng(tmp_path / "b.dng")
    cases = [
        (config(src, output=tmp_path / "a.png", wb_gains=(2.0, 1.0, 1.5)), "only used with white balance 'custom'"),
        (config(src, other, output=tmp_path / "x.png"), "need an output folder"),
        (config(src, output=tmp_path / "a.bmp"), "unknown output format"),
        (config(src, output=tmp_path / "a.dng"), "would overwrite an input"),
        (config(tmp_path / "missing.dng", output=tmp_path / "o.png"), "no such file"),
    ]
    for cfg, message in cases:
        assert run(cfg) == 1
        err = capsys.readouterr().err.strip()
        assert message in err and err.startswith("rawnerf-develop: error:") and "\n" not in err


def test_same_names_in_a_folder_output_are_refused(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    a = make_dng(tmp_path / "x" / "shot.dng")
    b = make_dng(tmp_path / "y" / "shot.dng")
    with pytest.raises(RawnerfError, match="same name"):
        plan_jobs(config(a, b, output=tmp_path / "out"))


def test_main_help_and_exit_status(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "Examples" in text and "--white-balance" in text and "--auto-exposure-percentile" in text
    src = make_dng(tmp_path / "a.dng")
    with pytest.raises(SystemExit) as exc:
        main([str(src), "-o", str(tmp_path / "a.jpg"), "--white-balance", "auto", "--tonemap", "aces"])
    assert exc.value.code == 0 and (tmp_path / "a.jpg").stat().st_size > 0


def test_console_script_runs_as_a_module(tmp_path):
    src = make_dng(tmp_path / "a.dng")
    done = subprocess.run(
        [sys.executable, "-m", "rawnerf.cli.develop", str(src), "-o", str(tmp_path / "a.png")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Warning" not in done.stderr and (tmp_path / "a.png").is_file()


# --- several inputs in worker processes ---------------------------------------------------------


def _three_shots(folder: Path) -> Path:
    """Three different small DNGs (sizes, orientations) in ``folder``."""
    folder.mkdir()
    make_dng(folder / "a.dng")
    make_dng(folder / "b.dng", orientation=6, height=32, width=48)
    make_dng(folder / "c.dng", orientation=3, height=40, width=24)
    return folder


def _listing(folder: Path) -> list[str]:
    """Every name in ``folder``, hidden ones (temporary files) included."""
    return sorted(p.name for p in folder.iterdir())


def _exr_without_write_time(path: Path) -> tuple[bytes, dict]:
    """An EXR's pixel bytes and header, less the DateTime of its writing (the one field two runs differ in)."""
    pixels, attributes = read_exr(path)
    attributes.pop("DateTime")
    return pixels.tobytes(), attributes


def test_two_workers_write_the_same_bytes_as_one(tmp_path, capsys):
    shots = _three_shots(tmp_path / "shots")
    outputs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        assert run(config(shots, output=out, format=("png", "exr", "tif"), workers=workers)) == 0
        outputs[workers] = {name: (out / name).read_bytes() for name in _listing(out) if not name.endswith(".exr")}
        outputs[workers] |= {name: _exr_without_write_time(out / name) for name in _listing(out) if name.endswith(".exr")}
    assert sorted(outputs[1]) == [f"{s}.{f}" for s in "abc" for f in ("exr", "png", "tif")]
    assert outputs[1] == outputs[2]
    table = capsys.readouterr().out
    assert "with 2 processes" in table and "files/s" in table


def test_a_damaged_file_among_good_ones_in_workers(tmp_path, capsys):
    shots = _three_shots(tmp_path / "shots")
    whole = make_dng(tmp_path / "whole.dng", height=64, width=96).read_bytes()
    (shots / "bad.dng").write_bytes(whole[: len(whole) // 2])  # pixel data cut short
    assert run(config(shots, output=tmp_path / "dev", workers=2)) == 1
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if "error:" in line]
    assert len(lines) == 1 and lines[0].startswith("rawnerf-develop: error:"), captured.err
    assert "bad.dng" in lines[0] and lines[0].endswith("(skipped)")
    assert _listing(tmp_path / "dev") == ["a.png", "b.png", "c.png"]
    assert "FAILED" in captured.out and "3 ok, 1 failed" in captured.out


def test_stored_png_has_the_same_pixels(tmp_path):
    src = make_dng(tmp_path / "a.dng", height=64, width=96)
    assert run(config(src, output=tmp_path / "h.png", bit_depth=16)) == 0
    assert run(config(src, output=tmp_path / "n.png", bit_depth=16, png_compression="none")) == 0
    np.testing.assert_array_equal(read_png(tmp_path / "n.png"), read_png(tmp_path / "h.png"))
    # Stored: the rows (a filter byte and 6 bytes a pixel) plus the block headers and chunks.
    assert 64 * (1 + 96 * 6) < (tmp_path / "n.png").stat().st_size < 64 * (1 + 96 * 6) + 200


def test_worker_count(tmp_path):
    from rawnerf.isp.batch import choose_workers, largest_input_sites, peak_bytes_per_file
    from rawnerf.rawio import Limits

    gib, arw = 1 << 30, 18_000_000
    assert choose_workers(3, 10, 100) == (3, "")  # a number given is used...
    assert choose_workers(8, 2, 100) == (2, "")  # ...at most one per input
    assert choose_workers(0, 10, arw, cores=8, available_bytes=64 * gib) == (4, "")  # one per two cores
    assert choose_workers(0, 3, arw, cores=8, available_bytes=64 * gib) == (3, "")
    assert choose_workers(0, 2, arw, cores=8, available_bytes=64 * gib) == (1, "")  # too little work for a pool
    assert choose_workers(0, 10, arw, cores=2, available_bytes=64 * gib) == (1, "")  # this machine: in-process
    assert choose_workers(0, 10, arw, cores=1, available_bytes=64 * gib) == (1, "")
    count, why = choose_workers(0, 10, 150_000_000, cores=16, available_bytes=16 * gib)
    assert peak_bytes_per_file(150_000_000) == (128 << 20) + 16 * 150_000_000  # 2.4 GiB
    assert count == 3 and "not 8" in why and "2.4 GiB" in why and "16 GiB" in why
    assert choose_workers(0, 10, 500_000_000, cores=16, available_bytes=8 * gib)[0] == 1
    shots = _three_shots(tmp_path / "shots")
    jobs = plan_jobs(config(shots, output=tmp_path / "out"))
    assert largest_input_sites(jobs, Limits()) == 64 * 96  # b.dng, binned to 32x48
    (shots / "b.dng").write_bytes(b"x" * 100_000)  # a header LibRaw cannot read: a site per byte
    assert largest_input_sites(jobs, Limits()) == 100_000


def test_workers_option_errors(tmp_path, capsys):
    src = make_dng(tmp_path / "a.dng")
    assert run(config(src, output=tmp_path / "a.png", workers=-1)) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rawnerf-develop: error:") and "--workers -1" in err and "\n" not in err


def test_the_develop_path_imports_no_jax(tmp_path):
    """What a spawned worker imports (this module and the library), and what developing a raw file adds."""
    src = make_dng(tmp_path / "a.dng")
    code = (
        "import sys; from pathlib import Path\n"
        "from rawnerf.cli.develop import DevelopConfig, params_from_config, plan_jobs\n"
        "from rawnerf.isp.batch import develop_file\n"
        f"config = DevelopConfig(inputs=(Path({str(src)!r}),), output=Path({str(tmp_path / 'a.png')!r}))\n"
        "params, options = params_from_config(config)\n"
        "assert not develop_file(plan_jobs(config)[0], params, options).error\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'optax')))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]" and (tmp_path / "a.png").is_file()


def _live_processes_in_group(pgid: int) -> list[int]:
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":  # fields: state, ppid, pgrp, ...
            live.append(int(stat.parent.name))
    return live


def _shots(folder: Path, count: int = 40) -> Path:
    folder.mkdir()
    first = make_dng(folder / "s000.dng", height=256, width=384)
    for k in range(1, count):
        shutil.copy(first, folder / f"s{k:03d}.dng")
    return folder


@contextlib.contextmanager
def _developing_in_two_workers(shots: Path, out: Path) -> Iterator[subprocess.Popen]:
    """``rawnerf-develop SHOTS -o OUT --workers 2`` in its own process group, once its first output is written."""
    # SIGINT back to its default in the child: a shell starts background jobs with it ignored,
    # which the command would inherit (and then rightly ignore Ctrl-C, as nohup asks).
    proc = subprocess.Popen(
        [sys.executable, "-m", "rawnerf.cli.develop", str(shots), "-o", str(out), "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (out.is_dir() and any(p.suffix == ".png" and not p.name.startswith(".") for p in out.iterdir())):
            assert proc.poll() is None and time.monotonic() < deadline, "no output appeared"
            time.sleep(0.005)
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")


@needs_proc
def test_ctrl_c_stops_the_workers_and_leaves_no_temporary_file(tmp_path):
    # 400 inputs (seconds of work): the interrupt, sent once the first output exists, always
    # lands before the last (40 finished first on a quiet machine).
    shots, out = _shots(tmp_path / "shots", 400), tmp_path / "dev"
    with _developing_in_two_workers(shots, out) as proc:
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "rawnerf-develop: interrupted" and "Traceback" not in err
    names = _listing(out)
    assert all(n.endswith(".png") and not n.startswith(".") for n in names), names  # no temporary file
    assert len(names) < 400  # it stopped early
    deadline = time.monotonic() + 10
    while _live_processes_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _live_processes_in_group(proc.pid)  # the workers are gone too


@needs_proc
def test_a_worker_killed_fails_only_its_file(tmp_path):
    shots, out = _shots(tmp_path / "shots"), tmp_path / "dev"
    with _developing_in_two_workers(shots, out) as proc:
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        workers = [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert len(workers) == 2
        os.kill(workers[0], signal.SIGKILL)  # as a crash in a decoder would end it
        stdout, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if "error:" in line]
    names = _listing(out)
    assert all(n.endswith(".png") and not n.startswith(".") for n in names), names  # no temporary file
    # The worker dies holding a file, which alone fails; killed between two files, it fails none.
    assert proc.returncode == len(errors) == 40 - len(names) <= 1, (proc.returncode, err)
    if errors:
        assert "the develop process died (killed by SIGKILL)" in errors[0] and errors[0].endswith("(skipped)")
        assert "39 ok, 1 failed" in stdout
