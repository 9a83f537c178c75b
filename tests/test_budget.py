"""--minutes bounds the whole command: the budget's arithmetic, the probe and the loop stopped by
their deadlines (fake clocks, no timed assertions), the spent-time lines, the chooser's clock."""

from __future__ import annotations

import dataclasses
import json
import types
from pathlib import Path

import jax
import pytest

from rawnerf.cli.train import main as train_main
from rawnerf.nerf.outputs.evaluate import evaluate_run
from rawnerf.nerf.training import probe as probe_module
from rawnerf.nerf.training.auto import choose_preset
from rawnerf.nerf.training.budget import Budget, Spent, time_lines, time_record
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.data import starting_radiance
from rawnerf.nerf.training.loop import run_plan
from rawnerf.nerf.training.plan import (
    CHECKPOINT_BYTES_PER_S,
    EVALUATION_FIXED_S,
    MIN_STEPS,
    PROBE_SHARE,
    RENDER_CHUNK,
    RENDER_COMPILE_SHARE,
    RENDER_PER_TRAIN_RAY,
    StepTiming,
    decide_parts,
    evaluation_seconds,
    plan_run,
    steps_for_budget,
)
from rawnerf.nerf.training.probe import probe_scene
from rawnerf.nerf.training.rundir import load_run
from rawnerf.nerf.training.step import make_train_step
from rawnerf.rawio import RawnerfError


@pytest.fixture(scope="module")
def nano(nano_dataset: Path) -> Path:
    """10 dark-room views of 32x24 binned pixels (2 held out), true poses (the session's)."""
    return nano_dataset


def test_budget_arithmetic() -> None:
    b = Budget.of_minutes(2, start=100.0)
    assert b.seconds == 120.0 and b.deadline == 220.0
    assert b.left(now=150.0) == 70.0 and b.left(now=250.0) == -30.0
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(RawnerfError, match="positive number of minutes"):
            Budget.of_minutes(bad)


def test_steps_fill_the_time_left_less_the_checkpoints() -> None:
    timing = StepTiming(compile_s=5.0, step_s=0.5, rays_per_step=4096)
    assert steps_for_budget(timing, 100.0, checkpoint_every=500, state_bytes=0) == 200
    # One second a checkpoint: the last one, and one every 500 steps.
    one_second = int(CHECKPOINT_BYTES_PER_S)
    assert steps_for_budget(timing, 100.0, 500, one_second) == int(99.0 / (0.5 + 1.0 / 500))
    assert steps_for_budget(timing, -30.0, 500, 0) == MIN_STEPS  # overspent: the minimum


def test_the_evaluation_reserve_counts_pixels_compilation_and_alignment() -> None:
    timing = StepTiming(compile_s=20.0, step_s=0.4, rays_per_step=4000)
    space = types.SimpleNamespace(intrinsics=types.SimpleNamespace(width=100, height=100))  # 10000 px: 2 chunks
    model = types.SimpleNamespace(transient=None, poses=None)

    def dataset(pose_source: str, test: int = 3) -> types.SimpleNamespace:
        split = {"test": list(range(test)), "train": list(range(10))}
        return types.SimpleNamespace(indices=split.__getitem__, manifest=types.SimpleNamespace(pose_source=pose_source))

    render = 3 * 2 * RENDER_CHUNK * 1e-4 * RENDER_PER_TRAIN_RAY + RENDER_COMPILE_SHARE * 20.0
    assert evaluation_seconds(timing, model, dataset("file"), space) == pytest.approx(render + EVALUATION_FIXED_S)
    # SfM poses: the held-out cameras are aligned first (150 steps of 4096 rays, and a compilation).
    aligned = evaluation_seconds(timing, model, dataset("sfm"), space)
    assert aligned == pytest.approx(render + 150 * 4096 * 1e-4 + 20.0 + EVALUATION_FIXED_S)
    assert evaluation_seconds(timing, model, dataset("file", test=0), space) == EVALUATION_FIXED_S


def test_the_spent_lines() -> None:
    spent = Spent(load=3.0, probe=21.0, compile=14.0, training=243.0, evaluation=15.4)
    record = time_record(spent, 297.0, Budget(300.0, 0.0), evaluation_reserved_s=17.0, planned_steps=900, stopped_at=None)
    assert record["stages_s"]["other"] == pytest.approx(297.0 - 296.4)
    assert time_lines(record) == [
        "time: budget 5m00s: load+analysis 3s + probe 21s + compile 14s + training 4m03s + evaluation 15s + other 1s = 4m57s used (99 %)",
        "time: the evaluation took 15s of the 17s reserved for it",
    ]
    stopped = time_record(spent, 320.0, Budget(300.0, 0.0), planned_steps=900, stopped_at=812)
    assert time_lines(stopped)[-1] == "time: the time budget was reached at step 812 of 900"
    assert time_lines(time_record(Spent(training=70.0), 75.0)) == ["time: load+analysis 0s + probe 0s + compile 0s + "
                                                                   "training 1m10s + evaluation 0s + other 5s = 1m15s"]  # fmt: skip


