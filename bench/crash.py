"""Benchmark: crash safety. ``kill -9`` rawnerf-ingest and rawnerf-train at random points, rerun, compare.

Each command runs as a subprocess of this script and is killed with SIGKILL (no
cleanup of any kind runs) at seeded random times spread over its run time, which
is measured first from uninterrupted runs.

- **ingest**: a small synthetic capture with its true poses (so the pose stage is
  deterministic; SfM is not bit-reproducible). Each kill, at a uniform random time
  within the shortest uninterrupted run seen (an attempt that outruns its kill is
  kept as a trial and another one is made), is followed by a rerun of the same
  command into the same output. The output must be byte-identical to an
  uninterrupted ingest: the same file list and the sha256 of every file, except
  that ``manifest.json`` is compared with its ``timings`` key (stage durations, the
  only run-dependent field) removed. Nothing may be left beside the output after
  the rerun (temporary directories, lock file), and no decode worker may outlive
  its killed parent. Every other kill runs with ``--overwrite`` over a different,
  older dataset: right after the kill the output must be either that old dataset,
  untouched, or the complete new one, never a mixture or nothing.
- **train**: a tiny dataset (32x24 pixels), a fixed seed, a few hundred rays a
  step. An uninterrupted run is the reference (a second one checks that runs
  repeat bit for bit, and times the phases). Then one run is killed N times, each
  attempt resumed with ``--resume`` (or started afresh while it has no
  config.json yet), and finally left to finish. The kills are spread over the
  run: a fifth during start-up (a uniform random time within it), the rest in the
  training loop, each a uniform random time within one checkpoint interval after a
  sorted random step, and one more during the final evaluation. The held-out PSNR
  (metrics.json) must be within 0.1 dB of the reference; the final parameters and
  the log's progress lines are compared too. A second run writes a checkpoint
  every step, and every other loop kill waits for a checkpoint write in progress
  (a temporary checkpoint file present): kills that land inside a write are
  counted (the kill left a temporary file behind). After some kills its newest
  checkpoint is damaged on purpose: a later resume must say it falls back to the
  previous one.

The JAX compilation cache (in the work directory) makes restarts quicker; cached
and fresh compilations give the same bits (the reference compiles fresh).

Run: ``.venv/bin/python -m bench.crash`` (``--kills 10``, ``--seed 0``); results in
``bench/results/crash.json``. ``tests/test_crash.py`` runs the same code with 3 kills.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .common import print_table, write_json

BIN = Path(sys.executable).parent
#: The environment variable that marks every process this script starts (and their children).
MARK = "RAWNERF_CRASH_BENCH"


# --- processes ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Attempt:
    """One subprocess run: killed or not, its exit status, output and line arrival times."""

    killed: bool
    returncode: int
    seconds: float
    stdout: str
    stderr: str
    line_times: tuple[tuple[float, str], ...]  # (seconds since start, stdout line)
    alive_after_kill: int = 0  # its child processes still running the moment it was killed and reaped
    children_gone_s: float = 0.0  # how long after the kill the last of them exited (10 s at most)


def bench_env(work: Path, marker: str) -> dict[str, str]:
    """The environment of every subprocess: marked, unbuffered, with a JAX compilation cache (the
    caller's, as the test suite's, or one in ``work``)."""
    env = dict(os.environ)
    env.update({
        MARK: marker,
        "PYTHONUNBUFFERED": "1",
        "JAX_COMPILATION_CACHE_DIR": os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(work / "jax-cache"),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    })  # fmt: skip
    return env


#: When to kill a running attempt: called with the seconds since it started, every few milliseconds.
Trigger = Callable[[float], bool]


def after(seconds: float) -> Trigger:
    return lambda t: t >= seconds


def either(a: Trigger, b: Trigger) -> Trigger:
    return lambda t: a(t) or b(t)


def run_attempt(cmd: Sequence[str], env: dict[str, str], kill: Trigger | None, timeout: float = 900.0) -> Attempt:
    """Runs ``cmd``; SIGKILLs it (the process itself, as the OOM killer would) when ``kill`` says so."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(list(cmd), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[tuple[float, str]] = []
    err: list[str] = []

    def read_out() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append((time.perf_counter() - t0, line))

    def read_err() -> None:
        assert proc.stderr is not None
        err.append(proc.stderr.read())

    readers = [threading.Thread(target=read_out, daemon=True), threading.Thread(target=read_err, daemon=True)]
    for r in readers:
        r.start()
    killed, alive, gone = False, 0, 0.0
    while proc.poll() is None:
        t = time.perf_counter() - t0
        if (kill is not None and kill(t)) or t > timeout:
            os.kill(proc.pid, signal.SIGKILL)
            killed = kill is not None and t <= timeout
            proc.wait()
            t_kill = time.perf_counter()
            alive = len(marked_pids(env[MARK]))  # its children (they hold the pipes the readers wait on)
            while marked_pids(env[MARK]) and time.perf_counter() < t_kill + 10.0:
                time.sleep(0.02)
            gone = time.perf_counter() - t_kill if alive else 0.0
            break
        time.sleep(0.003)
    seconds = time.perf_counter() - t0
    for r in readers:
        r.join(timeout=30)
    return Attempt(killed, proc.returncode, seconds, "".join(t for _, t in lines), "".join(err), tuple(lines), alive, gone)


