"""Viewer benchmark: frame times of the WebGL2 viewer (hivox.viewer) on the
paper's three scenes at 64^3 to 512^3, in headless Chromium driven by Selenium.
(``--scenes empty``: an empty grid of each size, the frame's floor.)

Per case (scene, size): the scene voxelized (conservative, no alpha texture),
its self-contained page written by :func:`hivox.viewer.write_page` with the
default texture budget (build time in Python, page size in bytes, and the
octree level the page chose: 0 unless the budget made it coarser), the page
opened from a file and waited for (``first_frame_s``: navigation until the
page says it is ready: words decoded, pyramid built, textures uploaded, its
first frame submitted, not necessarily finished); then, at a fixed canvas
(``--width`` x ``--height`` drawing-buffer pixels), ``--warmup`` untimed
frames and ``--frames`` timed ones through the page's
``window.hivoxViewer.benchmark(n)``: one ``render()`` and a one-pixel
``readPixels`` per frame (so each time is a finished frame), the camera
orbiting 1 degree of azimuth per frame from the page's default view.  Median
and 90th percentile ms, and fps = 1000 / median.  Presentation to the
screen (compositing) is not in these times.

Chromium runs with the flags of tests/test_viewer.py: SwiftShader, WebGL on
the CPU.  ``--gpu`` drops the SwiftShader flags so the same script measures
the browser's real GPU where the machine has one (the JSON records the GL
renderer string either way; check it names the GPU).  SwiftShader is slow:
``--budget`` caps the seconds spent timing one case (fewer frames, never
fewer than ``--min-frames``; the JSON says how many ran).

    python bench/bench_viewer.py [--scenes knot spheres tree] [--sizes 64 128 256 512]
        [--frames 60] [--width 1280 --height 720] [--gpu] [--json out.json]
"""

import argparse
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from _common import machine, write_json  # noqa: E402
import hivox  # noqa: E402
from hivox.viewer import page_meta, texture_bytes, write_page  # noqa: E402

# tests/test_viewer.py's flags; SWIFTSHADER_FLAGS are the ones --gpu drops
SWIFTSHADER_FLAGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")
COMMON_FLAGS = ("--headless=new", "--no-sandbox", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                "--force-device-scale-factor=1", "--disable-gpu-driver-bug-workarounds")
# a scene name beside the paper's: an empty grid, every ray leaves at the pyramid's
# top, so its frame time is the floor (clear, overlay, read-back, the box test)
EMPTY = "empty"
CALL_SECONDS = 20.0      # frames per benchmark() call are chosen to take about this long


def _find(*names):
    for n in names:
        p = shutil.which(n)
        if p:
            return p
    return None


