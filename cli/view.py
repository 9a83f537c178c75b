"""``rawnerf-view RUN``: a trained scene in the browser (:mod:`rawnerf.nerf.outputs.viewer`)."""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import tyro

from ..rawio import RawnerfError

PROG = "rawnerf-view"


@dataclasses.dataclass(frozen=True)
class ViewCommand:
    """View a trained run in the browser: fly the camera or jump to any training or held-out view,
    and develop the HDR render after the fact (exposure, white balance, tone map), with depth
    and object-mask views and depth of field (a thin lens focused by a click).

    The view is rendered progressively: a coarse image at once, refined while the camera stays
    still, up to the dataset's resolution; a moved camera cancels the render in progress.
    "Save view" writes the linear EXR and the sRGB PNG of the view into --save-dir (default
    RUN/views/); the camera path recorder writes a path file that
    `rawnerf-develop RUN -o OUT --views path --path FILE` renders. The server listens on
    127.0.0.1 (this machine only) unless --host says otherwise; Ctrl-C stops it.
    """

    run_dir: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory written by rawnerf-train."""
    host: str = "127.0.0.1"
    """Interface to listen on: 127.0.0.1 is this machine only; 0.0.0.0 opens it to the network."""
    port: int = 0
    """Port to listen on (0: pick a free one)."""
    save_dir: Path | None = None
    """Folder for saved views and camera paths (default RUN/views/)."""
    path_frames: int = 60
    """Frames a saved camera path asks for (changeable in the page)."""


def run(command: ViewCommand, start: float, on_ready: Callable[[Any], None] | None = None, stop: threading.Event | None = None) -> int:
    """Serves until Ctrl-C (or until ``stop`` is set); ``on_ready(viewer)`` once the URL is printed."""
    from ..nerf.outputs.viewer import Viewer, ViewerConfig
    from ..nerf.training.rundir import load_run

    config = ViewerConfig(host=command.host, port=command.port, save_dir=command.save_dir, path_frames=command.path_frames)
    try:
        if command.path_frames < 2:
            raise RawnerfError(None, f"--path-frames {command.path_frames} must be at least 2")
        viewer = Viewer(load_run(command.run_dir), config, log=lambda m: print(m, flush=True))
        url = viewer.start()
    except RawnerfError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    stop = stop or threading.Event()
    try:
        print(f"{PROG}: {command.run_dir} (step {viewer.run.step}) at {url}", flush=True)
        print(f"{PROG}: ready {time.perf_counter() - start:.1f} s after start (renderer compiled and the first view rendered "
              f"in {viewer.warmup_s:.1f} s); Ctrl-C stops it", flush=True)  # fmt: skip
        if on_ready is not None:
            on_ready(viewer)
        # Timed waits, so Ctrl-C (SIGINT) is handled between them.
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        print(f"{PROG}: stopped", file=sys.stderr)
        return 130
    finally:
        viewer.stop()
    return 0


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    command = tyro.cli(ViewCommand, args=argv, prog=PROG)
    try:
        status = run(command, start)
    except KeyboardInterrupt:  # while the run loads, before there is a server to stop
        print(f"{PROG}: interrupted", file=sys.stderr)
        status = 130
    sys.exit(status)


if __name__ == "__main__":
    main(sys.argv[1:])
