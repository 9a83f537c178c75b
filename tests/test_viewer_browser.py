"""rawnerf-view on a tiny trained run: renders against the run's own, the server's files, and a
real headless Chromium driving the page (Debian's chromium + chromium-driver, with selenium).

The browser test saves its screenshots under $RAWNERF_TEST_ARTEFACTS (default: pytest's tmp
folder); docs/viewer.png is one: RAWNERF_TEST_ARTEFACTS=shots pytest tests/test_viewer_browser.py
"""

from __future__ import annotations

import http.client
import importlib.util
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from rawnerf.cli.view import ViewCommand, run as view_run
from rawnerf.nerf.outputs.viewer import Look, Viewer, develop_frame, plan_for
from rawnerf.nerf.outputs.viewer_camera import viewer_intrinsics, world_from_viser, viser_from_world
from rawnerf.nerf.outputs.views import read_camera_path, renderer_for, write_camera_path
from rawnerf.rawio import read_exr

from conftest import TrainedRun

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
SECRET = "rawnerf-viewer-test-secret-3f9a"


@pytest.fixture(scope="module")
def served(tiny_run: TrainedRun, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Viewer]:
    """``rawnerf-view`` (the command's own ``run``, in a thread) on the session's 300-step run
    of a 12-view dark room (96x72 binned), with a secret file beside the run directory."""
    assert tiny_run.code == 0
    root = tmp_path_factory.mktemp("viewer")
    (tiny_run.run_dir.parent / "secret.txt").write_text(SECRET)
    box: dict[str, Viewer] = {}
    stop = threading.Event()
    thread = threading.Thread(
        target=view_run, args=(ViewCommand(tiny_run.run_dir, save_dir=root / "saved"), time.perf_counter(), lambda v: box.setdefault("v", v), stop),
        daemon=True,
    )  # fmt: skip
    thread.start()
    deadline = time.monotonic() + 300
    while "v" not in box:
        assert thread.is_alive() and time.monotonic() < deadline, "rawnerf-view did not start"
        time.sleep(0.1)
    yield box["v"]
    stop.set()
    thread.join(timeout=60)