def start_browser(width, height, gpu, timeout, extra=()):
    """Headless Chromium through chromedriver: ``(driver, profile dir, binary)``."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        sys.exit("bench_viewer.py needs selenium: pip install selenium "
                 "(and Debian's chromium + chromium-driver)")
    chrome = _find("chromium", "chromium-browser", "google-chrome", "chrome")
    driver_bin = _find("chromedriver")
    if chrome is None or driver_bin is None:
        sys.exit("bench_viewer.py needs chromium and chromedriver on PATH "
                 "(Debian: apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chrome
    flags = COMMON_FLAGS + (() if gpu else SWIFTSHADER_FLAGS)
    if gpu:
        flags += ("--ignore-gpu-blocklist",)
    flags += tuple(extra)
    for flag in flags + (f"--window-size={width},{height}",):
        opts.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="hivox-bench-chromium-")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(driver_bin), options=opts)
    driver.set_script_timeout(timeout)
    driver.set_page_load_timeout(timeout)
    return driver, profile, chrome, list(flags)


def browser_info(driver, chrome):
    """Chromium's version and the GL renderer of a WebGL2 context."""
    info = driver.execute_script("""
        const gl = document.createElement('canvas').getContext('webgl2');
        if (!gl) return {webgl2: false};
        const ext = gl.getExtension('WEBGL_debug_renderer_info');
        return {webgl2: true, renderer: gl.getParameter(gl.RENDERER), vendor: gl.getParameter(gl.VENDOR),
                version: gl.getParameter(gl.VERSION),
                unmasked_renderer: ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : null,
                unmasked_vendor: ext ? gl.getParameter(ext.UNMASKED_VENDOR_WEBGL) : null,
                user_agent: navigator.userAgent};""")
    info["browser_version"] = driver.capabilities.get("browserVersion")
    try:
        info["chromium"] = subprocess.run([chrome, "--version"], capture_output=True, text=True,
                                          timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        info["chromium"] = None
    return info


def open_page(driver, path, timeout):
    """Load the page, wait for its first frame; ``(seconds to it, info())``."""
    driver.get_log("browser")
    t0 = time.perf_counter()
    driver.get("file://" + os.path.abspath(path))
    state = None
    while time.perf_counter() - t0 < timeout:
        state = driver.execute_script(
            "const v = window.hivoxViewer;"
            "return v ? {ready: v.ready, frames: v.frames, errors: v.errors} : null")
        if state and (state["ready"] or state["errors"]):
            break
        time.sleep(0.05)
    first = time.perf_counter() - t0
    if not state or state["errors"] or not state["ready"] or state["frames"] < 1:
        raise RuntimeError(f"{path}: no first frame within {timeout} s: {state}")
    bad = [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
    if bad:
        raise RuntimeError(f"{path}: JavaScript console errors: {bad}")
    return first, driver.execute_script("return window.hivoxViewer.info()")


def frame_times(driver, n):
    times = driver.execute_script("return window.hivoxViewer.benchmark(arguments[0])", n)
    if len(times) != n or not all(isinstance(t, (int, float)) and math.isfinite(t) and t > 0
                                  for t in times):
        raise RuntimeError(f"benchmark({n}) returned {times!r}")
    return [float(t) for t in times]


def percentile(xs, q):
    """Linear-interpolated percentile ``q`` (0..100) of ``xs``."""
    xs = sorted(xs)
    k = (len(xs) - 1) * q / 100.0
    lo = math.floor(k)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def time_case(driver, width, height, frames, warmup, budget, min_frames):
    """Warm-up frames, then up to ``frames`` timed ones within ``budget`` seconds."""
    driver.execute_script("window.hivoxViewer.setCanvasSize(arguments[0], arguments[1])", width, height)
    warm = frame_times(driver, max(warmup, 1))
    est = statistics.median(warm) / 1e3                     # seconds a frame
    n = max(min_frames, min(frames, int(budget / max(est, 1e-6))))
    times = []
    while len(times) < n:
        chunk = max(1, min(n - len(times), int(CALL_SECONDS / max(est, 1e-6))))
        times += frame_times(driver, chunk)
    return warm, times


def scene_mesh(name):
    """The scene's triangles (the tree without its alpha texture: conservative);
    None for "empty"."""
    return None if name == EMPTY else hivox.scenes.load(name)


def scene_grid(mesh, res):
    """The scene voxelized at ``res``^3, or an empty grid of that size."""
    if mesh is None:
        return hivox.BitGrid.empty((res, res, res))
    return hivox.voxelize(*mesh, resolution=res)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=["knot", "spheres", "tree"],
                   help=f"hivox.scenes names, or {EMPTY!r}: an empty grid (the frame's floor)")
    p.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256, 512])
    p.add_argument("--frames", type=int, default=60, help="timed frames per case (at most)")
    p.add_argument("--warmup", type=int, default=3, help="untimed frames first")
    p.add_argument("--budget", type=float, default=60.0, help="seconds of timed frames per case, at most")
    p.add_argument("--min-frames", type=int, default=5, help="timed frames per case, at least")
    p.add_argument("--width", type=int, default=1280, help="canvas width, drawing-buffer pixels")
    p.add_argument("--height", type=int, default=720, help="canvas height, drawing-buffer pixels")
    p.add_argument("--gpu", action="store_true",
                   help="drop the SwiftShader flags: the browser's own GPU, where there is one")
    p.add_argument("--browser-flag", action="append", default=[], metavar="FLAG",
                   help="one more Chromium flag (repeatable), e.g. --browser-flag=--use-angle=vulkan")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds for a page's first frame")
    p.add_argument("--keep-pages", default=None, help="folder to keep the pages in")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    for name in ("frames", "warmup", "min_frames", "width", "height"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if min(args.sizes) < 1:
        p.error(f"--sizes must be positive, got {args.sizes}")
    info = machine()
    driver, profile, chrome, flags = start_browser(args.width, args.height, args.gpu, args.timeout,
                                                   args.browser_flag)
    folder = args.keep_pages or tempfile.mkdtemp(prefix="hivox-bench-pages-")
    os.makedirs(folder, exist_ok=True)
    results = []
    jit_s = None
    try:
        binfo = browser_info(driver, chrome)
        if not binfo.get("webgl2"):
            sys.exit("this chromium offers no WebGL2")
        renderer = binfo["unmasked_renderer"] or binfo["renderer"] or ""
        if args.gpu and "swiftshader" in renderer.lower():
            print("warning: --gpu, but the browser renders with SwiftShader (no GPU it will use); "
                  "try --browser-flag=--use-angle=vulkan or --browser-flag=--use-angle=gl", flush=True)
        print(f"hivox {hivox.__version__} viewer benchmark on {info['cpu']} ({info['cores']} cores); "
              f"{binfo['chromium']}; GL renderer: {renderer}; "
              f"canvas {args.width}x{args.height}", flush=True)
        # JIT compile (voxelize, the page's camera and counts, and the octree a
        # coarser level needs) on a small grid first, excluded
        t0 = time.perf_counter()
        small = scene_grid(scene_mesh("knot"), 16)
        write_page(small, os.path.join(folder, "warmup.html"))
        write_page(small, os.path.join(folder, "warmup.html"), max_bytes=texture_bytes((8, 8, 8)))
        jit_s = time.perf_counter() - t0
        print(f"JIT warm-up (first voxelize and page in this process): {jit_s:.2f} s", flush=True)
        for name in args.scenes:
            mesh = scene_mesh(name)
            print(f"{name}: {len(mesh[1]) if mesh else 0} triangles", flush=True)
            for res in args.sizes:
                grid = scene_grid(mesh, res)
                path = os.path.join(folder, f"{name}_{res}.html")
                t0 = time.perf_counter()
                write_page(grid, path, title=f"{name} {res}^3")
                build_s = time.perf_counter() - t0
                with open(path, encoding="utf-8") as fh:
                    meta = page_meta(fh.read())
                first_s, _ = open_page(driver, path, args.timeout)
                warm, times = time_case(driver, args.width, args.height, args.frames, args.warmup,
                                        args.budget, args.min_frames)
                page = driver.execute_script("return window.hivoxViewer.info()")
                med = statistics.median(times)
                row = dict(scene=name, resolution=res, shape=list(grid.shape), voxels=int(grid.count()),
                           level=meta["level"], shown_shape=meta["grid"]["shape"],
                           notice=meta["notice"], page_bytes=os.path.getsize(path),
                           texture_bytes=meta["texture_bytes"], build_ms=build_s * 1e3,
                           first_frame_s=first_s, width=page["width"], height=page["height"],
                           warmup_ms=warm, frames=len(times), median_ms=med,
                           p90_ms=percentile(times, 90), fps=1e3 / med, frame_ms=times,
                           loadavg=list(os.getloadavg()))
                results.append(row)
                lvl = f", level {row['level']}" if row["level"] else ""
                print(f"  {name:>7s} {res:4d}^3  median {med:9.2f} ms  p90 {row['p90_ms']:9.2f} ms  "
                      f"{row['fps']:7.2f} fps  ({len(times)} frames; page {row['page_bytes']:,} B built in "
                      f"{row['build_ms']:.0f} ms{lvl}; ready after {first_s:.1f} s)", flush=True)
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        if not args.keep_pages:
            shutil.rmtree(folder, ignore_errors=True)
    if args.json:
        write_json(args.json, dict(machine=info, browser=binfo, flags=flags, gpu_flag=args.gpu,
                                   canvas=[args.width, args.height], warmup=args.warmup,
                                   orbit_deg_per_frame=1.0, jit_warmup_s=jit_s, results=results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
