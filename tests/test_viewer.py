"""The viewer (hivox.viewer) in a real browser: headless Chromium with WebGL2
on its software renderer (SwiftShader), driven through Selenium.

The page's own traversal (traverse.glsl) is checked against the CPU walk
(:func:`hivox.first_hit`) on the very rays the page casts: the test builds
them from the camera model of :mod:`hivox.viewer.camera` (checked against the
page's JavaScript copy of it), reads back the hit cell of every pixel through
the page's debug read-back, and compares hit/miss and the cell indices.  A
negative control (the CPU picture of a camera turned by 3 degrees) shows that
the thresholds can fail.

Browser tests skip, with the reason, when selenium, chromium or chromedriver
is missing (CI installs Debian's ``chromium`` and ``chromium-driver``, see
``.ci/run``), or when the browser offers no WebGL2.  ``HIVOX_UPDATE_SCREENSHOT=1``
also writes the README's picture, ``docs/img/viewer.png``.
"""

import base64
import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

import hivox
from hivox import BitGrid
from hivox.viewer import (choose_level, page_html, page_meta, repr_html, serve, show, texture_bytes,
                          write_page)
from hivox.viewer.camera import UNIFORMS, default_camera, grid_uniforms, pixel_rays
from hivox.viewer.cli import main as view_main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CANVAS = (256, 192)
CHROME_FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                "--window-size=480,360", "--force-device-scale-factor=1",
                "--disable-gpu-driver-bug-workarounds")


# ------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def knot():
    v, f = hivox.scenes.load("knot")
    return hivox.voxelize(v, f, resolution=64), (v, f)


@pytest.fixture(scope="module")
def knot_grid(knot):
    return knot[0]


def _find(*names):
    for n in names:
        p = shutil.which(n)
        if p:
            return p
    return None


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver", reason="the viewer's browser tests need selenium")
    from selenium.webdriver.chrome.service import Service
    chrome = _find("chromium", "chromium-browser", "google-chrome", "chrome")
    driver_bin = _find("chromedriver")
    if chrome is None or driver_bin is None:
        pytest.skip("the viewer's browser tests need chromium and chromedriver "
                    "(Debian: apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chrome
    for flag in CHROME_FLAGS:
        opts.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="hivox-chromium-")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    try:
        driver = webdriver.Chrome(service=Service(driver_bin), options=opts)
    except Exception as exc:  # noqa: BLE001 - any start failure is a skip, with its reason
        shutil.rmtree(profile, ignore_errors=True)
        pytest.skip(f"could not start headless chromium: {type(exc).__name__}: {exc}")
    driver.set_script_timeout(120)
    try:
        driver.get("data:text/html,<canvas id=c></canvas>")
        if not driver.execute_script("return !!document.getElementById('c').getContext('webgl2')"):
            pytest.skip("this chromium offers no WebGL2 (SwiftShader missing?)")
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _logs(driver, kind):
    return driver.get_log(kind)


def _open(driver, url, *, frame=None, timeout=60.0):
    """Load ``url``, wait for the viewer's first frame, return its info;
    fails on any console error or viewer error."""
    _logs(driver, "browser")
    _logs(driver, "performance")
    driver.get(url)
    if frame is not None:
        driver.switch_to.frame(driver.find_element("css selector", frame))
    t0 = time.time()
    state = None
    while time.time() - t0 < timeout:
        state = driver.execute_script(
            "const v = window.hivoxViewer;"
            "return v ? {ready: v.ready, frames: v.frames, errors: v.errors} : null")
        if state and (state["ready"] or state["errors"]):
            break
        time.sleep(0.05)
    assert state is not None, "the page defines no window.hivoxViewer"
    assert not state["errors"], state["errors"]
    assert state["ready"] and state["frames"] >= 1, f"no first frame within {timeout} s: {state}"
    _assert_no_console_errors(driver)
    return driver.execute_script("return window.hivoxViewer.info()")


def _assert_no_console_errors(driver):
    bad = [e for e in _logs(driver, "browser") if e.get("level") == "SEVERE"]
    assert not bad, f"JavaScript console errors: {bad}"


def _file_url(path):
    return "file://" + os.path.abspath(path)


def _js(driver, script, *args):
    return driver.execute_script("return window.hivoxViewer." + script, *args)


