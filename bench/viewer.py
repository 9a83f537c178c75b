"""Benchmark: how quickly ``rawnerf-view`` shows a view, and how quickly it re-develops one.

For a trained run (``RUN``, e.g. ``demo-out/run``): the viewer's renderer
(:func:`rawnerf.nerf.outputs.viewer_render.make_view_renderer`) at each progressive
level of a 16:9 canvas (1/8, 1/2 and the dataset's height), with and without an
8-sample thin lens at 1/8, and the after-the-fact develop of the cached full frame
(:func:`rawnerf.nerf.outputs.viewer.develop_frame`, what an EV, white-balance or
tone-map change costs). Medians of interleaved rounds after one warm-up (compiles
are not counted), plus the one-off start-up (load the run, compile, first render).

Output: a table, and ``bench/results/viewer.json``.

Run: ``.venv/bin/python -m bench.viewer RUN [--rounds 5]``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Annotated

import tyro

from .common import print_table, time_interleaved, write_json


@dataclasses.dataclass(frozen=True)
class ViewerBench:
    run_dir: Annotated[Path, tyro.conf.Positional]
    """A trained run directory."""
    rounds: int = 5
    aspect: float = 16 / 9


def main(config: ViewerBench) -> None:
    from rawnerf.nerf.model.lens import ThinLens
    from rawnerf.nerf.outputs.viewer import Look, Viewer, develop_frame
    from rawnerf.nerf.outputs.viewer_camera import viewer_intrinsics
    from rawnerf.nerf.training.rundir import load_run

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    viewer = Viewer(load_run(config.run_dir))
    startup = time.perf_counter() - t0
    run, pose = viewer.run, viewer.cameras[0][1]
    height = run.space.intrinsics.height
    levels = {level: viewer_intrinsics(viewer.fov, config.aspect, max(1, round(height / level))) for level in viewer.config.levels}
    lens = ThinLens(viewer.scene.focus, 0.05 * viewer.scene.focus, 8)
    full = viewer.render(run.field_params, pose, levels[1])
    coarse = max(levels)

    def pixels(level: int) -> str:
        return f"{levels[level].width}x{levels[level].height}"

    variants, sizes = {}, {}
    for level, intr in levels.items():
        name = f"render 1/{level}" if level > 1 else "render full"
        variants[name], sizes[name] = (lambda intr=intr: viewer.render(run.field_params, pose, intr)), pixels(level)
    name = f"render 1/{coarse}, thin lens x8"
    variants[name], sizes[name] = (lambda: viewer.render(run.field_params, pose, levels[coarse], lens=lens)), pixels(coarse)
    name = "develop full (EV, tone map change)"
    variants[name], sizes[name] = (lambda: develop_frame(full, viewer.scene, Look(ev=1.0, tonemap="aces"))), pixels(1)
    timings = time_interleaved(variants, rounds=config.rounds)
    rows = [[name, sizes[name], t["median_s"], t["min_s"], t["max_s"]] for name, t in timings.items()]
    rows.append(["start-up (load, compile, first full render)", f"{run.space.intrinsics.width}x{height}", startup, startup, startup])
    print_table(f"rawnerf-view on {config.run_dir} (step {run.step}); load average {load_before[0]:.1f} -> {os.getloadavg()[0]:.1f}",
                ["what", "pixels", "median s", "min s", "max s"], rows)  # fmt: skip
    write_json("viewer", {"run": str(config.run_dir), "step": run.step, "startup_s": startup, "timings": timings,
                          "load_before": load_before, "load_after": os.getloadavg()})  # fmt: skip


if __name__ == "__main__":
    main(tyro.cli(ViewerBench))
