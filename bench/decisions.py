"""Benchmark: do the scene analysis's data-driven decisions hold on captures we did not tune them on?

``rawnerf-train`` turns two optional parts on from a short static probe (:mod:`rawnerf.nerf.training.probe`):
per-image appearance gains and the transient head. Each is a test against what the
sensor's noise and the probe's own misfit produce alone (:mod:`rawnerf.nerf.training.analysis`).
This bench measures both error rates on synthetic captures of two scenes and rigs,
ingested with their true poses:

- ``room``: the day-lit room, forward-facing (the ``transients`` preset's scene and rig);
- ``tabletop``: objects on a plinth, a 360 degree orbit (the ``orbit`` preset's).

Cases (24 training frames, 512 x 384 mosaics; the frame's brightness held by scaling
the shutter with ISO, so only the noise changes):

- **null** (no effect): ISO 100, 800, 25600 and 102400 on each scene, and the demo's
  ``dark-room`` capture as it ships (ISO 12800) with its true and with SfM poses; both
  parts must stay off;
- **gains**: per-frame, per-channel exposure errors U(1 - a, 1 + a), a = 3, 5 and 10 %
  (the synthetic camera's ``miscalibration``), at ISO 800; appearance must come on;
- **transients**: a coloured square covering 1, 3 and 10 % of its frame, in 4 of
  the frames ("some") or in every frame ("every"), each frame's own, at ISO 800; the
  transient head must come on.

Each case is probed once (the probe a default ``rawnerf-train`` runs: 200 steps of the
``fast`` preset) and its :class:`rawnerf.nerf.training.probe.ProbeFit` cached under
``--work``, so the decisions can be re-scored without probing again (``--rescore``).

Run: ``.venv/bin/python -m bench.decisions`` (writes bench/results/decisions.json; about
half a minute a case on 2 cores, most of it the simulation and the probe's compile).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import tyro

from .common import print_table, write_json
from .scoring import make_dataset

from rawnerf.dataset.format import load_dataset
from rawnerf.nerf.model.appearance import decide_appearance
from rawnerf.nerf.model.transient import decide_transients
from rawnerf.nerf.training.data import space_from_manifest, starting_radiance, train_data
from rawnerf.nerf.training.presets import fit_to_images, preset
from rawnerf.nerf.training.probe import ProbeFit, probe_scene

#: The two scenes and rigs: (synthetic preset whose scene and rig are used, label).
SCENES = (("transients", "room"), ("orbit", "tabletop"))
ISOS = (100.0, 800.0, 25600.0, 102400.0)
GAINS = (0.03, 0.05, 0.10)
SHARES = (0.01, 0.03, 0.10)
VIEWS = 24


@dataclasses.dataclass(frozen=True)
class Case:
    scene: str  # a synthetic preset name (its scene and rig)
    label: str
    iso: float = 800.0
    gain: float = 0.0  # miscalibration amplitude a
    share: float = 0.0  # transient square's share of its frame
    frames: str = "none"  # which frames show one: none, some (4), every
    poses: str = "file"  # the true poses ("file") or SfM's from the raws ("sfm")

    @property
    def name(self) -> str:
        parts = [self.label, f"iso{self.iso:g}"] + (["sfm"] if self.poses == "sfm" else [])
        if self.gain:
            parts.append(f"gain{100 * self.gain:g}")
        if self.frames != "none":
            parts.append(f"tr{100 * self.share:g}-{self.frames}")
        return "_".join(parts)

    @property
    def kind(self) -> str:
        return "gains" if self.gain else "transients" if self.frames != "none" else "null"


def cases(quick: bool) -> list[Case]:
    # The demo's capture as it ships (its ISO 12800), posed both ways: SfM's pose errors are misfit too.
    out = [Case("dark-room", "dark-room", iso=12800.0, poses=p) for p in (("sfm",) if quick else ("file", "sfm"))]
    for scene, label in SCENES[:1] if quick else SCENES:
        out += [Case(scene, label, iso=iso) for iso in (ISOS[1:3] if quick else ISOS)]
        out += [Case(scene, label, gain=g) for g in (GAINS[:1] if quick else GAINS)]
        for frames in ("some", "every"):
            out += [Case(scene, label, share=s, frames=frames) for s in (SHARES[:1] if quick else SHARES)]
    return out


def probe_case(case: Case, work: Path, seed: int) -> tuple[ProbeFit, list[str], float]:
    """The case's capture, dataset and probe (cached in ``work``); its frames' names and the seconds spent."""
    root = work / case.name
    cache = root / "probe.npz"
    if cache.is_file():
        z = np.load(cache, allow_pickle=False)
        fit = ProbeFit(z["images"], z["renders"], z["saturated"], z["groups"], z["noise_var"] if "noise_var" in z else None,
                       z["world_from_cam"] if "world_from_cam" in z else _train_poses(root), int(z["steps"]))  # fmt: skip
        return fit, [str(n) for n in z["names"]], float(z["seconds"])
    t0 = time.perf_counter()
    base = {"transients": 1 / 8 * 800.0, "orbit": 1 / 2 * 800.0, "dark-room": 1 / 80 * 12800.0}[case.scene]  # the preset's shutter x ISO
    transients = {"none": 0, "some": 4, "every": VIEWS}[case.frames]
    dataset_dir, _ = make_dataset(root, VIEWS, 512, seed, case.poses, scene=case.scene, iso=case.iso,
                                  shutter_s=base / case.iso, miscalibration=case.gain, transients=transients,
                                  transient_share=case.share, jpeg=case.poses == "sfm")  # fmt: skip
    dataset = load_dataset(dataset_dir)
    idx = dataset.indices("train")
    data = train_data(dataset, idx)
    space = space_from_manifest(dataset.manifest)
    model, _ = fit_to_images(preset("fast"), space.intrinsics.width)
    radiance = starting_radiance(dataset, idx, data, lambda message: None)
    key = jax.random.fold_in(jax.random.PRNGKey(0), 7)
    fit = probe_scene(dataset, idx, data, space, model, dataset.manifest.exposure.reference_group, radiance, key, 200)
    names = [dataset.frames[i].name for i in idx]
    seconds = time.perf_counter() - t0
    arrays = {k: v for k, v in dataclasses.asdict(fit).items() if v is not None}
    np.savez_compressed(cache, **arrays, names=np.array(names), seconds=seconds)
    return fit, names, seconds


def _train_poses(root: Path) -> np.ndarray:
    """(N, 4, 4) the training cameras of a cached case's dataset (caches made before they were stored)."""
    dataset = load_dataset(next(root.glob("dataset_*")))
    return np.asarray(train_data(dataset, dataset.indices("train")).world_from_cam)[:, :4, :4]


