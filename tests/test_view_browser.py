"""The viewer in a real browser: Debian's Chromium, headless, driven by Selenium through chromium-driver
(installed by .ci/run). A `clsdf view` process serves a small scene; the page's state (window.clsdfView) and
its canvas pixels are read back and compared with frames rendered directly by clsdf.render.Renderer.
Screenshots go to $CLSDF_ARTIFACTS/view (default: pytest's temporary directory) and are kept."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("aiohttp")
selenium = pytest.importorskip("selenium")

from selenium import webdriver  # noqa: E402
from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import Select, WebDriverWait  # noqa: E402

from clsdf.render import Renderer  # noqa: E402
from clsdf.scene import Scene  # noqa: E402
from clsdf.settings import Settings  # noqa: E402
from clsdf.view.colorize import colorize  # noqa: E402
from tests.test_view import fuzz_messages  # noqa: E402
from tests.view_util import SCENE, write_scene  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(
    not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver (.ci/run installs them)"
)
W, H = 192, 108


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("view")
    path = write_scene(d)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "clsdf.cli",
            "view",
            str(path),
            "--port",
            "0",
            "--width",
            str(W),
            "--height",
            str(H),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    line = p.stdout.readline()
    assert " at http://" in line, (line, p.stderr.read() if p.poll() is not None else "")
    url = line.split(" at ", 1)[1].strip()
    yield {"url": url, "path": path, "dir": d, "proc": p}
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0 and "Traceback" not in err, err


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    root = os.environ.get("CLSDF_ARTIFACTS")
    d = Path(root) / "view" if root else tmp_path_factory.mktemp("view-screenshots")
    d.mkdir(parents=True, exist_ok=True)
    return d


def new_driver():
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--window-size=1200,800",
        "--disable-dev-shm-usage",
    ):
        opts.add_argument(a)
    return webdriver.Chrome(service=webdriver.ChromeService(executable_path=DRIVER), options=opts)


@pytest.fixture()
def driver():
    d = new_driver()
    yield d
    d.quit()


def state(drv, expr="view"):
    return drv.execute_script(
        f"const view = window.clsdfView; return view ? JSON.parse(JSON.stringify({expr})) : null;"
    )


def wait(drv, cond, timeout=90.0, what="condition"):
    WebDriverWait(drv, timeout, poll_frequency=0.05).until(lambda d: cond(d), message=what)


def open_page(drv, server):
    drv.get(server["url"])
    wait(drv, lambda d: (state(d, "view.frames") or 0) >= 1, what="the first frame")


def canvas_pixels(drv) -> np.ndarray:
    data = drv.execute_script(
        "const c = document.getElementById('frame');"
        "return [c.width, c.height, Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data)];"
    )
    w, h, px = data
    return np.asarray(px, np.uint8).reshape(h, w, 4)[..., :3]


def direct(server, camera, aovs=("color",), **settings):
    sc = Scene.load(server["path"])
    sc = sc.with_camera(**{k: tuple(camera[k]) for k in ("position", "target", "up")}, fov=camera["fov"])
    s = Settings.build(scene_settings=sc.settings, overrides=settings)
    return Renderer(sc, settings=s, width=W, height=H).render(aovs), s


def mean_err(a, b) -> float:
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def test_refused_without_token(driver, server):
    driver.get(server["url"].split("?")[0])
    assert "needs the token" in driver.find_element(By.TAG_NAME, "body").text
    assert driver.execute_script("return window.clsdfView === undefined")


def test_frame_drag_aov_setting_pick(driver, server, artifacts):
    open_page(driver, server)
    driver.save_screenshot(str(artifacts / "first_frame.png"))
    cam0 = state(driver, "view.camera")
    before = canvas_pixels(driver)
    assert before.shape == (H, W, 3)
    ref, _ = direct(server, cam0)
    assert mean_err(before, ref.rgb8()) < 4.0  # the page shows the scene's camera as the renderer draws it

    # A drag orbits the camera; the page then shows the frame of the new camera.
    canvas = driver.find_element(By.ID, "frame")
    seq = state(driver, "view.lastHeader.seq")
    ActionChains(driver).move_to_element(canvas).click_and_hold().move_by_offset(60, 10).release().perform()
    wait(driver, lambda d: state(d, "view.camera") != cam0, what="the camera to move")
    hdr = settle(driver, seq)
    cam1 = state(driver, "view.camera")
    assert hdr["stamp"] > 0 and cam1["position"] != cam0["position"]
    moved = canvas_pixels(driver)
    ref, _ = direct(server, cam1)
    assert mean_err(moved, before) > 5.0 and mean_err(moved, ref.rgb8()) < 4.0
    driver.save_screenshot(str(artifacts / "after_drag.png"))

    # The AOV switch shows that AOV (normals as colour).
    seq = state(driver, "view.lastHeader.seq")
    Select(driver.find_element(By.ID, "aov")).select_by_value("normal")
    wait(driver, lambda d: state(d, "view.lastHeader.aov") == "normal", what="the normal AOV")
    ref, s = direct(server, cam1, ("depth", "normal"))
    assert mean_err(canvas_pixels(driver), colorize("normal", ref, s)) < 5.0
    driver.save_screenshot(str(artifacts / "aov_normal.png"))
    Select(driver.find_element(By.ID, "aov")).select_by_value("color")
    wait(driver, lambda d: state(d, "view.lastHeader.aov") == "color", what="colour again")

    # A setting, through its control generated from SPEC: exposure.
    box = driver.find_element(By.ID, "set-shade.exposure")
    driver.execute_script(
        "arguments[0].value = '0.25'; arguments[0].dispatchEvent(new Event('change'));", box
    )
    wait(driver, lambda d: state(d, "view.settings['shade.exposure']") == 0.25, what="the setting")
    seq = state(driver, "view.lastHeader.seq")
    settle(driver, seq - 1)
    ref, _ = direct(server, cam1, **{"shade.exposure": 0.25})
    dark = canvas_pixels(driver)
    assert mean_err(dark, ref.rgb8()) < 4.0 and dark.mean() < moved.mean() - 20
    # A value out of range: the page shows the error line; nothing changes.
    driver.execute_script("arguments[0].value = '-3'; arguments[0].dispatchEvent(new Event('change'));", box)
    wait(driver, lambda d: driver.find_element(By.ID, "message").is_displayed(), what="the error line")
    assert "out of range" in driver.find_element(By.ID, "message").text
    assert state(driver, "view.settings['shade.exposure']") == 0.25

    # A click on the centre pixel names the object there.
    ref, _ = direct(server, cam1, ("depth", "id"))
    ActionChains(driver).move_to_element(canvas).click().perform()
    wait(driver, lambda d: state(d, "view.pick") is not None, what="the pick")
    pick = state(driver, "view.pick")
    j, i = pick["pixel"]
    assert abs(j - W // 2) <= 1 and abs(i - H // 2) <= 1
    want = (
        Scene.load(server["path"]).objects[int(ref.aovs["id"][i, j])].name
        if ref.aovs["depth"][i, j] >= 0
        else None
    )
    assert pick["object"] == want == "ball"
    assert "ball" in driver.find_element(By.ID, "pick").text
    driver.save_screenshot(str(artifacts / "pick.png"))


def settle(drv, seq):
    """The header of the newest frame once frames have stopped coming (the camera came to rest)."""
    wait(drv, lambda d: (state(d, "view.lastHeader.seq") or 0) > seq, what="a new frame")
    last = None
    for _ in range(100):
        h = state(drv, "view.lastHeader")
        if last is not None and h["seq"] == last["seq"]:
            return h
        last = h
        time.sleep(0.5)
    raise AssertionError("frames never settled")


def status(server):
    base = server["url"].replace("/?token=", "/status?token=")
    return json.loads(urllib.request.urlopen(base, timeout=30).read())


def test_broken_edit_shows_error_and_keeps_serving(driver, server, artifacts):
    open_page(driver, server)
    try:
        write_scene(server["dir"], SCENE.replace("sphere = { radius", "sphre = { radius"))
        banner = driver.find_element(By.ID, "scene-error")
        wait(driver, lambda d: banner.is_displayed(), what="the scene error")
        assert "sphre" in banner.text and "scene.toml" in banner.text
        driver.save_screenshot(str(artifacts / "scene_error.png"))
        seq = state(driver, "view.lastHeader.seq")
        canvas = driver.find_element(By.ID, "frame")
        ActionChains(driver).move_to_element(canvas).click_and_hold().move_by_offset(
            -40, 0
        ).release().perform()
        settle(driver, seq)  # the last good scene still renders
    finally:
        write_scene(server["dir"])
    wait(driver, lambda d: not d.find_element(By.ID, "scene-error").is_displayed(), what="the error to clear")


def test_two_pages_then_closing_frees_renderers(server):
    a, b = new_driver(), new_driver()
    try:
        open_page(a, server)
        open_page(b, server)
        f0 = state(a, "view.frames")
        ActionChains(a).move_to_element(a.find_element(By.ID, "frame")).click_and_hold().move_by_offset(
            30, 0
        ).release().perform()
        wait(a, lambda d: state(d, "view.frames") > f0, what="page a's frame")
        assert state(b, "view.frames") >= 1
        assert status(server)["pages"] == 2
    finally:
        a.quit()
        b.quit()
    deadline = time.time() + 30
    while time.time() < deadline and (s := status(server))["renderers"]:
        time.sleep(0.2)
    assert s["pages"] == 0 and s["renderers"] == 0


def test_fuzz_from_the_page(driver, server):
    open_page(driver, server)
    time.sleep(1.0)
    frames, errors = state(driver, "view.frames"), len(state(driver, "view.errors"))
    settings = state(driver, "view.settings")
    before = canvas_pixels(driver)
    msgs = fuzz_messages(7, 200)
    driver.execute_script("for (const m of arguments[0]) window.clsdfView.sendRaw(m);", msgs)
    wait(driver, lambda d: len(state(d, "view.errors")) >= errors + len(msgs), what="an error per message")
    assert state(driver, "view.frames") == frames and state(driver, "view.settings") == settings
    assert state(driver, "view.connected") is True
    Select(driver.find_element(By.ID, "aov")).select_by_value("color")  # still serving, the same image
    driver.execute_script("window.clsdfView.sendRaw(JSON.stringify({type: 'aov', name: 'color'}))")
    wait(driver, lambda d: state(d, "view.frames") > frames, what="a frame after the fuzz")
    assert mean_err(canvas_pixels(driver), before) < 0.5


def test_fly_keys_and_copy_camera(driver, server):
    import tomllib

    open_page(driver, server)
    Select(driver.find_element(By.ID, "mode")).select_by_value("fly")
    cam0 = state(driver, "view.camera")
    canvas = driver.find_element(By.ID, "frame")
    canvas.click()
    ActionChains(driver).key_down("w").pause(0.5).key_up("w").perform()
    wait(driver, lambda d: state(d, "view.camera") != cam0, what="the fly move")
    cam1 = state(driver, "view.camera")
    fwd = np.subtract(cam0["target"], cam0["position"])
    step = np.subtract(cam1["position"], cam0["position"])
    assert np.dot(step, fwd) > 0 and np.allclose(np.cross(step, fwd), 0, atol=1e-6 * np.dot(fwd, fwd))
    driver.find_element(By.ID, "btn-copy").click()
    text = driver.find_element(By.ID, "camera-toml").get_attribute("value")
    cam = tomllib.loads(text)["camera"]
    assert np.allclose(cam["position"], cam1["position"], atol=1e-4) and cam["resolution"] == [W, H]
    # The pasted camera is a scene file's camera: the scene loads with it.
    sc = Scene.loads(
        SCENE.split("[[lights]]")[0].split("[camera]")[0]
        + text
        + "[[lights]]"
        + SCENE.split("[[lights]]", 1)[1]
    )
    assert np.allclose(sc.camera.position, cam1["position"], atol=1e-4)