def _decode(reply, dtype):
    """(H, W, 4) array in IMAGE order (row 0 at the top) from a page read-back."""
    a = np.frombuffer(base64.b64decode(reply["data"]), dtype=dtype)
    return a.reshape(reply["height"], reply["width"], 4)[::-1]


def _read_index(driver):
    return _decode(_js(driver, "readIndex()"), "<u4")


def _cpu(ref, camera, meta, size=CANVAS):
    """CPU first hit, per pixel, of the rays the page casts for ``camera``
    (grid units of the page's grid; ``ref`` in those units)."""
    W, H = size
    g = meta["grid"]
    uni = grid_uniforms(camera, W, H, g["shape"], g["origin"], g["pitch"])
    o, d = pixel_rays(uni, W, H)
    _, vox = hivox.first_hit(ref, o, d)
    return vox.reshape(H, W, 3), uni


def _set_camera(driver, camera, meta, size=CANVAS):
    """Give the page ``camera``; check its JavaScript camera model against
    camera.py's (the same float64 numbers, before WebGL rounds them)."""
    W, H = size
    _js(driver, "setCanvasSize(arguments[0], arguments[1])", W, H)
    _js(driver, "setCamera(arguments[0])", camera)
    js = _js(driver, "cameraUniforms(arguments[0], arguments[1])", W, H)
    g = meta["grid"]
    py = grid_uniforms(camera, W, H, g["shape"], g["origin"], g["pitch"])
    for k in UNIFORMS:
        np.testing.assert_allclose(js[k], py[k], rtol=1e-12, atol=1e-12, err_msg=k)


def _agreement(idx, vox, ref_words=None):
    """(hit/miss agreement, index agreement on pixels both hit, both-hit count)."""
    cpu_hit = vox[..., 0] >= 0
    gpu_hit = (idx[..., 0] & 1) == 1
    both = cpu_hit & gpu_hit
    same = np.all(idx[..., 1:].astype(np.int64) == vox, axis=-1) & both
    return float(np.mean(cpu_hit == gpu_hit)), float(same.sum() / max(both.sum(), 1)), both


def _check_against_cpu(idx, vox, ref, what):
    """The page's picture against the CPU walk's: >= 99 % of pixels agree on
    hit/miss, >= 99.5 % of the pixels both hit name the same cell, and every
    other names a set cell next to the CPU's one (a float32 rounding at a
    cell edge, not a wrong walk); no walk met its iteration cap."""
    assert not np.any(idx[..., 0] & 0x80000000), f"{what}: a walk stopped at its iteration cap"
    hit_ok, idx_ok, both = _agreement(idx, vox)
    assert hit_ok >= 0.99, f"{what}: hit/miss agree on {hit_ok:.2%} of pixels"
    assert idx_ok >= 0.995, f"{what}: cell indices agree on {idx_ok:.2%} of the pixels both hit"
    diff = both & np.any(idx[..., 1:].astype(np.int64) != vox, axis=-1)
    if diff.any():
        gpu = idx[diff][:, 1:].astype(np.int64)
        assert np.all(np.abs(gpu - vox[diff]).max(axis=1) <= 1), f"{what}: far-off cells {gpu}"
        dense = ref.to_dense()
        assert dense[tuple(gpu.T)].all(), f"{what}: the page names empty cells"
    return hit_ok, idx_ok


