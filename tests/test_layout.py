"""The contracts between packages: the run directory's types, the part decisions, one camera
model for numpy and JAX, and commands whose ``--help`` does not load JAX."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from rawnerf.nerf.model.camera import decide_saturation, expose
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.model.maskhead import MaskConfig, decide_mask
from rawnerf.nerf.model.parts import Decision, Part, with_parts
from rawnerf.nerf.model.sites import SiteLayout, decide_sites
from rawnerf.nerf.model.transient import TransientConfig, decide_transients
from rawnerf.nerf.training.rundir import RunDir, SavedRun
from rawnerf.nerf.training.config import RunConfig
from rawnerf.rawio import RawnerfError


@pytest.mark.parametrize("command", ["train", "ingest", "develop"])
def test_command_modules_load_without_jax(command: str) -> None:
    # The CLIs parse their arguments before anything heavy loads, so --help answers at once.
    code = f"import sys, rawnerf.cli.{command}; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_saved_run_round_trips_and_a_damaged_config_names_the_file(tmp_path: Path) -> None:
    files = RunDir(tmp_path / "run")
    saved = SavedRun(run=RunConfig(steps=7, transients="on"), model=ModelConfig(transient=TransientConfig(lambda_u=0.03)),
                     total_steps=7, dataset=tmp_path / "ds", devices=("cpu:0",),
                     analysis=(Decision(Part.TRANSIENTS, True, "--transients on"),))  # fmt: skip
    files.write_config(saved)
    back = files.read_config()
    assert back == saved
    # A config written by a version with settings this one lacks still loads (they are dropped).
    record = json.loads(files.config.read_text())
    record["run"]["eval_every"] = 500
    files.config.write_text(json.dumps(record))
    assert files.read_config().run == saved.run
    files.config.write_text('{"run": {}, "model": 3}')
    with pytest.raises(RawnerfError, match=r"config\.json.*not a rawnerf run config"):
        files.read_config()
    files.config.write_text("{")
    with pytest.raises(RawnerfError, match=r"config\.json.*unreadable"):
        files.read_config()
    with pytest.raises(RawnerfError, match="no config.json"):
        RunDir(tmp_path / "none").read_config()


def test_decisions_set_their_model_fields_and_round_trip() -> None:
    decisions = [
        decide_saturation(0.0),
        decide_sites({"GRBG"}),
        decide_mask(0.25),
        decide_transients(None, 0, ["a", "b"], "on", 0, lambda_u=0.05),
    ]
    model = with_parts(ModelConfig(), decisions)
    assert model.white is None and model.sites == SiteLayout.from_cfa("GRBG")
    assert model.mask == MaskConfig(mean_fraction=0.25) and model.transient == TransientConfig(lambda_u=0.05)
    # Off, a part's field is its "none": no clip, one ray per pixel, no head.
    off = with_parts(model, [decide_saturation(0.5), decide_sites({"RGGB", "GBRG"}), decide_mask(None),
                             decide_transients(None, 0, ["a"], "off", 0)])  # fmt: skip
    assert off.white == 1.0 and off.sites == SiteLayout() and off.mask is None and off.transient is None
    for d in decisions:
        again = Decision.from_json(json.loads(json.dumps(d.to_json())))
        assert (again.part, again.on, again.reason) == (d.part, d.on, d.reason)
    # The saved form is the name people read, as config.json has always held it.
    assert decisions[0].to_json()["part"] == "saturation" and Part("sensor sampling") is Part.SENSOR_SITES


@pytest.mark.parametrize("white", [1.0, None])
def test_one_camera_model_for_numpy_and_jax(white: float | None) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0.0, 2.0, (64, 3)).astype(np.float32)
    exposure = rng.uniform(0.25, 4.0, 64).astype(np.float32)
    group = rng.integers(0, 3, 64).astype(np.int32)
    calibration = rng.uniform(-0.1, 0.1, (3, 3)).astype(np.float32)
    gain = rng.uniform(0.9, 1.1, (64, 3)).astype(np.float32)
    on_device = expose(jnp.asarray(rgb), jnp.asarray(exposure), jnp.asarray(calibration), jnp.asarray(group), 1, white,
                       jnp.asarray(gain))  # fmt: skip
    on_host = expose(rgb, exposure, calibration, group, 1, white, gain)
    assert isinstance(on_host, np.ndarray) and on_host.dtype == np.float32
    np.testing.assert_allclose(np.asarray(on_device), on_host, rtol=1e-6)
    # The reference group is never corrected; every other is, per channel.
    ref = group == 1
    expected = rgb * gain * exposure[:, None] * np.where(ref[:, None], 1.0, 1.0 + calibration[group])
    np.testing.assert_allclose(on_host, expected if white is None else np.minimum(expected, white), rtol=1e-6)
    # A whole image of one frame: a scalar exposure and group, per-site images too.
    image = rgb.reshape(4, 16, 3)
    one = expose(image, np.float32(2.0), calibration, 2, 1, white)
    np.testing.assert_allclose(one, expose(image, np.full((4, 16), 2.0, np.float32), calibration,
                                           np.full((4, 16), 2, np.int32), 1, white), rtol=1e-6)  # fmt: skip
    sites = rgb.reshape(4, 4, 4, 3)
    assert expose(sites, np.float32(1.0), calibration, 0, 1, white).shape == (4, 4, 4, 3)


def test_every_bench_parses_its_options_so_help_answers() -> None:
    # A bench reading sys.argv[1] by hand took "--help" for a file name; one with no parser ran a
    # ten-minute benchmark instead of printing its usage.
    import ast

    bench = Path(__file__).resolve().parents[1] / "bench"
    # trade_worker.py is the trade-off bench's worker process (JOB.json RESULT.json), not a bench.
    for path in sorted(p for p in bench.glob("*.py") if p.name != "trade_worker.py"):
        tree = ast.parse(path.read_text())
        mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
        if not mains:
            continue
        source = ast.unparse(tree)
        assert "tyro.cli(" in source or "ArgumentParser(" in source, f"{path.name} has no option parser"
        picked = [n for n in ast.walk(tree) if isinstance(n, ast.Subscript) and ast.unparse(n.value) == "sys.argv"
                  and isinstance(n.slice, ast.Constant)]  # fmt: skip
        assert not picked, f"{path.name} takes an argument from sys.argv by position"
