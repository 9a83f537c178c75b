"""``rawnerf-view``: a trained scene in the browser, on viser, rendered progressively in HDR.

What each browser (a viser client) gets:

- the scene's training cameras as frustums (held-out ones in another colour); the user
  flies the camera, or jumps to any training or held-out view (the "Camera" dropdown,
  or a click on a frustum);
- the view rendered by :mod:`.viewer_render` in a background thread, one per client:
  a coarse image at once (``ViewerConfig.levels[0]``, 1/8 of the dataset's height by
  default), finer ones while the camera stays still, up to the dataset's resolution.
  A camera move bumps the client's generation counter, and a render of an older
  generation stops at its next chunk: viser's callbacks only record and signal;
- after-the-fact controls on the cached *linear* frame, applied without a re-render
  through the same :mod:`rawnerf.isp` develop as ``rawnerf-develop RUN``
  (:func:`develop_frame`): exposure (EV, on top of the auto-exposure measured once on
  the first training view, as :func:`rawnerf.nerf.outputs.export.export_views` does),
  white balance (as shot, or a neutral picked by a click or at the image centre),
  tone map (none, Reinhard, ACES); and the depth views (expected, median, first
  surface) and the object mask, coloured as ``rawnerf-develop`` writes them;
- "Save view": ``NAME.exr`` (linear Rec.709) and ``NAME.png`` (sRGB, the current
  settings) of the current full frame into the save folder (default ``RUN/views/``),
  written atomically by :func:`rawnerf.isp.output.write_developed`; a camera path
  recorder (keyframes, "Save path") writing :func:`rawnerf.nerf.outputs.views.write_camera_path`
  files that ``rawnerf-develop RUN --views path --path FILE`` renders;
- depth of field (:class:`rawnerf.nerf.model.lens.ThinLens`): a focus distance (typed, or
  picked by a click on the view: the cached render's depth there) and an aperture
  radius, in normalised scene units; the view is re-rendered through the lens.

The server binds 127.0.0.1 unless told otherwise and serves only viser's own client
(the files of its installed ``viser/client/build``): nothing of the run is served as a file.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...isp.colour_dng import ColourTransform, colour_transform_from_neutral
from ...isp.develop import DevelopParams, DevelopPlan, develop_display_codes, plan_develop
from ...isp.output import write_developed, write_display_image
from ...poses.cameras import Intrinsics
from ...rawio import RawnerfError
from ...dataset.format import Frame
from ..model.lens import ThinLens
from ..training.rundir import TrainedRun
from .defocus import autofocus_depth
from .export import colour_of
from .report import depth_to_colour, inverse_depth_range
from .viewer_camera import look_of, vertical_fov, viewer_intrinsics, viser_from_world, world_from_viser
from .viewer_render import make_view_renderer
from .views import view_list, write_camera_path

Tonemap = Literal["none", "reinhard", "aces"]
Show = Literal["colour", "depth", "median depth", "first surface", "object mask"]
#: Which render output each depth view shows.
DEPTH_KEYS = {"depth": "depth", "median depth": "median_depth", "first surface": "first_depth"}
TRAIN_COLOUR = (40, 110, 230)
HELD_OUT_COLOUR = (235, 120, 20)


@dataclasses.dataclass(frozen=True)
class ViewerConfig:
    """How ``rawnerf-view`` serves a run."""

    host: str = "127.0.0.1"
    """Interface to listen on (127.0.0.1: this machine only; 0.0.0.0: every interface)."""
    port: int = 0
    """Port to listen on (0: a free one)."""
    save_dir: Path | None = None
    """Where "Save view" and "Save path" write (default RUN/views/)."""
    levels: tuple[int, ...] = (8, 2, 1)
    """Progressive renders, as divisors of the dataset's image height: coarse first."""
    chunk: int = 1024
    """Pixels per compiled render chunk (a moved camera cancels the render within one)."""
    path_frames: int = 60
    """Frames a saved camera path asks for (the recorder's default)."""


@dataclasses.dataclass(frozen=True)
class Look:
    """After-the-fact settings of one client's display (no re-render).

    ``neutral``: (3,) camera RGB of a picked neutral surface, None for the as-shot white.
    """

    ev: float = 0.0
    neutral: tuple[float, float, float] | None = None
    tonemap: Tonemap = "none"
    show: Show = "colour"