def _counting(calls: list[int]):  # noqa: ANN202
    """make_train_step whose steps count themselves into ``calls``."""

    def make(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        real = make_train_step(*args, **kwargs)

        def step(state, data, key):  # noqa: ANN001, ANN202
            calls.append(1)
            return real(state, data, key)

        return step

    return make


def test_the_loop_stops_at_its_deadline_a_finished_evaluable_run(nano: Path, tmp_path: Path) -> None:
    run = RunConfig(steps=30, probe_steps=0, log_every=10, checkpoint_every=10, rays_per_step=256)  # the suite's nano runs' step
    calls: list[int] = []
    plan = plan_run(nano, tmp_path / "run", run, make_step=_counting(calls))
    assert plan.times.deadline is None and plan.budget is None
    # The fake clock reads one second a step run: past 14.5 s after the 15th step.
    warnings: list[str] = []
    result = run_plan(dataclasses.replace(plan, times=dataclasses.replace(plan.times, deadline=14.5)), on_warning=warnings.append, clock=lambda: float(len(calls)))
    assert result.step == 15 and len(calls) == 15
    assert warnings == ["time budget reached at step 15 of 30: training stops here (--resume would go on to 30)"]
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert {"event": "deadline", "step": 15, "total": 30} in log and log[-1]["step"] == 15
    assert load_run(tmp_path / "run").step == 15  # checkpointed there
    assert "steps" in evaluate_run(result) and (tmp_path / "run" / "metrics.json").is_file()
    # A deadline already gone still trains the minimum.
    calls.clear()
    again = plan_run(nano, tmp_path / "again", run, make_step=_counting(calls))
    assert run_plan(dataclasses.replace(again, times=dataclasses.replace(again.times, deadline=0.0)), on_warning=lambda m: None, clock=lambda: float(len(calls))).step == MIN_STEPS


def test_the_probe_stops_at_its_deadline_and_the_decisions_say_how_far_it_got(
    nano: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = plan_run(nano, tmp_path / "p", RunConfig(steps=20, probe_steps=0, rays_per_step=256))
    d = plan.dataset
    idx = d.indices("train")
    radiance = starting_radiance(d, idx, plan.data, lambda m: None)
    ticks = iter(range(1000))
    fit = probe_scene(d, idx, plan.data, plan.space, plan.model, d.manifest.exposure.reference_group, radiance,
                      jax.random.PRNGKey(1), 200, seconds=12.0, clock=lambda: float(next(ticks)))  # fmt: skip
    assert fit.steps == 12  # the first step (compiling) ends at reading 0; readings 1..11 are within its 12 s
    # Under a budget the probe gets PROBE_SHARE of it; the decision lines give the steps it ran.
    seen: dict[str, float | None] = {}

    def cut_probe(*args, seconds=None, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen["seconds"] = seconds
        return fit

    monkeypatch.setattr(probe_module, "probe_scene", cut_probe)
    notes: list[str] = []
    budget = Budget.of_minutes(5)
    decisions, _ = decide_parts(d, idx, plan.data, plan.space, plan.model, d.manifest.exposure.reference_group, radiance,
                                RunConfig(minutes=5), 1500, "why", budget, notes.append)  # fmt: skip
    assert seen["seconds"] == pytest.approx(PROBE_SHARE * 300.0)
    assert notes == [f"probe: stopped after 12 of 200 steps, its steps' share of the time budget ({100 * PROBE_SHARE:.0f} %, 30 s) spent"]
    transients = next(x for x in decisions if x.part.value == "transients")
    assert "after a 12-step probe" in transients.line()
    # A budget whose share is under MIN_PROBE_SHARE_S gets no probe at all.
    notes.clear()
    decisions, probe_s = decide_parts(d, idx, plan.data, plan.space, plan.model, d.manifest.exposure.reference_group, radiance,
                                      RunConfig(minutes=1), 300, "why", Budget.of_minutes(1), notes.append)  # fmt: skip
    assert probe_s == 0.0 and notes[0].startswith("probe: none, its share of the time budget (10 %, 6 s) would not pay")
    assert "no probe" in next(x for x in decisions if x.part.value == "transients").line()


def test_the_command_prints_and_records_how_its_budget_was_spent(nano: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        # A quarter minute: shorter than the command needs here (it then warns and trains its
        # minimum), which is enough to see every stage recorded; a longer one only costs time.
        train_main([str(nano), "-o", str(tmp_path / "run"), "--minutes", "0.25", "--log-every", "5", "--rays-per-step", "256"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    record = json.loads((tmp_path / "run" / "metrics.json").read_text())["time"]
    assert record["budget_s"] == 15.0 and set(record["stages_s"]) == {"load", "probe", "compile", "training", "evaluation", "other"}
    assert sum(record["stages_s"].values()) == pytest.approx(record["used_s"])
    assert record["evaluation_reserved_s"] > 0 and record["step"]["step_s"] > 0
    for line in time_lines(record)[:2]:
        assert line in out


def test_the_chooser_trains_each_preset_for_what_its_overheads_leave() -> None:
    table = {
        "format": "rawnerf-preset-table", "version": 1, "metric": "raw_psnr", "scene": "dark-room",
        "presets": {
            "fast": {"rays_per_s": 20000.0, "overhead_s": {"compile": 10.0, "evaluation": 10.0},
                     "points": [{"seconds": 60, "raw_psnr": 34.0}, {"seconds": 240, "raw_psnr": 36.0}]},
            "quality": {"rays_per_s": 5000.0, "overhead_s": {"compile": 60.0, "evaluation": 60.0},
                        "points": [{"seconds": 60, "raw_psnr": 33.0}, {"seconds": 240, "raw_psnr": 37.0}]},
        },
    }  # fmt: skip
    # 3 min: quality trains 60 s (33.0 dB), fast 160 s; 6 min: quality 240 s (37.0) beats fast's plateau.
    name, why = choose_preset(3, table)
    assert name == "fast" and "quality 33.0 dB" in why and "(2.67 min of training after 20 s of loading" in why
    assert choose_preset(6, table)[0] == "quality"
    name, why = choose_preset(1, table)  # 60 s: neither has trained long enough to be measured
    assert name == "fast" and "after 1 min of training, 1.33 min in all" in why
