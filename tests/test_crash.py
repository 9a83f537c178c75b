"""Crash safety: real SIGKILLs of rawnerf-ingest and rawnerf-train (3 each), damaged checkpoints, stale leftovers.

The kill loops are ``bench/crash.py``'s (which runs them with 10 kills and more
steps); here each runs with a small count so the suite exercises them quickly.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from rawnerf.cli.train import main as train_main
from rawnerf.dataset.ingest import IngestConfig, ingest
from rawnerf.nerf.training.checkpoint import (
    latest_checkpoint,
    list_checkpoints,
    load_latest_checkpoint,
    save_checkpoint,
)
from rawnerf.nerf.model.field import FieldConfig
from rawnerf.nerf.model.config import ModelConfig
from rawnerf.nerf.training.step import init_state
from rawnerf.nerf.training.config import RunConfig
from rawnerf.nerf.training.loop import train
from rawnerf.rawio import RawnerfError

from bench import crash


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("crash")


def test_ingest_killed_three_times_reruns_to_identical_output(work: Path) -> None:
    # Kills at 13 %, 50 % and 60 % of an uninterrupted run (seeded).
    result = crash.ingest_crash(work, kills=3, seed=11, views=16, width=128, height=96)
    assert result["uninterrupted_repeat_identical"]
    pngs = [f"images/IMG_{i:04d}.png" for i in range(16)]  # every frame posed: one image each for nerfstudio
    assert result["files"] == sorted(["images.npy", "manifest.json", "saturated.npy", "transforms.json", *pngs])
    trials = result["trials"]
    assert sum(t["killed"] for t in trials) == 3 and {t["overwrite"] for t in trials} == {False, True}
    for t in trials:
        # Right after the kill the output is absent, the untouched old dataset or the complete new one.
        assert t["output_after_kill"] in ({"missing", "new"} if not t["overwrite"] else {"old", "new"}), t
        assert t["orphan_workers"] == 0, t
        assert t["rerun_ok"] and t["identical_after_rerun"], t
        assert t["left_beside_after_rerun"] == [], t


def test_train_killed_three_times_resumes_bit_identical(work: Path, nano_dataset: Path) -> None:
    # Kills after step 58, during a checkpoint write after step 75 (a checkpoint every 5 steps), one in
    # start-up and one in the final evaluation; the newest checkpoint is damaged after the second.
    # One uninterrupted reference: the killed run's bits equal to it show that runs repeat too. No
    # probe: the step is then the one the suite's other short runs on this dataset compiled.
    r = crash.train_crash(work, nano_dataset, kills=3, seed=4, steps=80, checkpoint_every=5, corrupt=(2,), mid_write_every=2,
                          references=1, options=("--probe-steps", "0"))  # fmt: skip
    assert [(t["phase"], t["target_step"]) for t in r["trials"]] == [("loop", 58), ("write", 75), ("startup", 0), ("finish", 80)]
    assert r["kills"] >= 3 and [t["phase"] for t in r["trials"]][-1] == "finish"
    assert r["final_rc"] == 0 and r["final_step"] == 80 and r["orphans"] == 0
    assert r["psnr_difference_db"] < 0.1
    assert r["params_bit_identical"] and r["params_max_abs_difference"] == 0.0
    assert r["log_progress_identical"]
    # Every checkpoint damaged on purpose was reported by a later resume.
    assert all(r["fallback_seen"][name] for name in r["corrupted"]), r["fallback_seen"]


def _tiny_state():  # noqa: ANN202
    cfg = ModelConfig(field=FieldConfig(resolution=(4, 4, 4), features=4, hidden=8))
    return init_state(jax.random.PRNGKey(3), cfg, 2)


def test_damaged_checkpoints_fall_back_in_order_and_strays_are_removed(tmp_path: Path) -> None:
    state = _tiny_state()
    key = jax.random.PRNGKey(7)
    for s in (10, 20, 30):
        save_checkpoint(tmp_path, state._replace(step=jnp.asarray(s, jnp.int32)), key, s, run={"lr_scale": 0.5, "step_seen": s})
    newest, middle, oldest = reversed(list_checkpoints(tmp_path))
    newest.write_bytes(newest.read_bytes()[:100])  # truncated, as by a full disk
    middle.with_suffix(".json").unlink()  # sidecar lost
    skipped: list[str] = []
    found = latest_checkpoint(tmp_path, state, on_skip=skipped.append)
    assert found is not None and found.step == 10 and int(found.state.step) == 10 and found.path == oldest
    assert found.run == {"lr_scale": 0.5, "step_seen": 10}
    assert len(skipped) == 2
    assert "ckpt_00000030.npz: unusable checkpoint (checksum mismatch); falling back" in skipped[0]
    assert "ckpt_00000020.json is missing" in skipped[1]
    # A sidecar that is not JSON, and one for another tree, are skipped too.
    oldest.with_suffix(".json").write_text("{not json")
    with pytest.warns(UserWarning, match="unusable checkpoint"):
        assert load_latest_checkpoint(tmp_path, state) is None
    # What a killed save leaves (temporary files, a sidecar without its .npz) goes at the next save.
    (tmp_path / ".ckpt_00000040.tmp.npz").write_bytes(b"partial")
    (tmp_path / ".ckpt_00000040.tmp.json").write_text("{")
    (tmp_path / "ckpt_00000005.json").write_text("{}")
    save_checkpoint(tmp_path, state._replace(step=jnp.asarray(40, jnp.int32)), key, 40, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt_00000030.json", "ckpt_00000030.npz", "ckpt_00000040.json", "ckpt_00000040.npz"]
    found = latest_checkpoint(tmp_path, state)
    assert found is not None and found.step == 40 and found.run == {}


def test_resume_falls_back_from_a_corrupt_newest_checkpoint_with_a_printed_warning(
    nano_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run_dir = tmp_path / "run"
    cfg = RunConfig(steps=30, log_every=10, checkpoint_every=10, rays_per_step=256, seed=5)
    train(nano_dataset, run_dir, cfg, stop_after=30)
    newest = run_dir / "checkpoints" / "ckpt_00000030.npz"
    original = newest.read_bytes()
    data = bytearray(original)
    data[len(data) // 3] ^= 0x01
    newest.write_bytes(bytes(data))
    with pytest.raises(SystemExit) as info:
        train_main([str(nano_dataset), "-o", str(run_dir), "--resume"])
    assert info.value.code == 0
    err = capsys.readouterr().err
    assert f"rawnerf-train: warning: {newest}: unusable checkpoint (checksum mismatch); falling back to the previous one" in err
    # Steps 21-30 were trained again from step 20: the same bytes, and the log cut back and rewritten once.
    assert newest.read_bytes() == original
    lines = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    assert [line["step"] for line in lines] == [10, 20, 30]
    assert json.loads((run_dir / "metrics.json").read_text())["steps"] == 30
    # With no usable checkpoint at all, a resume starts over (and says so), to the same result.
    for p in list_checkpoints(run_dir / "checkpoints"):
        p.write_bytes(b"")
    notes: list[str] = []
    again = train(nano_dataset, run_dir, cfg, resume=True, on_warning=notes.append)
    assert len(notes) == 4 and "no usable checkpoint; training starts again from step 0" in notes[-1]
    assert again.step == 30 and newest.read_bytes() == original


def test_ingest_clears_leftovers_of_killed_runs_and_restores_a_dataset_moved_aside(work: Path, tmp_path: Path) -> None:
    capture = crash.make_capture(tmp_path / "capture", views=4, width=64, height=48)
    out = tmp_path / "out" / "dataset"
    ingest(capture, out, IngestConfig(workers=1))
    digest = crash.dataset_digest(out)
    # An --overwrite killed between its two renames: the old dataset sits aside, the output is gone;
    # another killed run left a temporary directory and the lock file.
    os.replace(out, out.with_name(".dataset.old-12345"))
    (out.parent / ".dataset.abcd_123.tmp").mkdir()
    (out.parent / ".dataset.abcd_123.tmp" / "images.npy").write_bytes(b"half")
    (out.parent / ".dataset.lock").write_text("")
    unrelated = out.parent / ".dataset.keep.tmp"  # not a name rawnerf makes: left alone
    unrelated.mkdir()
    with pytest.raises(RawnerfError, match="already exists .recovered from an interrupted ingest"):
        ingest(capture, out, IngestConfig(workers=1))
    assert crash.dataset_digest(out) == digest
    assert sorted(p.name for p in out.parent.iterdir()) == [".dataset.keep.tmp", "dataset"]
    report = ingest(capture, out, IngestConfig(workers=1, overwrite=True))
    assert crash.dataset_digest(out) == digest and report.recovered == ()
    assert sorted(p.name for p in out.parent.iterdir()) == [".dataset.keep.tmp", "dataset"]


def test_ingest_refuses_while_another_holds_the_lock(tmp_path: Path) -> None:
    import fcntl

    capture = crash.make_capture(tmp_path / "capture", views=2, width=64, height=48)
    out = tmp_path / "dataset"
    with open(tmp_path / ".dataset.lock", "w") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX)
        with pytest.raises(RawnerfError, match="another ingest is writing it"):
            ingest(capture, out, IngestConfig(workers=1))
    assert not out.exists()
    assert ingest(capture, out, IngestConfig(workers=1)).kept == 2
