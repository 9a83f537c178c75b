"""A command's time budget (``--minutes``) and how it was spent, on one clock.

The clock is :func:`time.perf_counter`'s. ``rawnerf-train --minutes M`` starts its
:class:`Budget` when the command starts (before JAX is imported) and every stage
is counted against it: loading and analysing the dataset, the analysis probe,
compiling and timing the step, training and the final evaluation. :class:`Spent`
records the seconds of each stage; :func:`time_record` and :func:`time_lines` are
what metrics.json and the command print.

This module imports no JAX.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from ...rawio import RawnerfError

#: The stages of a run, in order, with their printed names; "other" is what is left
#: of the time used (imports, writing the config, the log and the summary).
STAGES: tuple[tuple[str, str], ...] = (
    ("load", "load+analysis"),
    ("probe", "probe"),
    ("compile", "compile"),
    ("training", "training"),
    ("evaluation", "evaluation"),
)


@dataclasses.dataclass(frozen=True)
class Budget:
    """``seconds`` of wall time from ``start`` (a :func:`time.perf_counter` reading)."""

    seconds: float
    start: float

    @staticmethod
    def of_minutes(minutes: float, start: float | None = None) -> Budget:
        """A budget of ``minutes`` starting at ``start`` (default: now).

        Raises:
            RawnerfError: not a positive, finite number of minutes.
        """
        if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
            raise RawnerfError(None, f"--minutes must be a positive number of minutes, not {minutes!r}")
        return Budget(float(minutes) * 60.0, time.perf_counter() if start is None else start)

    @property
    def deadline(self) -> float:
        """The perf_counter reading at which the budget is spent."""
        return self.start + self.seconds

    def left(self, now: float | None = None) -> float:
        """Seconds left at ``now`` (default: the clock now); negative once overspent."""
        return self.deadline - (time.perf_counter() if now is None else now)


@dataclasses.dataclass(frozen=True)
class Spent:
    """Seconds spent by stage (see :data:`STAGES`)."""

    load: float = 0.0
    probe: float = 0.0
    compile: float = 0.0
    training: float = 0.0
    evaluation: float = 0.0

    def plus(self, **seconds: float) -> Spent:
        """This record with ``seconds`` added to the named stages."""
        return dataclasses.replace(self, **{k: getattr(self, k) + v for k, v in seconds.items()})

    @property
    def total(self) -> float:
        return sum(getattr(self, k) for k, _ in STAGES)


def time_record(spent: Spent, used_s: float, budget: Budget | None = None, **planned: Any) -> dict[str, Any]:
    """metrics.json's ``time`` object: seconds by stage, ``other`` (``used_s`` less the
    stages), the seconds used, the budget (None without one) and ``planned`` (the plan's
    estimates, e.g. ``evaluation_reserved_s``, and where the loop stopped)."""
    stages = {k: getattr(spent, k) for k, _ in STAGES}
    return {
        "budget_s": None if budget is None else budget.seconds,
        "used_s": used_s,
        "stages_s": {**stages, "other": max(0.0, used_s - spent.total)},
        **planned,
    }


def duration(seconds: float) -> str:
    """``4m03s``, ``21s``, ``1h02m``."""
    s = max(0.0, seconds)
    if s >= 3600:
        return f"{int(s // 3600)}h{int(s % 3600 // 60):02d}m"
    return f"{int(s // 60)}m{int(s % 60):02d}s" if s >= 60 else f"{s:.0f}s"


def time_lines(record: dict[str, Any]) -> list[str]:
    """The lines the command prints from a :func:`time_record`, e.g.

    ``time: budget 5m00s: load+analysis 3s + probe 21s + compile 14s + training 4m03s +
    evaluation 15s + other 4s = 5m00s used (100 %)``, then how the evaluation compared
    with what was reserved for it, and where the loop stopped early if it did.
    """
    stages = record["stages_s"]
    names = dict(STAGES) | {"other": "other"}
    parts = " + ".join(f"{names[k]} {duration(v)}" for k, v in stages.items())
    used, budget = record["used_s"], record.get("budget_s")
    if budget is None:
        lines = [f"time: {parts} = {duration(used)}"]
    else:
        lines = [f"time: budget {duration(budget)}: {parts} = {duration(used)} used ({100 * used / budget:.0f} %)"]
    reserved = record.get("evaluation_reserved_s")
    if reserved is not None:
        lines.append(f"time: the evaluation took {duration(stages['evaluation'])} of the {duration(reserved)} reserved for it")
    if record.get("stopped_at") is not None:
        lines.append(f"time: the time budget was reached at step {record['stopped_at']} of {record['planned_steps']}")
    return lines