def run_ok(cmd: Sequence[str], env: dict[str, str]) -> Attempt:
    """Runs ``cmd`` to the end; raises if it fails."""
    attempt = run_attempt(cmd, env, None)
    if attempt.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({attempt.returncode}):\n{attempt.stderr[-3000:]}")
    return attempt


def marked_pids(marker: str) -> list[int]:
    """Live processes whose environment carries ``MARK=marker`` (this script's children and theirs)."""
    needle = f"{MARK}={marker}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes()
            state = next((ln for ln in (entry / "status").read_text().splitlines() if ln.startswith("State:")), "")
        except OSError:
            continue
        if needle in environ.split(b"\0") and "zombie" not in state:
            found.append(int(entry.name))
    return found


def orphans_after(marker: str, grace_s: float = 10.0) -> list[int]:
    """Marked processes still alive after waiting up to ``grace_s``; they are then killed (they are this script's)."""
    t0 = time.perf_counter()
    while (left := marked_pids(marker)) and time.perf_counter() < t0 + grace_s:
        time.sleep(0.05)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return left


# --- ingest ------------------------------------------------------------------------------------


def make_capture(root: Path, views: int, width: int, height: int, seed: int = 1) -> Path:
    """A dark-room capture with its true poses as transforms.json (deterministic pose import)."""
    from rawnerf.synth.capture import make_capture as synth_capture
    from rawnerf.synth.capture import write_true_poses
    from rawnerf.synth.presets import preset_by_name

    preset = dataclasses.replace(preset_by_name("dark-room"), views=views, test_views=1, width=width, height=height, jpeg=False)
    synth_capture(root, preset, seed=seed)
    write_true_poses(root)
    return root