def score(case: Case, fit: ProbeFit, names: list[str]) -> dict[str, Any]:
    from rawnerf.nerf.training.analysis import appearance_evidence, transient_evidence

    ev_app, ev_tr = appearance_evidence(fit), transient_evidence(fit)
    app = decide_appearance(ev_app.spread, ev_app.null, "auto", fit.steps)
    tr = decide_transients(ev_tr.region_px, ev_tr.frame_px, names, "auto", fit.steps)
    want_app, want_tr = case.kind == "gains", case.kind == "transients"
    return {
        "case": case.name,
        "kind": case.kind,
        "scene": case.label,
        "iso": case.iso,
        "gain": case.gain,
        "share": case.share,
        "frames": case.frames,
        "poses": case.poses,
        "appearance": app.on,
        "appearance_why": app.reason,
        "transients": tr.on,
        "transients_why": tr.reason,
        "spread": ev_app.spread,
        "null": ev_app.null,
        "region_px": ev_tr.region_px.tolist(),
        "frame_px": ev_tr.frame_px,
        "correct": app.on == want_app and tr.on == want_tr,
    }


@dataclasses.dataclass(frozen=True)
class Args:
    work: Path = Path("/tmp/rawnerf-bench-decisions")
    """Where captures, datasets and cached probes go (kept between runs)."""
    quick: bool = False
    """One scene, two ISOs, the smallest effects."""
    seed: int = 0


def main(args: Args) -> None:
    t0 = time.perf_counter()
    rows = []
    for case in cases(args.quick):
        fit, names, seconds = probe_case(case, args.work, args.seed)
        row = score(case, fit, names)
        row["seconds"] = seconds
        rows.append(row)
        print(f"{row['case']:34s} appearance {'on ' if row['appearance'] else 'off'}  transients {'on ' if row['transients'] else 'off'}"
              f"  {'ok' if row['correct'] else 'WRONG'}  | {row['appearance_why']} | {row['transients_why']}", flush=True)  # fmt: skip
    header, table = summary_rows(rows)
    print_table("decisions", header, table)
    wrong = sum(not r["correct"] for r in rows)
    print(f"{len(rows) - wrong} of {len(rows)} cases decided right\n")
    print(markdown(header, table))
    write_json("decisions", {"cases": rows, "wrong": wrong, "seconds": time.perf_counter() - t0})


def summary_rows(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """The table: per case, its effect, each decision with the number it was made on, and whether it was right."""
    header = ["scene", "ISO", "effect", "appearance (spread / null)", "transients (largest unshared region)", "right"]

    def effect(r: dict[str, Any]) -> str:
        if r["kind"] == "gains":
            return f"gains +-{100 * r['gain']:g} %"
        if r["kind"] == "transients":
            return f"square {100 * r['share']:g} %, {'4 frames' if r['frames'] == 'some' else 'every frame'}"
        return "none" + (", SfM poses" if r.get("poses") == "sfm" else "")

    table = [[r["scene"], f"{r['iso']:g}", effect(r),
              f"{'on' if r['appearance'] else 'off'} ({100 * r['spread']:.2g} % / {100 * r['null']:.2g} % = {r['spread'] / max(r['null'], 1e-6):.2g}x)",
              f"{'on' if r['transients'] else 'off'} ({max(r['region_px'])} of {r['frame_px']} px)",
              "yes" if r["correct"] else "NO"] for r in rows]  # fmt: skip
    return header, table


def markdown(header: list[str], table: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in table])


if __name__ == "__main__":
    main(tyro.cli(Args))