def test_viewer_renders_a_training_camera_as_the_run_does(served: Viewer) -> None:
    """The viewer's renderer at a training camera, converted to viser's camera and back, is the
    run's own render of it (same rays, same outputs)."""
    run = served.run
    label, pose, held_out = served.cameras[1]
    wxyz, position = viser_from_world(pose)
    ours = served.render(run.field_params, world_from_viser(wxyz, position), run.space.intrinsics)
    theirs = renderer_for(run)(run.field_params, pose)
    np.testing.assert_allclose(ours["rgb"], theirs["rgb"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ours["depth"], theirs["depth"], rtol=1e-4, atol=1e-5)
    # A coarse level is the dataset's camera on a 4x coarser grid (Intrinsics.scaled), and sees
    # the same scene (its pixels point-sample it: detail aliases, the brightness holds).
    intr = run.space.intrinsics
    coarse_intr = viewer_intrinsics(served.fov, served.aspect, intr.height // 4)
    expected = intr.scaled(0.25, 0.25, intr.width // 4, intr.height // 4)
    for name in ("fx", "fy", "cx", "cy", "width", "height"):
        assert getattr(coarse_intr, name) == pytest.approx(getattr(expected, name)), name
    coarse = served.render(run.field_params, pose, coarse_intr)
    assert coarse["rgb"].shape == (expected.height, expected.width, 3)
    assert 0.5 < coarse["rgb"].mean() / theirs["rgb"].mean() < 2.0


def test_viewer_lens_renders_as_the_run_lens_renderer(served: Viewer) -> None:
    """Depth of field: the viewer's lens render of a training camera is make_image_renderer(lens=...)'s."""
    from rawnerf.nerf.model.images import make_image_renderer
    from rawnerf.nerf.model.lens import ThinLens

    run = served.run
    pose = served.cameras[0][1]
    lens = ThinLens(served.scene.focus, 0.1 * served.scene.focus, samples=2)
    ours = served.render(run.field_params, pose, run.space.intrinsics, lens=lens)
    theirs = make_image_renderer(run.model, run.space, lens=lens)(run.field_params, pose)
    np.testing.assert_allclose(ours["rgb"], theirs["rgb"], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(ours["depth"], theirs["depth"], rtol=1e-4, atol=1e-5)
    pinhole = served.render(run.field_params, pose, run.space.intrinsics)
    assert np.abs(ours["rgb"] - pinhole["rgb"]).mean() > 1e-4 * pinhole["rgb"].mean()


def test_develop_renders_a_camera_path_file(served: Viewer, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``rawnerf-develop RUN --views path --path FILE``: the file's keyframes, interpolated to its frames."""
    from rawnerf.cli.develop import main as develop_main

    keys = np.stack([served.cameras[0][1], served.cameras[-1][1]])
    path = tmp_path / "path.json"
    write_camera_path(path, keys, frames=3)
    with pytest.raises(SystemExit) as info:
        develop_main([str(served.run.run_dir), "-o", str(tmp_path / "out"), "--views", "path", "--path", str(path)])
    assert info.value.code == 0
    names = sorted(p.name for p in (tmp_path / "out").glob("path_*.exr") if "depth" not in p.name)
    assert names == ["path_0000.exr", "path_0001.exr", "path_0002.exr"]
    last, _ = read_exr(tmp_path / "out" / "path_0002.exr")
    assert last.shape == (served.run.space.intrinsics.height, served.run.space.intrinsics.width, 3)
    # A bad path file is one line naming it; --path without --views path is refused.
    path.write_text("{}")
    with pytest.raises(SystemExit) as info:
        develop_main([str(served.run.run_dir), "-o", str(tmp_path / "bad"), "--views", "path", "--path", str(path)])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "version" in err[0]
    with pytest.raises(SystemExit) as info:
        develop_main([str(served.run.run_dir), "-o", str(tmp_path / "bad"), "--path", str(path)])
    assert info.value.code == 1 and "needs --views path" in capsys.readouterr().err


def test_view_command_prints_its_url_and_stops_on_ctrl_c(served: Viewer) -> None:
    """``rawnerf-view RUN`` as a process: the URL it prints answers; SIGINT stops it (exit 130)."""
    import re
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "rawnerf.cli.view", str(served.run.run_dir), "--save-dir", str(served.save_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        lines = []
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if "ready" in line:
                break
        url = re.search(r"at (http://127\.0\.0\.1:(\d+)/)", "".join(lines))
        assert url, lines
        status, page = _get(int(url.group(2)), "/")
        assert status == 200 and b"<html" in page.lower()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 130
        assert "rawnerf-view: stopped" in proc.stderr.read()  # type: ignore[union-attr]
    finally:
        if proc.poll() is None:
            proc.kill()


def _get(port: int, target: str) -> tuple[int, bytes]:
    """A raw HTTP GET of ``target`` exactly as written (no client-side normalisation)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", target, skip_host=True, skip_accept_encoding=True)
        conn.putheader("Host", f"127.0.0.1:{port}")
        conn.endheaders()
        response = conn.getresponse()
        return response.status, response.read()
    finally:
        conn.close()


def test_server_binds_loopback_and_serves_no_file_outside(served: Viewer) -> None:
    assert served.server.get_host() == "127.0.0.1"
    port = served.server.get_port()
    status, page = _get(port, "/")
    assert status == 200 and b"<html" in page.lower()
    run_dir = served.run.run_dir
    targets = [
        "/../secret.txt", "/../../secret.txt", "/%2e%2e/secret.txt", "/%2E%2E/%2e%2e/secret.txt", "/..%2fsecret.txt",
        "/%2e%2e%2f%2e%2e%2fsecret.txt", "/..\\secret.txt", "/%2e%2e%5csecret.txt",
        "/../../../../../../etc/passwd", "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd", "//etc/passwd",
        "/config.json", "/run/config.json", f"/{run_dir}/config.json", f"/%2e%2e/{run_dir.name}/config.json", str(run_dir.parent / "secret.txt"),
    ]  # fmt: skip
    passwd = Path("/etc/passwd").read_bytes()[:40] if Path("/etc/passwd").exists() else b"root:x:"
    config = (run_dir / "config.json").read_bytes()[:60]
    for target in targets:
        status, body = _get(port, target)
        assert status != 200, target
        assert SECRET.encode() not in body and passwd not in body and config not in body, target


def _browser(user_dir: Path):  # noqa: ANN202
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    flags = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader", "--window-size=1200,720")  # fmt: skip
    for flag in flags:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={user_dir}")
    options.binary_location = CHROMIUM
    return webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))


def _wait(condition: Callable[[], object], what: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _screenshot(driver, path: Path) -> np.ndarray:  # noqa: ANN001
    from PIL import Image

    driver.save_screenshot(str(path))
    return np.asarray(Image.open(path).convert("RGB")).astype(np.float64)


def _expected_on_screen(image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(H, W, 3) uint8 image stretched over the (H', W') canvas as the page shows its background."""
    from PIL import Image

    return np.asarray(Image.fromarray(image).resize((shape[1], shape[0]), Image.BILINEAR)).astype(np.float64)


def _view_area(a: np.ndarray) -> np.ndarray:
    """The canvas left of viser's control panel, below its notice (the panel sits top right)."""
    h, w = a.shape[:2]
    return a[h // 3 : h - 20, 60 : w // 2]


@pytest.mark.skipif(not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
                    reason="chromium-driver not installed: apt-get install chromium chromium-driver")  # fmt: skip
@pytest.mark.skipif(importlib.util.find_spec("selenium") is None, reason="selenium not installed: pip install -e '.[test]'")
def test_browser_shows_develops_jumps_and_saves(served: Viewer, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    artefacts = Path(os.environ.get("RAWNERF_TEST_ARTEFACTS", tmp_path))
    artefacts.mkdir(parents=True, exist_ok=True)
    user_dir = Path(tempfile.mkdtemp(prefix="rawnerf-chromium-"))
    driver = _browser(user_dir)
    try:
        driver.get(served.url)
        _wait(lambda: served.sessions and next(iter(served.sessions.values())).shot is not None
              and next(iter(served.sessions.values())).shot.level == 1, "the full-resolution image")  # fmt: skip
        session = next(iter(served.sessions.values()))
        for close in driver.find_elements(By.CSS_SELECTOR, ".mantine-Notification-closeButton"):
            close.click()  # viser's notice that WebGL runs in software (no GPU here)
        time.sleep(1.0)  # the page draws the image it received
        first = _screenshot(driver, artefacts / "viewer_first.png")
        shown = _expected_on_screen(develop_frame(session.shot.out, served.scene, session.look), first.shape)
        assert _view_area(first).std() > 5, "the page shows no image"
        assert np.median(np.abs(_view_area(first) - _view_area(shown))) < 12

        # Jump to a held-out camera from the dropdown: the browser's camera comes back at its pose.
        # The held-out camera farthest from the start view, so the two images differ most.
        held_out = [i for i, c in enumerate(served.cameras) if c[2]]
        k = max(held_out, key=lambda i: float(np.linalg.norm(served.cameras[i][1][:3, 3] - served.cameras[0][1][:3, 3])))
        label, pose, _ = served.cameras[k]
        driver.find_element(By.XPATH, "//label[text()='Camera']/following::input[@role='combobox'][1]").click()
        _wait(lambda: driver.find_elements(By.XPATH, f"//*[@role='option' and normalize-space(.)='{label}']"), "the camera menu", 20)
        driver.find_element(By.XPATH, f"//*[@role='option' and normalize-space(.)='{label}']").click()
        _wait(lambda: session.shot is not None and session.shot.level == 1
              and np.abs(session.shot.world_from_cam - pose).max() < 1e-3, "the held-out view")  # fmt: skip
        time.sleep(1.0)
        jumped = _screenshot(driver, artefacts / "viewer.png")
        expected = served.render(served.run.field_params, pose, session.shot.intr)
        on_screen = _expected_on_screen(develop_frame(expected, served.scene, session.look), jumped.shape)
        start = served.render(served.run.field_params, served.cameras[0][1], session.shot.intr)
        start_on_screen = _expected_on_screen(develop_frame(start, served.scene, session.look), jumped.shape)
        off_held_out = np.median(np.abs(_view_area(jumped) - _view_area(on_screen)))
        off_start = np.median(np.abs(_view_area(jumped) - _view_area(start_on_screen)))
        assert off_held_out < 12 and off_held_out < off_start, (off_held_out, off_start)
        # The render the browser's camera got is the run's own render of that camera.
        at_dataset = served.render(served.run.field_params, session.shot.world_from_cam, served.run.space.intrinsics)
        theirs = renderer_for(served.run)(served.run.field_params, pose)
        assert np.abs(at_dataset["rgb"] - theirs["rgb"]).mean() < 0.01 * theirs["rgb"].mean()

        # +2 EV, typed into the slider's box: the same frame, developed brighter, without a re-render.
        shot = session.shot
        ev = driver.find_element(By.XPATH, "//label[text()='Exposure (EV)']/following::input[contains(@class,'NumberInput-input')][1]")
        ev.click()
        ev.send_keys(Keys.CONTROL, "a")
        ev.send_keys("2", Keys.ENTER)
        _wait(lambda: session.look.ev == 2.0, "the EV change")
        time.sleep(1.0)
        brighter = _screenshot(driver, artefacts / "viewer_ev+2.png")
        assert session.shot is shot
        assert _view_area(brighter).mean() > _view_area(jumped).mean() + 20

        # Save view: a linear EXR and an sRGB PNG of the current frame and settings.
        driver.find_element(By.XPATH, "//button[normalize-space(.)='Save view']").click()
        exr, png = served.save_dir / "view_0000.exr", served.save_dir / "view_0000.png"
        _wait(lambda: exr.exists() and png.exists(), "the saved view", 30)
        linear, _ = read_exr(exr)
        from PIL import Image

        with Image.open(png) as im:
            codes = np.asarray(im.convert("RGB"))
        h, w = session.shot.intr.height, session.shot.intr.width
        assert linear.shape == (h, w, 3) and codes.shape == (h, w, 3)
        assert np.all(np.isfinite(linear)) and linear.mean() > 0
        np.testing.assert_allclose(codes, develop_frame(session.shot.out, served.scene, Look(ev=2.0)), atol=1)
        assert not list(served.save_dir.glob("*.tmp*")) and not list(served.save_dir.glob(".*"))

        # The path recorder: a keyframe here, saved as a path file of the browser's camera.
        driver.find_element(By.XPATH, "//button[normalize-space(.)='Add keyframe']").click()
        _wait(lambda: len(session.keyframes) == 1, "the keyframe", 20)
        driver.find_element(By.XPATH, "//button[normalize-space(.)='Save path']").click()
        path_file = served.save_dir / "path_0000.json"
        _wait(path_file.exists, "the saved path", 20)
        recorded = read_camera_path(path_file)
        assert recorded.frames == served.config.path_frames and recorded.fov_deg == pytest.approx(np.degrees(served.fov), rel=1e-3)
        np.testing.assert_allclose(recorded.keyframes[0], pose, atol=1e-3)

        # A neutral picked by a click on the view: the white balance of the cached frame changes.
        from selenium.webdriver.common.action_chains import ActionChains

        driver.find_element(By.XPATH, "//button[normalize-space(.)='Pick neutral by clicking']").click()
        _wait(lambda: "click the neutral" in session.message.content, "the click prompt", 20)
        time.sleep(0.5)
        canvas = driver.find_element(By.CSS_SELECTOR, "canvas")
        ActionChains(driver).move_to_element_with_offset(canvas, -canvas.size["width"] // 4, 0).click().perform()
        _wait(lambda: session.look.neutral is not None, "the picked neutral", 20)
        assert session.white.value == "picked neutral" and session.shot is not None
        # Its white balance makes the picked camera RGB neutral (equal after the gains).
        balanced = plan_for(served.scene, session.look, "").colour.wb_gains * np.asarray(session.look.neutral)
        np.testing.assert_allclose(balanced / balanced[1], 1.0, rtol=1e-3)
        assert not np.allclose(plan_for(served.scene, session.look, "").colour.wb_gains, served.scene.plan.colour.wb_gains)
    finally:
        driver.quit()
        shutil.rmtree(user_dir, ignore_errors=True)