@dataclasses.dataclass(frozen=True, eq=False)
class Shot:
    """A rendered frame: the renderer's (H, W, ...) outputs at ``intr`` from ``world_from_cam`` (4, 4)."""

    out: dict[str, np.ndarray]
    intr: Intrinsics
    world_from_cam: np.ndarray
    level: int
    seconds: float


@dataclasses.dataclass(frozen=True)
class SceneLook:
    """What every client's develop starts from, measured once on the first training view.

    ``plan``: the develop of that view (as-shot colour, auto-exposure); ``depth_range``:
    the inverse-depth range (1st, 99th percentile) its depth is coloured with;
    ``focus``: its median depth (the depth of field's first focus distance, scene units).
    """

    plan: DevelopPlan
    depth_range: tuple[float, float]
    frame: Frame
    focus: float = 1.0


def neutral_colour(frame: Frame, neutral: np.ndarray, source: str) -> ColourTransform:
    """The colour transform for a picked neutral (3,) camera RGB: the DNG way through the
    frame's colour tags when it has them, else the as-shot matrix with gains 1 / neutral."""
    n = np.asarray(neutral, np.float64)
    if not (np.all(np.isfinite(n)) and np.all(n > 0)):
        raise RawnerfError(source, f"picked neutral {n.round(6).tolist()} has a channel that is not positive")
    try:
        return colour_transform_from_neutral(frame.camera_metadata, n / n[1], white_balance="picked neutral", source=source)
    except RawnerfError:
        shot = colour_of(frame)
        gains = (1.0 / n) / np.min(1.0 / n)
        return ColourTransform(gains, shot.rec709_from_camera, method=shot.method, white_balance="picked neutral")


def plan_for(scene: SceneLook, look: Look, source: str) -> DevelopPlan:
    """The develop plan of ``look``: the scene's plan with its EV, white and tone map."""
    colour = scene.plan.colour if look.neutral is None else neutral_colour(scene.frame, np.asarray(look.neutral), source)
    return dataclasses.replace(scene.plan, colour=colour, exposure_gain=scene.plan.exposure_gain * 2.0**look.ev, tonemap=look.tonemap)