@pytest.fixture(scope="module")
def knot_page(knot, tmp_path_factory):
    grid, mesh = knot
    path = tmp_path_factory.mktemp("viewer") / "knot.html"
    write_page(grid, path, title="knot 64³", mesh=mesh, mesh_mode="off")
    return str(path), page_meta(path.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def knot_loaded(browser, knot_page):
    path, meta = knot_page
    info = _open(browser, _file_url(path))
    return browser, meta, info


# ------------------------------------------------ the traversal against the CPU

CAMERAS = {
    "default": {},
    "orthographic": {"projection": "orthographic"},
    "axis-aligned": {"azimuth": 0.0, "elevation": 0.0},
    "from-below": {"azimuth": 140.0, "elevation": -50.0, "fov": 50.0},
}


@pytest.mark.parametrize("name", list(CAMERAS))
def test_knot_matches_cpu_first_hit(knot_loaded, knot_grid, name):
    driver, meta, _ = knot_loaded
    cam = dict(meta["camera"], **CAMERAS[name])
    _js(driver, "setLevel(0, 'octree')")
    _js(driver, "setClip([0, 0, 0], arguments[0])", list(knot_grid.shape))
    _set_camera(driver, cam, meta)
    idx = _read_index(driver)
    ref = BitGrid(knot_grid.words, knot_grid.shape)            # grid units: origin 0, pitch 1
    vox, _ = _cpu(ref, cam, meta)
    assert 0.05 < np.mean(vox[..., 0] >= 0) < 0.6, "the camera does not frame the knot"
    _check_against_cpu(idx, vox, ref, name)
    # the shaded picture itself: background exactly where the walk missed
    col = _decode(_js(driver, "readColor()"), np.uint8)
    bg = np.round(np.asarray(meta_background(driver)) * 255.0)
    col_hit = np.any(np.abs(col[..., :3].astype(np.int64) - bg) > 1, axis=-1)
    assert np.mean(col_hit == (vox[..., 0] >= 0)) >= 0.99
    _assert_no_console_errors(driver)
    if name == "default":
        # negative controls: the same thresholds tell a wrong camera apart.
        # Turned by 1 degree, the cell indices disagree; by 8 degrees (or
        # with a 10 % wider field of view), the hit/miss masks do too.
        for change, check in (({"azimuth": cam["azimuth"] + 1.0}, "index"),
                              ({"azimuth": cam["azimuth"] + 8.0}, "hit"),
                              ({"fov": cam["fov"] * 1.1}, "hit")):
            vox_t, _ = _cpu(ref, dict(cam, **change), meta)
            hit_ok, idx_ok, _ = _agreement(idx, vox_t)
            assert (idx_ok < 0.995) if check == "index" else (hit_ok < 0.99), (change, hit_ok, idx_ok)


def meta_background(driver):
    return _js(driver, "info()")["background"]


LEVEL_CASES = [("octree", 1), ("octree", 3), ("xy", 2), ("xy", 6)]


@pytest.mark.parametrize("pyramid,level", LEVEL_CASES)
def test_hierarchy_levels_match_cpu(knot_loaded, knot_grid, pyramid, level):
    """The level slider: octree level k and xy-mip level k against the CPU
    walk on hierarchy().octree[k] / .levels[k]; and the cell counts shown."""
    driver, meta, _ = knot_loaded
    h = knot_grid.hierarchy()
    lv = h.octree[level] if pyramid == "octree" else h.levels[level]
    s = 2.0 ** level
    ref = BitGrid(lv.words, lv.shape, 0.0, (s, s, s if pyramid == "octree" else 1.0))
    _set_camera(driver, meta["camera"], meta)
    _js(driver, "setClip([0, 0, 0], arguments[0])", list(knot_grid.shape))
    _js(driver, "setLevel(arguments[0], arguments[1])", level, pyramid)
    info = _js(driver, "info()")
    assert info["count"] == lv.count()
    assert f"level {level}" in info["levelLine"]
    idx = _read_index(driver)
    vox, _ = _cpu(ref, meta["camera"], meta)
    _check_against_cpu(idx, vox, ref, f"{pyramid} level {level}")
    _js(driver, "setLevel(0, 'octree')")


# rays exactly on faces, edges and column corners, every number exact in
# float32 (small dyadic values): the page must answer as the CPU does, pixel
# for pixel.  These are the cases the robustness rules of
# _kernels/traverse.py exist for (closed start, closed z cells, side runs,
# corner probe), which generic camera rays never meet.
TIE_RAYS = {
    # +x rays starting ON the face x = 10, on the y and z grid lines
    "on-faces": dict(O0=[10, -0.5, -0.5], OX=[0, 1, 0], OY=[0, 0, 1], D0=[1, 0, 0]),
    # -z rays along the vertical column edges (x, y integral: four side runs)
    "on-edges": dict(O0=[-0.5, -0.5, 70], OX=[1, 0, 0], OY=[0, 1, 0], D0=[0, 0, -1]),
    # diagonal rays through column corners (tx == ty at every crossing)
    "through-corners": dict(O0=[-0.5, -40.5, -0.25], OX=[1, 1, 0], OY=[0, 0, 0.5],
                            D0=[1, 1, 0.25]),
    # -x rays from inside the grid, on half-integer y and integral z
    "backward": dict(O0=[50, -0.25, -0.5], OX=[0, 0.5, 0], OY=[0, 0, 1], D0=[-1, 0.5, 0]),
}


@pytest.mark.parametrize("name", list(TIE_RAYS))
def test_exact_ties_match_cpu(knot_loaded, knot_grid, name):
    driver, meta, _ = knot_loaded
    W, H = 80, 72
    rays = {k: [float(v) for v in TIE_RAYS[name].get(k, [0, 0, 0])] for k in UNIFORMS}
    _js(driver, "setLevel(0, 'octree')")
    _js(driver, "setClip([0, 0, 0], [64, 64, 64])")
    _js(driver, "setCanvasSize(arguments[0], arguments[1])", W, H)
    _js(driver, "setRays(arguments[0])", rays)
    try:
        idx = _read_index(driver)
    finally:
        _js(driver, "setRays(null)")
    o, d = pixel_rays(rays, W, H)
    ref = BitGrid(knot_grid.words, knot_grid.shape)
    _, vox = hivox.first_hit(ref, o, d)
    vox = vox.reshape(H, W, 3)
    hit = vox[..., 0] >= 0
    assert hit.mean() > 0.05, "the rays miss the knot"
    np.testing.assert_array_equal((idx[..., 0] & 1) == 1, hit, err_msg=f"{name}: hit/miss")
    np.testing.assert_array_equal(np.where(hit[..., None], idx[..., 1:].astype(np.int64), -1), vox,
                                  err_msg=f"{name}: cells")


def test_clipping_planes_match_cpu(knot_loaded, knot_grid):
    """Cutting x < 30 and z > 40 away shows what the CPU walk sees in a grid
    with those voxels cleared; the cut faces are flagged."""
    driver, meta, _ = knot_loaded
    _js(driver, "setLevel(0, 'octree')")
    _set_camera(driver, meta["camera"], meta)
    _js(driver, "setClip([30, 0, 0], [64, 64, 41])")
    idx = _read_index(driver)
    dense = knot_grid.to_dense()
    dense[:30] = False
    dense[:, :, 41:] = False
    ref = BitGrid.from_dense(dense)
    vox, _ = _cpu(ref, meta["camera"], meta)
    _check_against_cpu(idx, vox, ref, "clipped")
    assert ((idx[..., 0] >> 3) & 1).sum() > 50, "no cut face seen"
    _js(driver, "setClip([0, 0, 0], [64, 64, 64])")


def test_hover_readout_names_voxel_and_world_position(knot_loaded, knot_grid):
    driver, meta, _ = knot_loaded
    _js(driver, "setLevel(0, 'octree')")
    _set_camera(driver, meta["camera"], meta)
    idx = _read_index(driver)
    rows, cols = np.nonzero(idx[..., 0] & 1)
    r, c = int(rows[len(rows) // 2]), int(cols[len(cols) // 2])
    text = _js(driver, "hoverAt(arguments[0], arguments[1])", c + 0.5, r + 0.5)
    i, j, k = (int(v) for v in idx[r, c, 1:])
    assert text.startswith(f"voxel ({i}, {j}, {k})"), text
    world = np.array([float(v) for v in text.split("world (")[1].split(")")[0].split(",")])
    lo = knot_grid.origin + np.array([i, j, k]) * knot_grid.pitch
    hi = lo + knot_grid.pitch
    tol = 1e-3 * np.maximum(np.abs(world), knot_grid.pitch)   # printed to 4 significant digits
    assert np.all(world >= lo - tol) and np.all(world <= hi + tol), (world, lo, hi)


def test_mouse_orbits_and_wheel_zooms(knot_loaded):
    from selenium.webdriver.common.action_chains import ActionChains
    driver, meta, _ = knot_loaded
    _set_camera(driver, meta["camera"], meta)
    before = _js(driver, "getCamera()")
    overlay = driver.find_element("css selector", ".hv-overlay")
    left = -overlay.size["width"] // 2 + 40                 # left of the control panel
    ActionChains(driver).move_to_element_with_offset(overlay, left, 0).click_and_hold() \
        .move_by_offset(40, 15).release().perform()
    driver.execute_script(
        "document.querySelector('.hv-overlay').dispatchEvent(new WheelEvent('wheel', "
        "{deltaY: 120, bubbles: true, cancelable: true}))")
    after = _js(driver, "getCamera()")
    assert after["azimuth"] == pytest.approx(before["azimuth"] - 40 * 0.4)
    assert after["elevation"] == pytest.approx(before["elevation"] + 15 * 0.4)
    assert after["distance"] > before["distance"]
    _assert_no_console_errors(driver)


def test_mesh_toggle_draws_the_triangles_inside_their_voxels(knot_loaded, knot_grid):
    driver, meta, _ = knot_loaded
    assert meta["mesh"]["triangles"] == 52992
    _set_camera(driver, meta["camera"], meta)
    bg = np.round(np.asarray(meta_background(driver)) * 255.0)

    def hits():
        col = _decode(_js(driver, "readColor()"), np.uint8)
        return np.any(np.abs(col[..., :3].astype(np.int64) - bg) > 1, axis=-1)

    voxels = hits()
    _js(driver, "setOptions({mesh: 'only'})")
    triangles = hits()
    _js(driver, "setOptions({mesh: 'off'})")
    # conservative voxels cover the surface: the triangles' silhouette lies
    # within the voxels' (up to a pixel at the rim), and fills most of it
    assert triangles.sum() > 0.75 * voxels.sum()
    assert np.mean(triangles & ~voxels) < 0.002
    _assert_no_console_errors(driver)


def test_camera_fit_matches_python(knot_loaded):
    """The page frames the default camera for its canvas with the same
    fit_distance as camera.py."""
    from hivox.viewer.camera import fit_distance
    driver, meta, _ = knot_loaded
    lo, hi = meta["fit"]
    for aspect in (0.5, 1.0, 16 / 9):
        js = _js(driver, "fitDistance(arguments[0], arguments[1], arguments[2], arguments[3])",
                 meta["camera"], lo, hi, aspect)
        assert js == pytest.approx(fit_distance(meta["camera"], lo, hi, aspect), rel=1e-12)


# ------------------------------------------------------- pages, empty, network

def test_empty_grid_shows_only_background(browser, tmp_path):
    grid = BitGrid.empty((40, 30, 70), origin=(-1, 2, 0.5), pitch=(0.1, 0.2, 0.05))
    path = tmp_path / "empty.html"
    write_page(grid, path)
    _open(browser, _file_url(path))
    _js(browser, "setCanvasSize(160, 120)")
    col = _decode(_js(browser, "readColor()"), np.uint8)
    bg = np.round(np.asarray(meta_background(browser)) * 255.0)
    assert np.all(np.abs(col[..., :3].astype(np.int64) - bg) <= 1)
    idx = _read_index(browser)
    assert not np.any(idx)
    assert _js(browser, "info()")["count"] == 0
    _assert_no_console_errors(browser)


def test_benchmark_hook_times_each_frame(browser, tmp_path):
    """``window.hivoxViewer.benchmark(n, step)``, what bench/bench_viewer.py
    times: n positive finite frame times, n frames really drawn, the camera
    turned by n * step degrees of azimuth (no two frames the same view); a
    bad ``n`` is refused."""
    from selenium.common.exceptions import JavascriptException
    dense = np.zeros((8, 8, 8), dtype=bool)
    dense[2:6, 1:7, 3:5] = True
    path = tmp_path / "tiny.html"
    write_page(BitGrid.from_dense(dense), path)
    _open(browser, _file_url(path))
    _js(browser, "setCanvasSize(32, 24)")
    frames = _js(browser, "frames")
    azimuth = _js(browser, "getCamera()")["azimuth"]
    times = _js(browser, "benchmark(4, 2.5)")
    assert isinstance(times, list) and len(times) == 4, times
    assert all(isinstance(t, (int, float)) and np.isfinite(t) and t > 0 for t in times), times
    assert _js(browser, "frames") == frames + 4
    assert _js(browser, "getCamera()")["azimuth"] == pytest.approx(azimuth + 4 * 2.5)
    _assert_no_console_errors(browser)
    for bad in ("0", "2.5", "'4'"):
        with pytest.raises(JavascriptException, match="`n` must be a positive integer"):
            _js(browser, f"benchmark({bad})")


def _requests(driver):
    """URLs the browser requested since the last call (CDP Network events)."""
    urls = []
    for entry in _logs(driver, "performance"):
        msg = json.loads(entry["message"])["message"]
        if msg.get("method") == "Network.requestWillBeSent":
            urls.append(msg["params"]["request"]["url"])
    return urls


def test_self_contained_page_makes_no_network_request(browser, knot_page, tmp_path):
    path, _ = knot_page
    _open(browser, _file_url(path))
    _js(browser, "screenshot()")
    time.sleep(0.2)
    urls = _requests(browser) + browser.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)")
    remote = [u for u in urls if u.startswith(("http:", "https:", "ws:", "wss:"))]
    assert not remote, remote
    # control: the detector sees a request when a page makes one
    control = tmp_path / "control.html"
    control.write_text('<img src="http://127.0.0.1:9/hivox-control.png">')
    _logs(browser, "performance")
    browser.get(_file_url(control))
    time.sleep(0.3)
    assert any(u.startswith("http://127.0.0.1:9/") for u in _requests(browser))
    _logs(browser, "browser")


def test_page_size_and_content(knot_page):
    path, meta = knot_page
    text = open(path, encoding="utf-8").read()
    for needle in ("Content-Security-Policy", "texelFetch", "usampler3D", "hivox-words"):
        assert needle in text
    assert "http://" not in text and "https://" not in text     # no CDN, nothing fetched
    assert meta["level"] == 0 and meta["grid"]["shape"] == [64, 64, 64]
    assert meta["words"]["encoding"] == "deflate+base64"
    assert os.path.getsize(path) < 2 * 2 ** 20


# ------------------------------------------------------------------ the budget

def test_choose_level_by_texture_budget():
    assert texture_bytes((512, 512, 512)) == 4 * 16 * (512 * 512 + 256 * 384)
    assert choose_level((512, 512, 512)) == 0                      # 22 MiB: interactive size
    assert choose_level((1024, 1024, 1024)) == 1                   # 176 MiB > 64 MiB
    assert choose_level((4096, 64, 64)) == 1                       # 4096 texels > 2048
    assert choose_level((4096, 64, 64), max_texture_size=4096) == 0
    assert choose_level((64, 64, 64), max_bytes=texture_bytes((16, 16, 16))) == 2
    with pytest.raises(ValueError, match="`max_bytes` must be at least"):
        choose_level((8, 8, 8), max_bytes=3)
    with pytest.raises(ValueError, match="`max_texture_size` must be at least 256"):
        choose_level((8, 8, 8), max_texture_size=64)


def test_big_grid_page_stays_in_budget_and_names_its_level(browser, knot_grid, tmp_path):
    budget = texture_bytes((16, 16, 16))                           # forces octree level 2
    page = page_html(knot_grid, max_bytes=budget, title="capped")
    meta = page_meta(page)
    assert meta["level"] == 2 and meta["grid"]["shape"] == [16, 16, 16]
    assert meta["texture_bytes"] <= budget and len(page) < 200_000
    assert "octree level 2" in meta["notice"] and "max_bytes" in meta["notice"]
    path = tmp_path / "capped.html"
    path.write_text(page, encoding="utf-8")
    info = _open(browser, _file_url(path))
    assert info["textureBytes"] == meta["texture_bytes"] <= budget
    assert "octree level 2" in info["notice"]
    assert info["levelLine"].startswith("showing octree level 2")
    # what it shows is octree[2] of the grid, walked exactly
    oc = knot_grid.hierarchy().octree[2]
    _set_camera(browser, meta["camera"], meta)
    idx = _read_index(browser)
    vox, _ = _cpu(BitGrid(oc.words, oc.shape), meta["camera"], meta)
    _check_against_cpu(idx, vox, BitGrid(oc.words, oc.shape), "capped level 2")
    # the embed cap coarsens too, and says so
    small = page_meta(page_html(knot_grid, max_embed_bytes=600))
    assert small["level"] >= 1 and "max_embed_bytes" in small["notice"]
    with pytest.raises(ValueError, match="`level` must be in 2..6"):
        page_html(knot_grid, max_bytes=budget, level=1)


def test_page_inputs_are_checked_first(knot_grid, tmp_path):
    with pytest.raises(TypeError, match="`obj` must be a hivox.BitGrid"):
        page_html(np.zeros((4, 4, 4)))
    with pytest.raises(ValueError, match="`pyramid` must be one of"):
        page_html(knot_grid, pyramid="mip")
    with pytest.raises(ValueError, match=r"`level` must be in 0..6 for this grid's octree, got 9"):
        page_html(knot_grid, level=9)
    with pytest.raises(ValueError, match="`max_bytes` must be a positive integer"):
        page_html(knot_grid, max_bytes=0)
    with pytest.raises(ValueError, match=r"`camera\['fov'\]` must be in \(0, 180\)"):
        page_html(knot_grid, camera=dict(default_camera((4, 4, 4), 0, 1), fov=0))
    with pytest.raises(ValueError, match="`path` must end in .html or .htm"):
        write_page(knot_grid, tmp_path / "knot.npz")
    src = tmp_path / "g.npz"
    knot_grid.save(src)
    with pytest.raises(ValueError, match="`path` must end in .html"):
        write_page(str(src), str(src))
    with pytest.raises(ValueError, match="`mesh` faces index vertices"):
        page_html(knot_grid, mesh=(np.zeros((3, 3)), np.array([[0, 1, 5]])))


# ------------------------------------------------------------------ notebooks

def test_repr_html_renders_in_the_browser(browser, knot_grid, tmp_path):
    snippet = repr_html(knot_grid)
    assert snippet.startswith('<div class="hivox-repr">') and "<iframe" in snippet
    assert "srcdoc=" in snippet and len(snippet) < 2 * 2 ** 20 * 1.5
    path = tmp_path / "notebook.html"
    path.write_text(f"<!doctype html><html><body><h3>Out[1]:</h3>{snippet}</body></html>",
                    encoding="utf-8")
    try:
        info = _open(browser, _file_url(path), frame="iframe.hivox-viewer")
        assert info["level"] == 0 and info["count"] == knot_grid.count()
        idx = _read_index(browser)
        assert np.mean(idx[..., 0] & 1) > 0.02
    finally:
        browser.switch_to.default_content()
    view = show(knot_grid, height=300)
    assert view._repr_html_().startswith("<iframe") and "height:300px" in view._repr_html_()


def test_notebook_caps_what_it_embeds(knot_grid):
    view = show(knot_grid, max_embed_bytes=600)
    assert page_meta(view.html)["level"] >= 1
    words = np.random.default_rng(0).integers(0, 2 ** 32, size=(256, 256, 8), dtype=np.uint32)
    big = BitGrid(words, (256, 256, 256))
    snippet = repr_html(big)                 # 2 MiB of incompressible words, over the repr's cap
    meta = page_meta(__import__("html").unescape(snippet.split('srcdoc="')[1].split('"')[0]))
    assert meta["level"] >= 1 and len(snippet) < 4 * 2 ** 20


# ------------------------------------------------------------ CLI and server

def test_cli_writes_a_self_contained_page(tmp_path, knot_grid):
    src = tmp_path / "knot.npz"
    knot_grid.save(src)
    out = tmp_path / "page.html"
    r = subprocess.run([sys.executable, "-m", "hivox.viewer.cli", str(src), "-o", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "64x64x64 grid" in r.stdout and "self-contained" in r.stdout
    meta = page_meta(out.read_text(encoding="utf-8"))
    assert meta["source"]["count"] == knot_grid.count() and meta["title"] == "knot.npz"
    # usage errors exit 2 and leave the input alone
    before = src.read_bytes()
    for argv in ([str(src), "-o", str(src)], [str(src), "-o", str(tmp_path / "x.png")],
                 [str(src), "-r", "64", "-o", str(out)], ["-o", str(out)],
                 [str(src), "--scene", "knot", "-o", str(out)]):
        with pytest.raises(SystemExit) as e:
            view_main(argv)
        assert e.value.code == 2
    assert src.read_bytes() == before
    assert view_main([str(tmp_path / "missing.npz"), "-o", str(out)]) == 1


def test_cli_scene_page_carries_its_mesh(tmp_path, capsys):
    out = tmp_path / "spheres.html"
    assert view_main(["--scene", "spheres", "-r", "24", "-o", str(out), "--up", "z", "--level", "1"]) == 0
    meta = page_meta(out.read_text(encoding="utf-8"))
    assert meta["grid"]["shape"] == [24, 24, 24] and meta["mesh"]["triangles"] > 6000
    assert meta["initial"] == {"pyramid": "octree", "level": 1, "shadows": True, "mesh": "both"}
    assert "spheres (24³, conservative)" in capsys.readouterr().out


def test_cli_registers_on_a_parent_parser():
    import argparse
    from hivox.viewer.cli import add_parser, run
    parser = argparse.ArgumentParser(prog="hivox")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["view", "--scene", "knot", "--no-browser", "-r", "32", "--device", "cpu"])
    assert args.func is run and args.scene == "knot" and args.no_browser and args.resolution == 32


def test_serve_answers_on_loopback_and_stops(browser, knot_grid):
    out = io.StringIO()
    server = serve(knot_grid, open_browser=False, block=False, out=out, title="served")
    try:
        assert server.url.startswith("http://127.0.0.1:") and server.url in out.getvalue()
        with urllib.request.urlopen(server.url, timeout=10) as r:
            assert r.status == 200 and r.headers["Content-Type"].startswith("text/html")
            assert page_meta(r.read().decode("utf-8"))["title"] == "served"
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(server.url + "words.bin", timeout=10)
        assert e.value.code == 404
        rebound = urllib.request.Request(server.url, headers={"Host": f"evil.example:{server.port}"})
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(rebound, timeout=10)
        assert e.value.code == 403
        _open(browser, server.url)
        asked = [u for u in _requests(browser) if u.startswith("http")]
        assert asked == [server.url], asked                     # the page, nothing else
    finally:
        server.close()
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(server.url, timeout=5)
    with pytest.raises(ValueError, match="`host` must be a loopback address"):
        serve(knot_grid, host="0.0.0.0", open_browser=False, block=False)


def test_view_command_serves_until_ctrl_c(tmp_path, knot_grid):
    """``hivox view FILE --no-browser`` prints its URL, serves the page and
    exits cleanly (status 0) on Ctrl-C (SIGINT)."""
    import signal
    src = tmp_path / "knot.npz"
    knot_grid.save(src)
    # `python -m hivox.viewer.cli`, with Ctrl-C raising KeyboardInterrupt even
    # where SIGINT came in ignored (a test run started as a background job)
    run = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
           "sys.argv[0] = 'hivox.viewer.cli'; runpy.run_module('hivox.viewer.cli', "
           "run_name='__main__', alter_sys=True)")
    p = subprocess.Popen([sys.executable, "-u", "-c", run, str(src), "--no-browser"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = None
        t0 = time.time()
        while url is None and time.time() - t0 < 240:
            line = p.stdout.readline()
            if not line:
                break
            if "hivox viewer at " in line:
                url = line.split("hivox viewer at ")[1].split()[0]
        assert url and url.startswith("http://127.0.0.1:"), p.stderr.read() if p.poll() is not None else url
        with urllib.request.urlopen(url, timeout=10) as r:
            assert page_meta(r.read().decode("utf-8"))["title"] == "knot.npz"
        p.send_signal(signal.SIGINT)
        rest, err = p.communicate(timeout=30)
        assert p.returncode == 0, err
        assert "stopped" in rest
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()


# ------------------------------------------------------------------ pictures

def test_screenshot(browser, knot_page, tmp_path):
    """The README's picture of the viewer, and the page's own PNG button."""
    path, meta = knot_page
    browser.set_window_size(1100, 800)
    try:
        _open(browser, _file_url(path))
        png = _js(browser, "screenshot()")
        assert png.startswith("data:image/png;base64,")
        from PIL import Image
        shot = Image.open(io.BytesIO(base64.b64decode(png.split(",", 1)[1])))
        info = _js(browser, "info()")
        assert shot.size == (info["width"], info["height"])
        picture = tmp_path / "viewer.png"
        browser.find_element("css selector", "#hivox").screenshot(str(picture))
        img = np.asarray(Image.open(picture).convert("RGB"))
        bg = np.round(np.asarray(meta_background(browser)) * 255.0)
        assert np.mean(np.any(np.abs(img.astype(np.int64) - bg) > 8, axis=-1)) > 0.1
        if os.environ.get("HIVOX_UPDATE_SCREENSHOT") == "1":
            shutil.copyfile(picture, os.path.join(ROOT, "docs", "img", "viewer.png"))
    finally:
        browser.set_window_size(480, 360)
