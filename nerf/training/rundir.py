"""A run directory: what ``rawnerf-train`` writes and ``rawnerf-develop`` reads.

This module owns the layout (the plots inside ``plots/`` are :mod:`rawnerf.nerf.outputs.report`'s)::

    config.json        :class:`SavedRun`: the resolved run and model config, the dataset,
                       the scene space, the devices and every model decision with its reason
                       (what ``--resume`` reuses)
    checkpoints/       ckpt_XXXXXXXX.npz + .json (:mod:`.checkpoint`), the last few
    log.jsonl          one :class:`LogLine` per logged step; and one line per event
                       ({"event": "skipped" | "restore", "step": ...})
    metrics.json       at the end: held-out metrics, time, throughput, calibration
                       (:mod:`rawnerf.nerf.outputs.evaluate`)
    plots/             loss.png, psnr.png and contact_sheet.png

A :class:`TrainedRun` is one trained run, whether the loop just finished it
(:func:`rawnerf.nerf.training.loop.train`) or it was read back from its newest
checkpoint (:func:`load_run`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ...dataset.format import Dataset, load_dataset
from ...rawio import RawnerfError
from ...rawio.atomic import write_json
from ..model.parts import Decision
from ..model.config import ModelConfig, model_from_json, model_to_json
from ..model.render import SceneSpace
from .checkpoint import latest_checkpoint
from .config import RunConfig
from .data import space_from_manifest
from .health import Health
from .step import TrainState, init_state


@dataclasses.dataclass(frozen=True)
class RunDir:
    """The paths of a run directory (see the module docstring)."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def log(self) -> Path:
        return self.root / "log.jsonl"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.json"

    @property
    def plots(self) -> Path:
        return self.root / "plots"

    def holds_run(self) -> bool:
        """True when a run was started here (its config and checkpoint folder exist)."""
        return self.config.is_file() and self.checkpoints.is_dir()

    def read_config(self) -> SavedRun:
        """The run's :class:`SavedRun`.

        Raises:
            RawnerfError: no config.json, or one that is not a run's config.
        """
        try:
            record = json.loads(self.config.read_text())
        except FileNotFoundError:
            raise RawnerfError(self.root, "not a rawnerf run directory (no config.json)") from None
        except (OSError, ValueError) as exc:
            raise RawnerfError(self.config, f"unreadable run config ({exc})") from None
        return SavedRun.from_json(record, self.config)

    def write_config(self, saved: SavedRun) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        write_json(self.config, saved.to_json())

    def read_log(self, log_bytes: int | None = None, last_step: int | None = None) -> tuple[tuple[LogLine, ...], int]:
        """The progress lines of ``log.jsonl`` and the length of the log they end at.

        Events are skipped; reading stops at a line cut short (an interrupted write),
        after ``log_bytes`` bytes (the log's length when a checkpoint was written), or
        before the first line past ``last_step``. A resumed run cuts its log back to
        the length returned.
        """
        try:
            data = self.log.read_bytes()
        except OSError:
            return (), 0
        if log_bytes is not None:
            data = data[:log_bytes]
        kept, lines = 0, []
        for raw in data.splitlines(keepends=True):
            try:
                record = json.loads(raw)
                line = None if "event" in record else LogLine.from_json(record)
                step = int(record.get("step", 0))
            except (ValueError, KeyError, TypeError, AttributeError):
                break  # a line cut short by an interruption, or not a log line
            if not raw.endswith(b"\n") or (last_step is not None and step > last_step):
                break
            kept += len(raw)
            if line is not None:
                lines.append(line)
        return tuple(lines), kept


@dataclasses.dataclass(frozen=True)
class LogLine:
    """One progress line of ``log.jsonl``."""

    step: int
    total: int
    loss: float
    psnr: float  # raw-space PSNR of the training batch (from its MSE)
    rays_per_s: float
    elapsed_s: float  # training seconds since the run started (resumes included)
    eta_s: float
    skipped: int  # steps skipped so far (non-finite loss or gradients)

    @staticmethod
    def from_json(record: dict[str, Any]) -> LogLine:
        return LogLine(**{f.name: record[f.name] for f in dataclasses.fields(LogLine)})


