"""Choosing a preset for a time budget from measurements: ``rawnerf-train --preset auto --minutes M``.

The speed-accuracy trade of the presets is measured by ``bench/tradeoff.py`` on
the synthetic ``dark-room`` capture and shipped as ``preset_table.json`` beside
this module. For each preset the table holds the held-out PSNR (against the clean
truth) reached after given *seconds of training steps* on the machine that made it
(the reference machine), that preset's measured rays/s there, so a faster or
slower machine can shift the time axis by its throughput ratio (``speed``), and
its ``overhead_s``: the seconds the real ``rawnerf-train --minutes`` command spends
on that capture besides training (load+analysis, probe, compile+timing,
evaluation, other), measured with the command itself (``bench/tradeoff.py``,
``--overheads-only`` to measure them alone).

The clock is the command's: ``--minutes M`` bounds the whole command
(:mod:`.budget`), so a preset gets ``M * 60 - overhead`` seconds of training, and
its PSNR is read there. A preset that compiles and renders longer (quality) thus
pays for it in a short budget. The overheads were measured at one budget (see the
table's ``clock`` field); the probe's part shrinks for shorter budgets (a tenth of
the budget, none under 100 s), which this leaves out: short budgets are judged a
little pessimistically, the same for every preset.

:func:`choose_preset` interpolates each preset's PSNR at its training seconds
(linearly in log time between measured points: PSNR grows about linearly in log
time; the last point holds beyond the longest measured run, a conservative
plateau) and picks the best, preferring the faster preset when two are within
``tolerance_db``. A budget shorter than every preset's first point (overheads
included) gets the fastest preset (most rays/s), since nothing is measured that
early and it trains the most steps.

Table format (JSON, ``version`` 1)::

    {"format": "rawnerf-preset-table", "version": 1, "metric": "raw_psnr",
     "scene": "...", "clock": "...", "made_by": "...", "machine": {...},
     "presets": {"fast": {"rays_per_s": 19500.0,
                          "overhead_s": {"load": 2.0, "probe": 20.0, "compile": 15.0, "evaluation": 12.0, "other": 5.0},
                          "points": [{"seconds": 60.0, "raw_psnr": 36.1, "rays": ..., ...}, ...]}, ...}}

A point's ``seconds`` are seconds of training steps; ``overhead_s`` (optional: none
means 0, a table of training time alone) is summed. ``rays`` (rays trained on by
then) and the other fields of a point are for people; the choice reads
``seconds``, ``overhead_s``, the metric and ``rays_per_s``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from ...rawio import RawnerfError

TABLE_FORMAT = "rawnerf-preset-table"
TABLE_VERSION = 1
TABLE_NAME = "preset_table.json"
#: Presets within this many dB of the best count as equal; the faster one wins.
TOLERANCE_DB = 0.1


@dataclasses.dataclass(frozen=True)
class PresetCurve:
    """One preset's measurements: PSNR (dB) after ``seconds`` of training steps, ascending;
    ``overhead_s``: the command's seconds besides training on that capture."""

    name: str
    rays_per_s: float
    seconds: tuple[float, ...]
    psnr: tuple[float, ...]
    overhead_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class PresetTable:
    """The measured trade of every preset on the reference machine."""

    metric: str
    scene: str
    curves: tuple[PresetCurve, ...]
    source: str = ""  # where the table was read from (for messages)


def table_from_json(record: Mapping[str, Any], source: str | os.PathLike[str] | None = None) -> PresetTable:
    """Validates a parsed table (see the module docstring); :class:`RawnerfError` naming ``source`` if it is bad."""

    def bad(reason: str) -> RawnerfError:
        return RawnerfError(source, f"not a usable preset table: {reason}")

    if record.get("format") != TABLE_FORMAT or record.get("version") != TABLE_VERSION:
        raise bad(f"format/version {record.get('format')!r}/{record.get('version')!r}, expected {TABLE_FORMAT!r}/{TABLE_VERSION}")
    metric = record.get("metric")
    presets = record.get("presets")
    if not isinstance(metric, str) or not isinstance(presets, Mapping) or not presets:
        raise bad("it needs a 'metric' name and a non-empty 'presets' object")
    curves = []
    for name, entry in presets.items():
        try:
            rays = float(entry["rays_per_s"])
            points = sorted((float(p["seconds"]), float(p[metric])) for p in entry["points"])
            overhead = sum(float(v) for v in entry.get("overhead_s", {}).values())
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise bad(f"preset {name!r} lacks rays_per_s or points with 'seconds' and {metric!r}, "
                      f"or has an overhead_s that is not an object of seconds ({exc})") from None  # fmt: skip
        if not points or not all(math.isfinite(s) and s > 0 and math.isfinite(v) for s, v in points) or not rays > 0:
            raise bad(f"preset {name!r} needs positive rays/s and at least one point of positive seconds and finite PSNR")
        if not (math.isfinite(overhead) and overhead >= 0):
            raise bad(f"preset {name!r} has overheads that do not sum to a non-negative number of seconds")
        curves.append(PresetCurve(str(name), rays, tuple(s for s, _ in points), tuple(v for _, v in points), overhead))
    return PresetTable(metric=metric, scene=str(record.get("scene", "")), curves=tuple(curves), source=str(source or ""))