def develop_frame(out: dict[str, np.ndarray], scene: SceneLook, look: Look, source: str = "") -> np.ndarray:
    """(H, W, 3) uint8 sRGB of a render's outputs (``out``) as ``look.show`` asks.

    colour: ``rgb`` through :func:`rawnerf.isp.develop.develop_display_codes`; depth
    views: inverse depth in turbo (:func:`rawnerf.nerf.outputs.report.depth_to_colour`,
    the scene's range), black where no surface was found; object mask: the probability in grey.
    """
    if look.show == "colour":
        return develop_display_codes(np.ascontiguousarray(out["rgb"], np.float32), plan_for(scene, look, source), 8)
    if look.show == "object mask":
        if "mask" not in out:
            raise RawnerfError(source, "the run has no mask head (ingest with --masks to train one)")
        grey = np.clip(np.asarray(out["mask"], np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=-1)
    depth = np.asarray(out[DEPTH_KEYS[look.show]], np.float32)
    found = np.isfinite(depth) & (depth > 0)
    codes = depth_to_colour(np.where(found, depth, 1.0), *scene.depth_range)
    return np.where(found[..., None], codes, np.uint8(0))


def pixel_at(shape: tuple[int, ...], x: float, y: float) -> tuple[int, int]:
    """(row, column) of screen position (``x``, ``y``) (0..1 from the top left, as viser's
    clicks give it) in an image of ``shape`` (H, W, ...), clamped to the image."""
    h, w = shape[:2]
    return min(h - 1, max(0, int(y * h))), min(w - 1, max(0, int(x * w)))


def next_free_name(folder: Path, stem: str, suffix: str) -> str:
    """``stem_0000`` ... : the first name whose ``.suffix`` file is not in ``folder`` yet."""
    k = 0
    while (folder / f"{stem}_{k:04d}{suffix}").exists():
        k += 1
    return f"{stem}_{k:04d}"


def save_shot(folder: Path, shot: Shot, scene: SceneLook, look: Look, source: str) -> list[Path]:
    """Writes ``NAME.exr`` (linear Rec.709, the look's white and EV) and ``NAME.png``
    (sRGB, the look's develop) of a shot, and ``NAME_<view>.png`` when a depth or mask
    view is shown; atomically, NAME the next free ``view_NNNN``. Returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    name = next_free_name(folder, "view", ".exr")
    rgb = np.ascontiguousarray(shot.out["rgb"], np.float32)
    plan = plan_for(scene, look, source)
    frame = scene.frame
    paths = [folder / f"{name}.exr", folder / f"{name}.png"]
    write_developed(paths[0], rgb, plan, metadata=frame.camera_metadata, source=source)
    write_developed(paths[1], rgb, plan)
    if look.show != "colour":
        paths.append(folder / f"{name}_{look.show.replace(' ', '_')}.png")
        write_display_image(paths[-1], develop_frame(shot.out, scene, look, source))
    return paths


@dataclasses.dataclass(frozen=True)
class Request:
    """A client's camera: OpenGL world_from_cam (4, 4), vertical fov (radians), canvas aspect,
    and its lens (None: a pinhole)."""

    world_from_cam: np.ndarray
    fov: float
    aspect: float
    lens: ThinLens | None = None


class RenderWorker:
    """Renders the newest :class:`Request` of one client, level by level, in its own thread.

    ``submit`` (any thread) records a request and bumps the generation; the thread
    renders each level of the newest generation and hands every finished
    :class:`Shot` to ``on_shot``; a render whose generation is stale stops at its next
    chunk. ``render(params?, pose, intr, keep_going)`` is :func:`.viewer_render.make_view_renderer`'s.
    """

    def __init__(self, render: Callable[..., Any], field_params: Any, height: int, levels: tuple[int, ...], on_shot: Callable[[Shot, int], None]):
        self._render = render
        self._params = field_params
        self._height = height
        self._levels = levels
        self._on_shot = on_shot
        self._cond = threading.Condition()
        self._generation = 0
        self._request: Request | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._loop, name="rawnerf-view-render", daemon=True)
        self._thread.start()

    @property
    def generation(self) -> int:
        return self._generation

    def submit(self, request: Request) -> int:
        with self._cond:
            self._generation += 1
            self._request = request
            self._cond.notify_all()
            return self._generation

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        self._thread.join(timeout=30)

    def _current(self, generation: int) -> bool:
        return self._generation == generation and not self._stopped

    def _loop(self) -> None:
        done = 0
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopped or self._generation != done)
                if self._stopped:
                    return
                generation, request = self._generation, self._request
            done = generation
            assert request is not None
            for level in self._levels:
                intr = viewer_intrinsics(request.fov, request.aspect, max(1, round(self._height / level)))
                t0 = time.perf_counter()
                out = self._render(self._params, request.world_from_cam, intr, lambda: self._current(generation), request.lens)
                if out is None or not self._current(generation):
                    break  # cancelled, or the camera moved as its last chunk ran: not this view's image
                self._on_shot(Shot(out, intr, request.world_from_cam, level, time.perf_counter() - t0), generation)


def measure_scene(run: TrainedRun, render: Callable[..., Any], pose: np.ndarray, frame: Frame) -> SceneLook:
    """The :class:`SceneLook` of a full render of ``pose`` at the dataset's camera (compiles the renderer too)."""
    out = render(run.field_params, pose, run.space.intrinsics)
    rgb = np.ascontiguousarray(out["rgb"], np.float32)
    plan = plan_develop(rgb, frame.camera_metadata, DevelopParams(white_balance="as-shot"), colour=colour_of(frame), source=str(run.run_dir))
    try:
        focus = autofocus_depth(np.asarray(out["depth"]))  # where rawnerf-develop --aperture focuses
    except ValueError:
        focus = 1.0
    return SceneLook(plan, inverse_depth_range(np.asarray(out["depth"])), frame, focus)


class Viewer:
    """A running ``rawnerf-view`` server for one trained run (:meth:`start`, :meth:`stop`).

    ``cameras``: (label, world_from_cam (4, 4) OpenGL, held_out) of every view the
    dropdown offers, training views first. ``sessions``: one :class:`ClientSession` per
    connected browser, by viser client id.
    """

    def __init__(self, run: TrainedRun, config: ViewerConfig = ViewerConfig(), log: Callable[[str], None] = print):
        self.run = run
        self.config = config
        self.log = log
        self.save_dir = config.save_dir if config.save_dir is not None else run.run_dir / "views"
        self.source = str(run.run_dir)
        self.render = make_view_renderer(run.model, run.space, config.chunk)
        intr = run.space.intrinsics
        self.fov = vertical_fov(intr)
        self.aspect = intr.width / intr.height
        self.cameras: list[tuple[str, np.ndarray, bool]] = []
        for name, pose, _ in view_list(run, "train"):
            self.cameras.append((f"train: {name}", np.asarray(pose, np.float64), False))
        if run.dataset.indices("test"):  # a dataset may hold no held-out views
            for name, pose, _ in view_list(run, "test"):
                self.cameras.append((f"held-out: {name}", np.asarray(pose, np.float64), True))
        first_train = run.dataset.frames[run.dataset.indices("train")[0]]
        t0 = time.perf_counter()
        self.scene = measure_scene(run, self.render, self.cameras[0][1], first_train)
        self.warmup_s = time.perf_counter() - t0
        centres = np.stack([c[1][:3, 3] for c in self.cameras])
        spread = float(np.median(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))
        focus = self.scene.focus
        # Frustums about a quarter of the cameras' spacing, within 1 to 5 % of the scene's depth.
        self.frustum_scale = min(0.05 * focus, max(0.25 * spread, 0.01 * focus))
        # viser orbits around a point this far ahead: the scene's median depth.
        self.look_distance = focus
        self.sessions: dict[int, ClientSession] = {}
        self._lock = threading.Lock()
        self.server: Any = None

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.server.get_port()}/"

    def start(self) -> str:
        """Starts the server (not blocking); returns its URL."""
        import viser

        server = viser.ViserServer(host=self.config.host, port=self.config.port, label="rawnerf-view", verbose=False)
        self.server = server
        mean_up = np.mean([c[1][:3, 1] for c in self.cameras if not c[2]], axis=0)
        server.scene.set_up_direction(tuple(mean_up / np.linalg.norm(mean_up)))
        position, look_at, up = look_of(self.cameras[0][1], self.look_distance)
        server.initial_camera.position = tuple(position)
        server.initial_camera.look_at = tuple(look_at)
        server.initial_camera.up = tuple(up)
        server.initial_camera.fov = self.fov
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)
        return self.url

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.worker.stop()
        if self.server is not None:
            self.server.stop()

    def _connect(self, client: Any) -> None:
        session = ClientSession(self, client)
        with self._lock:
            self.sessions[client.client_id] = session
        session.start()

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.worker.stop()