def dataset_digest(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root``; manifest.json with its ``timings`` key removed."""
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        data = p.read_bytes()
        if p.name == "manifest.json" and p.parent == root:
            manifest = json.loads(data)
            manifest.pop("timings", None)  # stage durations: the only field that differs run to run
            data = json.dumps(manifest, sort_keys=True).encode()
        out[str(p.relative_to(root))] = hashlib.sha256(data).hexdigest()
    return out


def beside(out: Path) -> list[str]:
    """Everything in the output's parent folder except the output itself (each trial has its own parent)."""
    return sorted(p.name for p in out.parent.iterdir() if p.name != out.name) if out.parent.is_dir() else []


def ingest_crash(work: Path, kills: int, seed: int, views: int = 24, width: int = 256, height: int = 192) -> dict[str, Any]:
    """Kills rawnerf-ingest ``kills`` times (see the module docstring); returns per-kill results."""
    marker = uuid.uuid4().hex
    env = bench_env(work, marker)
    capture = make_capture(work / "capture", views, width, height)
    cmd = [str(BIN / "rawnerf-ingest"), str(capture), "--holdout-every", "6", "-o"]
    times, digests = [], []
    for k in range(2):  # two uninterrupted runs: the reference, and a check that ingest repeats exactly
        ref = work / f"ingest-ref{k}" / "dataset"
        times.append(run_ok(cmd + [str(ref)], env).seconds)
        digests.append(dataset_digest(ref))
    reference = digests[0]
    older = work / "ingest-older" / "dataset"  # a different dataset for --overwrite to replace
    run_ok(cmd[:-3] + ["--holdout-every", "4", "-o", str(older)], env)
    older_digest = dataset_digest(older)
    assert older_digest != reference
    full_s = min(times)
    rng = np.random.default_rng(seed)
    trials: list[dict[str, Any]] = []
    # Until ``kills`` kills have landed: an attempt that outruns its kill time counts as a trial (its rerun
    # is checked too) and shortens the run time the next kill times are drawn from.
    while sum(t["killed"] for t in trials) < kills and len(trials) < 2 * kills:
        i = len(trials)
        overwrite = i % 2 == 1
        out = work / f"ingest-kill{i:02d}" / "dataset"
        if overwrite:
            shutil.copytree(older, out)
        extra = ["--overwrite"] if overwrite else []
        delay = float(rng.uniform(0.0, full_s))
        first = run_attempt(cmd + [str(out)] + extra, env, after(delay))
        if not first.killed:
            full_s = min(full_s, first.seconds)
        orphans = orphans_after(marker, grace_s=1.0)  # run_attempt waited 10 s already
        after_kill = "missing" if not out.exists() else ("new" if dataset_digest(out) == reference else
                     "old" if dataset_digest(out) == older_digest else "partial")  # fmt: skip
        left_by_kill = beside(out)
        second = run_attempt(cmd + [str(out)] + extra, env, None)
        trials.append({
            "kill_at_s": delay,
            "killed": first.killed,
            "overwrite": overwrite,
            "output_after_kill": after_kill,
            "left_beside_after_kill": left_by_kill,
            "workers_alive_at_kill": first.alive_after_kill,  # decode workers (and their resource tracker)
            "workers_gone_after_s": first.children_gone_s,
            "orphan_workers": len(orphans),  # still alive 10 s after the kill
            "rerun_rc": second.returncode,
            # A kill after the final rename leaves the finished dataset: the rerun then refuses to replace it.
            "rerun_ok": second.returncode == 0 or (after_kill == "new" and "already exists" in second.stderr),
            "identical_after_rerun": out.is_dir() and dataset_digest(out) == reference,
            "left_beside_after_rerun": beside(out),
        })  # fmt: skip
    return {
        "capture": {"views": views, "width": width, "height": height},
        "uninterrupted_s": times,
        "uninterrupted_repeat_identical": digests[0] == digests[1],
        "files": sorted(reference),
        "trials": trials,
    }


# --- train -------------------------------------------------------------------------------------


def make_tiny_dataset(work: Path) -> Path:
    """A 10-view dark-room dataset of 32x24 binned pixels (2 held out), true poses."""
    from rawnerf.dataset.ingest import IngestConfig, ingest

    capture = make_capture(work / "tiny-capture", views=10, width=64, height=48, seed=2)
    ingest(capture, work / "tiny-dataset", IngestConfig(workers=1, holdout_every=5))
    return work / "tiny-dataset"


@dataclasses.dataclass(frozen=True)
class Timeline:
    """Where an uninterrupted train run spends its time: start-up, the loop, evaluation (seconds)."""

    startup_s: float
    loop_s: float
    finish_s: float


def timeline_of(attempt: Attempt) -> Timeline:
    steps = [t for t, line in attempt.line_times if line.startswith("step ")]
    if len(steps) < 2:
        return Timeline(attempt.seconds * 0.5, attempt.seconds * 0.25, attempt.seconds * 0.25)
    interval = (steps[-1] - steps[0]) / (len(steps) - 1)
    start = max(0.0, steps[0] - interval)
    return Timeline(start, steps[-1] - start, attempt.seconds - steps[-1])


def kill_schedule(kills: int, steps: int, rng: np.random.Generator) -> list[tuple[str, int]]:
    """(phase, step) of each kill: ``kills`` kills, a fifth of them in start-up (at random places in the
    order) and the rest in the training loop just after sorted random steps; then one more in the final
    evaluation, which a short evaluation can outrun (so at least ``kills`` kills land)."""
    n_start = max(1, kills // 5) if kills >= 2 else 0
    loop = [("loop", int(t)) for t in np.sort(rng.integers(1, steps, kills - n_start))]
    at = set(rng.choice(kills, n_start, replace=False).tolist())
    it = iter(loop)
    return [("startup", 0) if k in at else next(it) for k in range(kills)] + [("finish", steps)]


def when_writing(run_dir: Path, step: int, give_up_s: float) -> Trigger:
    """Fires once the checkpoint of ``step`` (or a later one) exists and a checkpoint is being written
    (a temporary checkpoint file is there), or ``give_up_s`` after that step if no write is caught."""
    reached: list[float] = []

    def fire(t: float) -> bool:
        if not reached and newest_step(run_dir) >= step:
            reached.append(t)
        return bool(reached) and (t >= reached[0] + give_up_s or any((run_dir / "checkpoints").glob(".ckpt_*.tmp.*")))

    return fire


def when_step(run_dir: Path, step: int, extra_s: float) -> Trigger:
    """Fires ``extra_s`` after the checkpoint of ``step`` (or a later one) appears in ``run_dir``."""
    seen: list[float] = []

    def fire(t: float) -> bool:
        if not seen and newest_step(run_dir) >= step:
            seen.append(t)
        return bool(seen) and t >= seen[0] + extra_s

    return fire


def newest_step(run_dir: Path) -> int:
    names = sorted((run_dir / "checkpoints").glob("ckpt_*.npz")) if (run_dir / "checkpoints").is_dir() else []
    return int(names[-1].stem.split("_")[1]) if names else 0


def temporary_checkpoints(run_dir: Path) -> set[tuple[str, int]]:
    """(name, mtime) of the temporary files of checkpoint writes in progress (or cut short by a kill)."""
    d = run_dir / "checkpoints"
    return {(p.name, p.stat().st_mtime_ns) for p in d.glob(".ckpt_*.tmp.*")} if d.is_dir() else set()


def final_leaves(run_dir: Path) -> list[np.ndarray]:
    with np.load(sorted((run_dir / "checkpoints").glob("ckpt_*.npz"))[-1], allow_pickle=False) as data:
        return [data[k] for k in sorted(data.files) if k.startswith("leaf_")]


def progress_lines(run_dir: Path) -> list[tuple[int, float, float, int]]:
    """(step, loss, psnr, skipped) of each progress line of log.jsonl: everything but the timings."""
    out = []
    for line in (run_dir / "log.jsonl").read_text().splitlines():
        r = json.loads(line)
        if "event" not in r:
            out.append((r["step"], r["loss"], r["psnr"], r["skipped"]))
    return out


def corrupt_newest(run_dir: Path, rng: np.random.Generator) -> str | None:
    """Damages the newest checkpoint (truncates it or flips a byte); returns its name."""
    names = sorted((run_dir / "checkpoints").glob("ckpt_*.npz"))
    if len(names) < 2:
        return None
    path = names[-1]
    data = bytearray(path.read_bytes())
    if rng.random() < 0.5:
        data = data[: len(data) // 2]
    else:
        data[int(rng.integers(len(data)))] ^= 0xFF
    path.write_bytes(bytes(data))
    return path.name


def train_crash(
    work: Path,
    dataset: Path,
    kills: int,
    seed: int,
    *,
    steps: int,
    checkpoint_every: int,
    rays: int = 256,
    corrupt: Sequence[int] = (),
    mid_write_every: int = 0,
    name: str = "train",
    references: int = 2,
    options: Sequence[str] = (),
) -> dict[str, Any]:
    """Kills rawnerf-train ``kills`` times, resuming each time (see the module docstring).

    ``corrupt``: the kill numbers after which the newest checkpoint is damaged before resuming.
    ``mid_write_every``: every Nth loop kill waits, after its step, for a checkpoint write in
    progress (a temporary checkpoint file) instead of a random time (0: none does).
    ``references``: uninterrupted runs to compare with; with 2 the result says whether they
    are bit-identical (``repeat_bit_identical``; None with 1: a killed run identical to its one
    reference already shows that two processes give the same bits). ``options``: more
    rawnerf-train options for every attempt.
    """
    marker = uuid.uuid4().hex
    env = bench_env(work, marker)
    cmd = [str(BIN / "rawnerf-train"), str(dataset), "--steps", str(steps), "--seed", "7", "--rays-per-step", str(rays),
           "--log-every", "25", "--checkpoint-every", str(checkpoint_every), *options, "-o"]  # fmt: skip
    refs = [work / f"{name}-ref{k}" for k in range(references)]
    uninterrupted = [run_ok(cmd + [str(r)], env) for r in refs]
    timeline = timeline_of(uninterrupted[-1])  # the warm-cache one, like the resumed attempts, where there are two
    run_dir = work / f"{name}-killed"
    rng = np.random.default_rng(seed)
    interval_s = timeline.loop_s * checkpoint_every / steps  # between two checkpoints
    trials: list[dict[str, Any]] = []
    stderrs: list[str] = []  # of every attempt, in order
    damaged: dict[str, int] = {}  # checkpoint name -> number of attempts made before it was damaged
    schedule = kill_schedule(kills, steps, rng)
    if mid_write_every:
        loops = [k for k, (phase, _) in enumerate(schedule) if phase == "loop"]
        for k in loops[mid_write_every - 1 :: mid_write_every]:
            schedule[k] = ("write", schedule[k][1])
    for phase, target in schedule:
        start = newest_step(run_dir)
        if phase == "write" and start < steps:
            trigger = when_writing(run_dir, max(target, start + 1), 20 * interval_s)
        elif phase == "startup" and start < steps:
            # At a random time in start-up, at the latest when the attempt writes its first checkpoint.
            trigger = either(after(float(rng.uniform(0.0, timeline.startup_s))), when_step(run_dir, start + 1, 0.0))
        elif phase == "loop" and start < steps:
            trigger = when_step(run_dir, max(target, start + 1), float(rng.uniform(0.0, interval_s)))
        else:  # during the evaluation that follows the last step (its first half: it varies with the load)
            trigger = when_step(run_dir, steps, float(rng.uniform(0.0, 0.5 * timeline.finish_s)))
        resume = (run_dir / "config.json").is_file()
        before = temporary_checkpoints(run_dir)
        attempt = run_attempt(cmd + [str(run_dir)] + (["--resume"] if resume else []), env, trigger)
        stderrs.append(attempt.stderr)
        trial = {"phase": phase, "target_step": target, "from_step": start, "resumed": resume, "killed": attempt.killed,
                 "kill_at_s": attempt.seconds, "reached_step": newest_step(run_dir),
                 "mid_checkpoint_write": bool(temporary_checkpoints(run_dir) - before)}  # fmt: skip
        trials.append(trial)
        if not attempt.killed:
            trial["rc"] = attempt.returncode
            break  # it finished before its kill
        if len(trials) in corrupt and (name_damaged := corrupt_newest(run_dir, rng)) is not None:
            trial["corrupted"] = name_damaged
            damaged[name_damaged] = len(stderrs)
    orphans = orphans_after(marker, grace_s=2.0)
    finish = run_ok(cmd + [str(run_dir), "--resume"], env) if trials[-1]["killed"] else attempt
    if finish is not attempt:
        stderrs.append(finish.stderr)
    # A damaged checkpoint must be reported ("unusable ...; falling back") by a later attempt: the first that
    # got as far as loading, at the latest the final one.
    fallback_seen = {n: any(f"{n}: unusable checkpoint" in e and "falling back" in e for e in stderrs[k:])
                     for n, k in damaged.items()}  # fmt: skip
    ref_metrics = json.loads((refs[0] / "metrics.json").read_text())["held_out"]
    metrics = json.loads((run_dir / "metrics.json").read_text())["held_out"]
    a, b = final_leaves(refs[0]), final_leaves(run_dir)
    return {
        "steps": steps,
        "checkpoint_every": checkpoint_every,
        "rays_per_step": rays,
        "uninterrupted_s": [u.seconds for u in uninterrupted],
        "timeline": dataclasses.asdict(timeline),
        "repeat_bit_identical": None if len(refs) < 2 else all(np.array_equal(x, y) for x, y in zip(final_leaves(refs[0]), final_leaves(refs[1]))),
        "trials": trials,
        "kills": sum(t["killed"] for t in trials),
        "kills_mid_checkpoint_write": sum(bool(t.get("mid_checkpoint_write")) for t in trials),
        "corrupted": sorted(damaged),
        "fallback_seen": fallback_seen,
        "fallback_warnings": sum(e.count("unusable checkpoint") for e in stderrs),
        "orphans": len(orphans),
        "final_rc": finish.returncode,
        "final_step": newest_step(run_dir),
        "raw_psnr_vs_clean": {"uninterrupted": ref_metrics["raw_psnr_vs_clean"], "killed": metrics["raw_psnr_vs_clean"]},
        "raw_psnr_vs_input": {"uninterrupted": ref_metrics["raw_psnr_vs_input"], "killed": metrics["raw_psnr_vs_input"]},
        "psnr_difference_db": abs(metrics["raw_psnr_vs_clean"] - ref_metrics["raw_psnr_vs_clean"]),
        "params_bit_identical": len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b)),
        "params_max_abs_difference": max(float(np.max(np.abs(x.astype(np.float64) - y.astype(np.float64)), initial=0.0))
                                         for x, y in zip(a, b)),  # fmt: skip
        "log_progress_identical": progress_lines(refs[0]) == progress_lines(run_dir),
    }


# --- main --------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10, help="kills per scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=800, help="training steps of the main train scenario")
    ap.add_argument("--keep", type=Path, default=None, help="keep the work directory here")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="rawnerf-crash-")) if args.keep is None else args.keep
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        ing = ingest_crash(work, args.kills, args.seed)
        dataset = make_tiny_dataset(work)
        tr = train_crash(work, dataset, args.kills, args.seed, steps=args.steps, checkpoint_every=20)
        ck = train_crash(work, dataset, args.kills, args.seed + 1, steps=300, checkpoint_every=1,
                         corrupt=(2, 5, 8), mid_write_every=2, name="train-ckpt1")  # fmt: skip
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    rows = []
    for i, t in enumerate(ing["trials"]):
        rows.append([i, "overwrite" if t["overwrite"] else "new", f"{t['kill_at_s']:.2f}", t["killed"], t["output_after_kill"],
                     " ".join(t["left_beside_after_kill"]) or "-", t["workers_alive_at_kill"], f"{t['workers_gone_after_s']:.2f}",
                     t["orphan_workers"], t["rerun_rc"],
                     t["identical_after_rerun"], " ".join(t["left_beside_after_rerun"]) or "-"])  # fmt: skip
    print_table(
        f"rawnerf-ingest killed {sum(t['killed'] for t in ing['trials'])} times (uninterrupted "
        f"{np.median(ing['uninterrupted_s']):.2f} s; two uninterrupted runs identical: {ing['uninterrupted_repeat_identical']})",
        ["#", "output", "kill at s", "killed", "after kill", "left beside", "workers at kill", "gone after s", "orphans 10 s later", "rerun rc",
         "identical", "left after rerun"],
        rows,
    )
    for label, r in (("checkpoint every 20 steps", tr), ("checkpoint every step, newest corrupted 3 times", ck)):
        rows = [[i, t["phase"], t["target_step"] if t["phase"] in ("loop", "write") else "-", t["from_step"], f"{t['kill_at_s']:.2f}",
                 t["reached_step"], t["killed"], t["mid_checkpoint_write"], t.get("corrupted", "-")]
                for i, t in enumerate(r["trials"])]  # fmt: skip
        print_table(
            f"rawnerf-train ({label}; {r['steps']} steps): {r['kills']} kills, {r['kills_mid_checkpoint_write']} during a "
            f"checkpoint write, {r['fallback_warnings']} fallback warnings, orphans {r['orphans']}",
            ["#", "phase", "after step", "from step", "killed at s", "reached", "killed", "mid write", "corrupted"],
            rows,
        )
        print(
            f"  held-out raw PSNR vs clean: uninterrupted {r['raw_psnr_vs_clean']['uninterrupted']:.4f} dB, killed+resumed "
            f"{r['raw_psnr_vs_clean']['killed']:.4f} dB (difference {r['psnr_difference_db']:.2g} dB); params bit-identical "
            f"{r['params_bit_identical']} (max abs diff {r['params_max_abs_difference']:.2g}); log identical "
            f"{r['log_progress_identical']}; two uninterrupted runs bit-identical {r['repeat_bit_identical']}"
        )
    checks = verdicts(ing, [tr, ck], args.kills)
    print_table("checks", ["check", "passed"], list(checks.items()))
    write_json("crash", {"seconds": time.perf_counter() - t0, "load": os.getloadavg(), "checks": checks, "ingest": ing,
                         "train": tr, "train_checkpoint_every_step": ck})  # fmt: skip