def load_preset_table(path: str | os.PathLike[str] | None = None) -> PresetTable:
    """Reads a table: ``path``, or the one shipped with the package (``preset_table.json``)."""
    where = Path(path) if path is not None else resources.files(__package__) / TABLE_NAME
    source = str(where)
    try:
        text = where.read_text()
    except OSError as exc:
        raise RawnerfError(source, f"cannot read the preset table: {exc.strerror or exc}") from None
    try:
        record = json.loads(text)
    except ValueError as exc:
        raise RawnerfError(source, f"not a usable preset table: invalid JSON ({exc})") from None
    if not isinstance(record, Mapping):
        raise RawnerfError(source, "not a usable preset table: the top level is not an object")
    return table_from_json(record, source)


def psnr_at(curve: PresetCurve, seconds: float) -> float | None:
    """The curve's PSNR after ``seconds``: None before its first point, its last value beyond its last one."""
    s, v = curve.seconds, curve.psnr
    if seconds < s[0]:
        return None
    if seconds >= s[-1]:
        return v[-1]
    for k in range(1, len(s)):
        if seconds <= s[k]:
            f = (math.log(seconds) - math.log(s[k - 1])) / max(math.log(s[k]) - math.log(s[k - 1]), 1e-12)
            return v[k - 1] + f * (v[k] - v[k - 1])
    return v[-1]


def speed_ratio(table: PresetTable, name: str, rays_per_s: float) -> float:
    """This machine's throughput over the reference machine's, from one preset's rays/s measured here."""
    for c in table.curves:
        if c.name == name:
            return rays_per_s / c.rays_per_s
    raise RawnerfError(table.source or None, f"the preset table has no preset {name!r}")


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.3g} min"


def choose_preset(
    minutes: float,
    table: PresetTable | Mapping[str, Any],
    *,
    speed: float = 1.0,
    names: Sequence[str] | None = None,
    tolerance_db: float = TOLERANCE_DB,
) -> tuple[str, str]:
    """The preset these measurements say is best for a ``minutes`` command, and why.

    Args:
        minutes: the budget of the whole command (``--minutes``), minutes; each preset
            trains for what its overheads leave of it.
        table: a :class:`PresetTable` or its parsed JSON.
        speed: this machine's throughput over the reference machine's (see
            :func:`speed_ratio`); a budget here is ``speed`` times as long there.
        names: presets that may be chosen (e.g. those that exist now); default all
            of the table's.
        tolerance_db: PSNRs this close count as equal; the faster preset wins.

    Returns:
        (preset name, a one-line reason citing the measurements).

    Raises:
        RawnerfError: a budget that is not a positive number of minutes, a bad
            table, or no preset of ``names`` in it.
    """
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise RawnerfError(None, f"--minutes must be a positive number of minutes for --preset auto, not {minutes!r}")
    if not (math.isfinite(speed) and speed > 0):
        raise RawnerfError(None, f"the speed ratio must be positive, not {speed!r}")
    t = table if isinstance(table, PresetTable) else table_from_json(table)
    allowed = [c for c in t.curves if names is None or c.name in names]
    if not allowed:
        raise RawnerfError(t.source or None, f"the preset table measures none of the presets {', '.join(names or [])}")
    # Fastest first: the tie-break and the choice before any measurement.
    allowed.sort(key=lambda c: -c.rays_per_s)
    seconds = minutes * 60.0 * speed
    where = f"in {_duration(seconds)} on the reference machine" if speed == 1.0 else (
        f"in {_duration(minutes * 60.0)} here ({_duration(seconds)} on the reference machine, {speed:.2g}x its speed)")
    label = t.metric.replace("_psnr", " PSNR").replace("srgb", "sRGB")
    scene = f" ({t.scene})" if t.scene else ""
    values = {c.name: psnr_at(c, seconds - c.overhead_s) for c in allowed}
    known = {n: v for n, v in values.items() if v is not None}
    if not known:
        # Nothing is known that early: the fastest preset, which gets the most steps in.
        first = allowed[0]
        after = _duration(first.seconds[0]) + (f" of training, {_duration(first.seconds[0] + first.overhead_s)} in all"
                                               if first.overhead_s else "")  # fmt: skip
        return first.name, (
            f"{first.name}: {_duration(seconds)} on the reference machine is shorter than any measured run "
            f"(the earliest: {first.name} reached {first.psnr[0]:.1f} dB {label} after {after}){scene}"
        )
    best_value = max(known.values())
    name = next(n for n in known if known[n] >= best_value - tolerance_db)
    others = []
    for c in allowed:
        if c.name == name:
            continue
        v = values[c.name]
        others.append(f"{c.name} {v:.1f} dB" if v is not None else
                      f"{c.name} not measured that early (first after {_duration(c.seconds[0] + c.overhead_s)})")  # fmt: skip
    chosen = next(c for c in allowed if c.name == name)
    longest = max(c.seconds[-1] + c.overhead_s for c in allowed)
    beyond = f"; beyond the longest measured run ({_duration(longest)}), each preset's last value is assumed to hold" if seconds > longest else ""
    versus = f" vs {', '.join(others)}" if others else ""
    split = (f" ({_duration(seconds - chosen.overhead_s)} of training after {_duration(chosen.overhead_s)} of loading, probe, "
             "compilation and evaluation)" if chosen.overhead_s else "")  # fmt: skip
    return name, f"{name} reaches {known[name]:.1f} dB {label} {where}{split}{versus}{scene}{beyond}"