class ClientSession:
    """One browser: its GUI, its render worker, its cached frame and its settings."""

    def __init__(self, viewer: Viewer, client: Any):
        self.viewer = viewer
        self.client = client
        self.look = Look()
        self.shot: Shot | None = None
        self.keyframes: list[np.ndarray] = []
        self.first_image_s: float | None = None
        self.connected = time.perf_counter()
        self._show_lock = threading.Lock()
        self.worker = RenderWorker(viewer.render, viewer.run.field_params, viewer.run.space.intrinsics.height, viewer.config.levels, self._on_shot)

    # -- GUI ---------------------------------------------------------------------------------

    def start(self) -> None:
        gui, v = self.client.gui, self.viewer
        self.status = gui.add_markdown("starting")
        self.camera_menu = gui.add_dropdown("Camera", [c[0] for c in v.cameras], initial_value=v.cameras[0][0])
        self.camera_menu.on_update(lambda _: self.jump([c[0] for c in v.cameras].index(self.camera_menu.value)))
        self.ev = gui.add_slider("Exposure (EV)", min=-8.0, max=8.0, step=0.1, initial_value=0.0)
        self.ev.on_update(lambda _: self.set_look(ev=float(self.ev.value)))
        self.white = gui.add_dropdown("White balance", ["as shot", "picked neutral"], initial_value="as shot")
        self.white.on_update(lambda _: self.set_look(neutral=None) if self.white.value == "as shot" else None)
        gui.add_button("Pick neutral at centre").on_click(lambda _: self.pick_neutral(0.5, 0.5))
        gui.add_button("Pick neutral by clicking").on_click(lambda _: self._arm_click(self.pick_neutral, "click the neutral surface in the view"))
        self.tonemap = gui.add_dropdown("Tone map", ["none", "reinhard", "aces"], initial_value="none")
        self.tonemap.on_update(lambda _: self.set_look(tonemap=self.tonemap.value))
        shows = ["colour", "depth", "median depth", "first surface"] + (["object mask"] if v.run.model.mask is not None else [])
        self.show = gui.add_dropdown("Show", shows, initial_value="colour")
        self.show.on_update(lambda _: self.set_look(show=self.show.value))
        self.frustums = []
        for k, (label, pose, held_out) in enumerate(v.cameras):
            wxyz, position = viser_from_world(pose)
            frustum = self.client.scene.add_camera_frustum(
                f"/cameras/{k:03d}", fov=v.fov, aspect=v.aspect, scale=v.frustum_scale, thickness=1.5, thickness_units="screen",
                color=HELD_OUT_COLOUR if held_out else TRAIN_COLOUR, wxyz=wxyz, position=position,
            )  # fmt: skip
            frustum.on_click(lambda _, k=k: self.jump(k))
            self.frustums.append(frustum)
        show_cameras = gui.add_checkbox("Show cameras", initial_value=True)
        show_cameras.on_update(lambda _: [setattr(f, "visible", show_cameras.value) for f in self.frustums])
        gui.add_button("Save view").on_click(lambda _: self.save())
        with gui.add_folder("Camera path"):
            self.frames = gui.add_number("Frames", initial_value=v.config.path_frames, min=2, step=1)
            gui.add_button("Add keyframe").on_click(lambda _: self.add_keyframe())
            gui.add_button("Save path").on_click(lambda _: self.save_path())
            gui.add_button("Clear keyframes").on_click(lambda _: self.keyframes.clear())
        with gui.add_folder("Depth of field", expand_by_default=False):
            self.dof = gui.add_checkbox("Thin lens", initial_value=False)
            self.focus = gui.add_number("Focus distance", initial_value=round(v.scene.focus, 4), min=1e-4, step=1e-3)
            self.aperture = gui.add_slider("Aperture radius", min=0.0, max=round(0.2 * v.scene.focus, 4),
                                           step=round(0.2 * v.scene.focus / 100, 6), initial_value=round(0.02 * v.scene.focus, 5))  # fmt: skip
            self.lens_samples = gui.add_number("Lens samples", initial_value=8, min=1, max=64, step=1)
            gui.add_button("Focus by clicking").on_click(lambda _: self._arm_click(self.focus_at, "click the surface to focus on"))
            for handle in (self.dof, self.focus, self.aperture, self.lens_samples):
                handle.on_update(lambda _: self.lens_changed())
        self.message = gui.add_markdown("")
        self.client.camera.on_update(lambda camera: self.camera_moved(camera))
        # viser connects a client after its first camera message: render that camera now.
        self.worker.submit(self.request())

    def _say(self, text: str) -> None:
        self.message.content = text

    # -- camera --------------------------------------------------------------------------------

    def lens(self) -> ThinLens | None:
        """The GUI's thin lens, None when it is off or its numbers are not a lens."""
        if not self.dof.value:
            return None
        try:
            return ThinLens(float(self.focus.value), float(self.aperture.value), max(1, int(self.lens_samples.value)))
        except (TypeError, ValueError) as exc:
            self._say(f"no lens: {exc}")
            return None

    def request(self) -> Request:
        camera = self.client.camera
        aspect = camera.aspect if camera.image_height > 0 else self.viewer.aspect
        return Request(world_from_viser(camera.wxyz, camera.position), float(camera.fov), float(aspect), self.lens())

    def camera_moved(self, camera: Any) -> None:
        self.worker.submit(self.request())

    def lens_changed(self) -> None:
        if self.dof.value:
            # The first render with a sample count compiles its renderer (seconds on a CPU).
            self.status.content = "rendering through the thin lens"
        self.camera_moved(None)

    def jump(self, k: int) -> None:
        """Puts this client's camera at ``viewer.cameras[k]`` (its vertical field of view too)."""
        _, pose, _ = self.viewer.cameras[k]
        position, look_at, up = look_of(pose, self.viewer.look_distance)
        camera = self.client.camera
        with self.client.atomic():
            camera.fov = self.viewer.fov
            camera.position = position
            camera.look_at = look_at
            camera.up_direction = up

    # -- display -------------------------------------------------------------------------------

    def _on_shot(self, shot: Shot, generation: int) -> None:
        self.shot = shot
        if self.first_image_s is None:
            self.first_image_s = time.perf_counter() - self.connected
            self.viewer.log(f"rawnerf-view: first image for a browser {self.first_image_s:.2f} s after it connected "
                            f"({shot.intr.width}x{shot.intr.height}, rendered in {shot.seconds:.2f} s)")  # fmt: skip
        level = "full" if shot.level == 1 else f"1/{shot.level}"
        self.status.content = f"{level} resolution, {shot.intr.width}x{shot.intr.height}, {shot.seconds:.2f} s"
        self.redisplay()

    def redisplay(self) -> None:
        shot = self.shot
        if shot is None:
            return
        with self._show_lock:
            try:
                image = develop_frame(shot.out, self.viewer.scene, self.look, self.viewer.source)
            except RawnerfError as exc:
                self._say(str(exc))
                return
            self.client.scene.set_background_image(image, format="png")

    def set_look(self, **changes: Any) -> None:
        self.look = dataclasses.replace(self.look, **changes)
        self.redisplay()

    def pick_neutral(self, x: float, y: float) -> None:
        """Makes the surface at screen position (``x``, ``y``) (0..1, from the top left) the
        white: the mean camera RGB of the 3x3 pixels there in the cached frame."""
        shot = self.shot
        if shot is None:
            return
        rgb = shot.out["rgb"]
        r, c = pixel_at(rgb.shape, x, y)
        patch = rgb[max(0, r - 1) : r + 2, max(0, c - 1) : c + 2].reshape(-1, 3).astype(np.float64)
        neutral = patch.mean(axis=0)
        try:
            neutral_colour(self.viewer.scene.frame, neutral, self.viewer.source)
        except RawnerfError as exc:
            self._say(f"not a usable neutral: {exc}")
            return
        self.white.value = "picked neutral"
        self.set_look(neutral=tuple(float(x) for x in neutral))
        self._say(f"white: neutral camera RGB {np.round(neutral / neutral[1], 3).tolist()}")

    def focus_at(self, x: float, y: float) -> None:
        """Focuses the lens on the surface at screen position (``x``, ``y``) (0..1, from the
        top left): the cached render's (pinhole) depth there, and turns the lens on."""
        shot = self.shot
        if shot is None:
            return
        depth = shot.out["depth"]
        z = float(depth[pixel_at(depth.shape, x, y)])
        if not (math.isfinite(z) and z > 0):
            self._say("no surface there to focus on")
            return
        with self.client.atomic():
            self.focus.value = round(z, 5)
            self.dof.value = True
        self._say(f"focus at depth {z:.4g} (scene units)")
        self.lens_changed()

    def _arm_click(self, then: Callable[[float, float], None], prompt: str) -> None:
        """The next click on the view calls ``then(x, y)`` (screen position 0..1); viser's
        click mode is on only until then, so orbiting works as usual otherwise."""
        self._say(prompt)

        def clicked(event: Any) -> None:
            self.client.scene.remove_click_callback()
            then(*event.screen_pos)

        # viser adds click callbacks; an armed pick replaces any other still waiting.
        self.client.scene.remove_click_callback()
        self.client.scene.on_click()(clicked)

    # -- saving --------------------------------------------------------------------------------

    def save(self) -> list[Path]:
        shot = self.shot
        if shot is None:
            return []
        try:
            paths = save_shot(self.viewer.save_dir, shot, self.viewer.scene, self.look, self.viewer.source)
        except RawnerfError as exc:
            self._say(str(exc))
            return []
        except OSError as exc:
            self._say(str(RawnerfError(self.viewer.save_dir, f"cannot write the view: {exc.strerror or exc}")))
            return []
        self._say("saved " + ", ".join(p.name for p in paths) + f" in {self.viewer.save_dir}")
        self.viewer.log(f"rawnerf-view: saved {', '.join(str(p) for p in paths)}")
        return paths

    def add_keyframe(self) -> None:
        self.keyframes.append(self.request().world_from_cam)
        self._say(f"{len(self.keyframes)} keyframe(s)")

    def save_path(self) -> Path | None:
        if not self.keyframes:
            self._say("no keyframes: add some first")
            return None
        folder = self.viewer.save_dir
        fov = math.degrees(self.request().fov)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / (next_free_name(folder, "path", ".json") + ".json")
            write_camera_path(path, np.stack(self.keyframes), frames=max(2, int(self.frames.value)), fov_deg=fov)
        except RawnerfError as exc:
            self._say(str(exc))
            return None
        except OSError as exc:
            self._say(str(RawnerfError(folder, f"cannot write the camera path: {exc.strerror or exc}")))
            return None
        self._say(f"saved {path.name} ({len(self.keyframes)} keyframes): rawnerf-develop RUN -o OUT --views path --path {path}")
        self.viewer.log(f"rawnerf-view: saved camera path {path}")
        return path