def verdicts(ing: dict[str, Any], trains: Sequence[dict[str, Any]], kills: int) -> dict[str, bool]:
    """The issue's acceptance checks, from the results of :func:`ingest_crash` and :func:`train_crash`."""
    t = ing["trials"]
    return {
        f"ingest: >= {kills} kills": sum(x["killed"] for x in t) >= kills,
        "ingest: rerun after each kill byte-identical (manifest timings aside)": all(x["rerun_ok"] and x["identical_after_rerun"] for x in t),
        "ingest: output after a kill is absent, the old one or the complete new one": all(x["output_after_kill"] != "partial" for x in t),
        "ingest: nothing left beside the output after the rerun": all(not x["left_beside_after_rerun"] for x in t),
        "ingest: no decode worker outlives a kill": all(x["orphan_workers"] == 0 for x in t),
        f"train: >= {kills} kills per run": all(r["kills"] >= kills for r in trains),
        "train: resumed held-out PSNR within 0.1 dB": all(r["psnr_difference_db"] < 0.1 for r in trains),
        "train: resumed parameters bit-identical": all(r["params_bit_identical"] for r in trains),
        "train: every damaged checkpoint reported and fallen back from": all(all(r["fallback_seen"].values()) for r in trains),
    }


if __name__ == "__main__":
    main()