@dataclasses.dataclass(frozen=True)
class SavedRun:
    """``config.json``: everything a resume or a render needs to rebuild the run.

    ``space`` is a summary for people (parameterisation, near, far, inner); the space
    itself is rebuilt from the dataset. ``analysis``: every model decision with its
    reason (:class:`rawnerf.nerf.model.parts.Decision`; their configs are in ``model``).
    """

    run: RunConfig
    model: ModelConfig
    total_steps: int
    dataset: Path
    space: dict[str, Any] = dataclasses.field(default_factory=dict)
    devices: tuple[str, ...] = ()
    analysis: tuple[Decision, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "run": dataclasses.asdict(self.run),
            "model": model_to_json(self.model),
            "total_steps": self.total_steps,
            "dataset": str(self.dataset),
            "space": dict(self.space),
            "devices": list(self.devices),
            "analysis": [d.to_json() for d in self.analysis],
        }

    @staticmethod
    def from_json(record: dict[str, Any], path: Path) -> SavedRun:
        try:
            # Settings a newer or older run config has and this one lacks are left out.
            known = {f.name for f in dataclasses.fields(RunConfig)}
            return SavedRun(
                run=RunConfig(**{k: v for k, v in record["run"].items() if k in known}),
                model=model_from_json(record["model"]),
                total_steps=int(record["total_steps"]),
                dataset=Path(record["dataset"]),
                space=dict(record.get("space", {})),
                devices=tuple(record.get("devices", ())),
                analysis=tuple(Decision.from_json(d) for d in record.get("analysis", ())),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RawnerfError(path, f"not a rawnerf run config ({type(exc).__name__}: {exc})") from None


def space_summary(space: SceneSpace) -> dict[str, Any]:
    """The scene space as ``config.json`` shows it to people."""
    return {"parameterisation": space.parameterisation, "near": space.near, "far": space.far, "inner": space.inner}


@dataclasses.dataclass(frozen=True, eq=False)
class TrainedRun:
    """A trained run: its config, dataset, scene space and the state of its last step.

    ``history``, ``health``, ``train_seconds`` and ``rays_per_s`` describe the training:
    of the process that just ran it (a resumed run: of its last session), or for a run
    read back by :func:`load_run`, of the whole run, from its log and checkpoint sidecar.
    """

    run_dir: Path
    saved: SavedRun
    dataset: Dataset
    space: SceneSpace
    state: TrainState
    step: int
    history: tuple[LogLine, ...] = ()
    health: Health = Health()
    train_seconds: float = 0.0
    rays_per_s: float = 0.0

    @property
    def files(self) -> RunDir:
        return RunDir(self.run_dir)

    @property
    def model(self) -> ModelConfig:
        return self.saved.model

    @property
    def params(self) -> dict[str, Any]:
        """Every parameter: ``field``, ``calibration`` and the optional parts'."""
        return self.state.params

    @property
    def field_params(self) -> Any:
        return self.state.params["field"]

    @property
    def calibration(self) -> np.ndarray:
        """(G, 3) float32 per-group shutter corrections (scale 1 + c; the reference group's unused)."""
        return np.asarray(jax.device_get(self.state.params["calibration"]))


def is_run_dir(path: str | Path) -> bool:
    return RunDir(Path(path)).holds_run()


def load_run(run_dir: str | Path) -> TrainedRun:
    """The newest valid checkpoint of a run directory, with its config and dataset.

    Raises:
        RawnerfError: not a run directory, an unreadable config, a dataset that is
            gone, or no usable checkpoint.
    """
    files = RunDir(Path(run_dir))
    if not files.holds_run():
        raise RawnerfError(files.root, "not a rawnerf run directory (no config.json and checkpoints/)")
    saved = files.read_config()
    dataset = load_dataset(saved.dataset)
    num_groups = len(dataset.manifest.exposure.groups)
    template = init_state(jax.random.PRNGKey(0), saved.model, num_groups, num_frames=len(dataset.indices("train")))
    found = latest_checkpoint(files.checkpoints, template)
    if found is None:
        raise RawnerfError(files.checkpoints, "no usable checkpoint")
    history, _ = files.read_log(last_step=found.step)
    seconds = history[-1].elapsed_s if history else 0.0
    return TrainedRun(
        run_dir=files.root,
        saved=saved,
        dataset=dataset,
        space=space_from_manifest(dataset.manifest),
        state=found.state,
        step=found.step,
        history=history,
        health=Health.from_json(found.run),
        train_seconds=seconds,
        rays_per_s=saved.model.rays_per_step * found.step / seconds if seconds > 0 else 0.0,
    )
