"""The command line as a user meets it, through real ``hivox`` processes:
the first-run compile notice and the on-disk cache, ``--version``, usage
errors (exit 2, the command's usage, said once, before any input is read),
errors said once, honest timings, ``--fill``, ``--up``, warnings where a
result is doubtful, outputs that never replace inputs, empty mesh files,
and the temporary files of killed or interrupted writes.

Subprocesses are slow to start and a first run compiles kernels, so one
session-wide first run (:func:`first_run`) fills a fresh on-disk JIT cache
that the other subprocess tests load from (the cache folder is keyed on the
sources, so it cannot be stale within a session).
"""

import glob
import os
import re
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest

import hivox
from hivox import cli
from hivox.io import atomic
from hivox.cli import main

trimesh = pytest.importorskip("trimesh")

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")
NOTICE = "hivox: compiling"


def environment(**extra):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
               HIVOX_JIT_CACHE="0")
    env.update(extra)
    return env


def hivox_cli(*args, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "hivox.cli", *map(str, args)],
                          capture_output=True, text=True, env=env or environment(),
                          timeout=timeout)


def knot_file(path, drop=0):
    """A small knot as an OBJ file; ``drop`` faces removed make it open."""
    v, f = hivox.scenes.knot(segments=24, sides=6)
    trimesh.Trimesh(v, f[drop:], process=False).export(path)
    return path


def temporaries(path):
    folder, name = os.path.split(str(path))
    return sorted(glob.glob(os.path.join(folder, "." + name + ".*.tmp")))


@pytest.fixture(scope="session")
def first_run(tmp_path_factory):
    """A real first run: an OPEN knot voxelized with --fill vote into a
    fresh on-disk cache (its kernels are compiled and saved there)."""
    d = tmp_path_factory.mktemp("first_run")
    env = environment(HIVOX_JIT_CACHE="1", HIVOX_CACHE_DIR=str(d / "cache"))
    mesh = knot_file(d / "open_knot.obj", drop=3)
    argv = ["voxelize", mesh, "--fill", "vote", "-r", "12", "-o", d / "open.npz"]
    return types.SimpleNamespace(env=env, argv=argv, result=hivox_cli(*argv, env=env), dir=d)


# ------------------------------------------------------------------ the first five minutes

def test_first_run_says_once_that_it_compiles_then_the_cache_is_silent(first_run):
    r = first_run.result
    assert r.returncode == 0, r.stderr
    notices = [line for line in r.stderr.splitlines() if line.startswith(NOTICE)]
    assert len(notices) == 1, r.stderr
    assert "CPU kernels of the voxelizer" in notices[0] and "cached afterwards" in notices[0]
    assert "hivox warmup" in notices[0]
    # timings apart: load, voxelize (the compile reported beside it), write
    assert re.search(r"; load [\d.]+ m?s, voxelize [\d.]+ m?s \(\+ [\d.]+ s compiling kernels\), "
                     r"write [\d.]+ m?s -> ", r.stdout), r.stdout
    assert "JIT compile included" not in r.stdout
    again = hivox_cli(*first_run.argv, env=first_run.env)
    assert again.returncode == 0, again.stderr
    assert NOTICE not in again.stderr
    assert "compiling kernels" not in again.stdout


def test_the_notice_is_one_line_per_process_and_can_be_turned_off(tmp_path):
    """Two uncached compiles in one process: one notice; none with
    HIVOX_COMPILE_NOTICE=0; none when the kernels come from the cache."""
    (tmp_path / "probe.py").write_text(
        "from hivox._jit import jit\n"
        "@jit\ndef one(x):\n    return x + 1\n"
        "@jit\ndef two(x):\n    return one(x) * 2\n")
    code = ("import importlib.util, sys\n"       # two tiny kernels, as a module of hivox's
            "spec = importlib.util.spec_from_file_location('hivox.probe', 'probe.py')\n"
            "probe = sys.modules['hivox.probe'] = importlib.util.module_from_spec(spec)\n"
            "spec.loader.exec_module(probe)\n"
            "print(probe.two(1), probe.one(2.5))\n")

    def run(**env):
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           env=environment(**env), timeout=300, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["4", "3.5"]
        return r.stderr

    err = run()
    assert err.count(NOTICE) == 1 and "HIVOX_JIT_CACHE=0" in err
    assert NOTICE not in run(HIVOX_COMPILE_NOTICE="0")
    cached = dict(HIVOX_JIT_CACHE="1", HIVOX_CACHE_DIR=str(tmp_path / "cache"))
    assert run(**cached).count(NOTICE) == 1
    assert NOTICE not in run(**cached)


def test_version():
    r = hivox_cli("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"hivox {hivox.__version__}"


def test_warmup_reports_each_family(first_run):
    r = hivox_cli("warmup", "--family", "voxelizer", env=first_run.env)
    assert r.returncode == 0, r.stderr
    assert re.search(r"^cpu  voxelizer .* [\d.]+ s \((CPU functions loaded from the cache|\d+ "
                     r"CPU functions compiled in [\d.]+ s)\)$", r.stdout, re.M), r.stdout
    assert "cached in" in r.stdout and NOTICE not in r.stderr
    r = hivox_cli("warmup", "--device", "all", "--family", "voxelizer", env=first_run.env)
    assert r.returncode == 0, r.stderr
    for device in ("cpu", "cuda", "gl"):              # run, or skipped with the reason
        assert re.search(rf"^{device} ", r.stdout, re.M), r.stdout
    r = hivox_cli("warmup", "--family", "nope")
    assert r.returncode == 2 and "`--family` must be one of" in r.stderr


# ------------------------------------------------------------------ usage and errors

def test_usage_errors_show_the_command_usage_once_before_any_input_is_read(tmp_path):
    r = hivox_cli("voxelize", tmp_path / "x.obj")
    assert r.returncode == 2
    assert r.stderr.startswith("usage: hivox voxelize ")
    assert r.stderr.count("error:") == 1 and "-o OUT" in r.stderr
    # a bad value with two (missing) inputs: reported once, and no input was read
    r = hivox_cli("voxelize", tmp_path / "a.obj", tmp_path / "b.obj", "--out-dir", tmp_path,
                  "-r", "0")
    assert r.returncode == 2
    assert r.stderr.count("`--resolution` must be positive, got 0") == 1
    assert "no such file" not in r.stderr + r.stdout


def test_a_failure_is_said_once(tmp_path):
    r = hivox_cli("voxelize", tmp_path / "missing.obj", "-o", tmp_path / "x.npz")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        f"hivox voxelize: error: {tmp_path / 'missing.obj'}: no such file"]
    assert not (tmp_path / "x.npz").exists()


def test_an_empty_mesh_file_is_an_error(tmp_path):
    (tmp_path / "e.obj").write_bytes(b"")
    r = hivox_cli("voxelize", tmp_path / "e.obj", "-o", tmp_path / "e.npz")
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "e.obj: the mesh file holds no triangles" in lines[0], r.stderr
    assert lines[0].count("e.obj") == 1, r.stderr         # the file named once
    assert not (tmp_path / "e.npz").exists()


# ------------------------------------------------------------------ outputs never replace inputs

def test_outputs_never_replace_inputs(tmp_path):
    mesh = knot_file(tmp_path / "s.obj")
    before = mesh.read_bytes()
    r = hivox_cli("voxelize", mesh, "-o", mesh, "-r", "8")
    assert r.returncode == 2 and "is the input" in r.stderr and "usage: hivox voxelize" in r.stderr
    folder = tmp_path / "meshes"
    folder.mkdir()
    knot_file(folder / "a.obj")
    knot_file(folder / "b.obj", drop=1)
    saved = {p: p.read_bytes() for p in folder.iterdir()}
    r = hivox_cli("voxelize", folder, "--out-dir", folder, "--format", "obj", "-r", "8")
    assert r.returncode == 2 and "is the input" in r.stderr
    assert {p: p.read_bytes() for p in folder.iterdir()} == saved
    assert mesh.read_bytes() == before

    # the same refusal from every writer, also through another spelling or a link
    g = hivox.BitGrid.from_dense(np.eye(4, dtype=bool)[:, :, None] * np.ones(4, bool))
    hivox.save(g, tmp_path / "g.npz")
    (tmp_path / "sub").mkdir()
    os.symlink(tmp_path / "g.npz", tmp_path / "g.png")
    os.symlink(mesh, tmp_path / "s.png")
    for argv in (["convert", tmp_path / "g.npz", tmp_path / "sub" / ".." / "g.npz"],
                 ["render", tmp_path / "g.npz", "-o", tmp_path / "g.png"],
                 ["slices", tmp_path / "g.npz", "-o", tmp_path / "g.png"],
                 ["shadows", mesh, "-o", tmp_path / "s.png"],
                 ["repair", mesh, tmp_path / "sub" / ".." / "s.obj"]):
        assert main([str(a) for a in argv]) == 2, argv
    assert mesh.read_bytes() == before and hivox.load(tmp_path / "g.npz") == g


# ------------------------------------------------------------------ temporaries of killed writes

STALLED_WRITER = """
import os, signal, sys, time
# Ctrl-C raises KeyboardInterrupt here even where SIGINT came in ignored
# (a test run started as a background job passes SIG_IGN on)
signal.signal(signal.SIGINT, signal.default_int_handler)
def stall(fd):          # the bytes are written, the rename is not done yet
    print("writing", flush=True)
    time.sleep(600)
os.fsync = stall
from hivox.cli import main
sys.exit(main(sys.argv[1:]))
"""


def stalled_write(tmp_path, *argv):
    """A real ``hivox`` process stopped in the middle of an atomic write."""
    script = tmp_path / "stalled_writer.py"
    script.write_text(STALLED_WRITER)
    p = subprocess.Popen([sys.executable, str(script), *map(str, argv)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=environment())
    line = p.stdout.readline()
    assert line.strip() == "writing", p.stderr.read()
    return p


def test_stale_temporaries_of_killed_writes_go_live_ones_stay(tmp_path):
    g = hivox.BitGrid.from_dense(np.arange(5 * 6 * 40).reshape(5, 6, 40) % 7 == 0)
    src, out = tmp_path / "g.npz", tmp_path / "out.npz"
    hivox.save(g, src)
    live = stalled_write(tmp_path, "convert", src, out)    # a concurrent writer, still running
    (live_tmp,) = temporaries(out)
    dead = stalled_write(tmp_path, "convert", src, out)
    dead.kill()                                            # SIGKILL: nothing cleans up
    dead.wait()
    assert len(temporaries(out)) == 2
    try:
        r = hivox_cli("convert", src, out)
        assert r.returncode == 0, r.stderr
        assert hivox.load(out) == g
        assert temporaries(out) == [live_tmp]              # the dead one's went, the live one's not
        live.send_signal(signal.SIGINT)                    # Ctrl-C: it removes its own
        assert live.wait(timeout=60) == 130
        assert temporaries(out) == []
    finally:
        live.kill()
    term = stalled_write(tmp_path, "convert", src, out)
    term.terminate()                                       # SIGTERM: the same cleanup
    assert term.wait(timeout=60) == 143
    assert temporaries(out) == []
    assert hivox.load(out) == g


def test_skip_existing_removes_the_stale_temporaries_of_what_it_skips(tmp_path):
    g = hivox.BitGrid.from_dense(np.ones((4, 4, 4), bool))
    meshes, vox = tmp_path / "meshes", tmp_path / "vox"
    meshes.mkdir()
    vox.mkdir()
    knot_file(meshes / "box.obj")
    hivox.save(g, tmp_path / "g.npz")
    hivox.save(g, vox / "box.npz")
    dead = stalled_write(tmp_path, "convert", tmp_path / "g.npz", vox / "box.npz")
    dead.kill()
    dead.wait()
    assert len(temporaries(vox / "box.npz")) == 1
    r = hivox_cli("voxelize", meshes, "--out-dir", vox, "--skip-existing", "-r", "8")
    assert r.returncode == 0, r.stderr
    assert "skipped" in r.stdout and temporaries(vox / "box.npz") == []


def test_the_stale_rule_where_writers_cannot_be_seen(tmp_path, monkeypatch):
    """Without /proc (or for another user's files) only the age decides; a
    temporary that a process holds open is never removed; other names and
    other outputs' temporaries are left alone."""
    out = tmp_path / "x.npz"
    old, recent = tmp_path / ".x.npz.abcd1234.tmp", tmp_path / ".x.npz.efgh5678.tmp"
    others = [tmp_path / ".x.npz.abc.tmp", tmp_path / ".y.npz.abcd1234.tmp",
              tmp_path / ".x.npz.x.abcd1234.tmp"]
    for p in [old, recent, *others]:
        p.write_bytes(b"partial")
    hour_ago = time.time() - atomic.STALE_SECONDS - 60
    os.utime(old, (hour_ago, hour_ago))
    monkeypatch.setattr(atomic, "_open_files", lambda uid: None)
    assert atomic.remove_stale_temporaries([out]) == [str(old)]
    assert recent.exists() and all(p.exists() for p in others)
    monkeypatch.undo()
    if not os.path.isdir("/proc/self/fd"):
        return
    os.utime(recent, (hour_ago, hour_ago))
    with open(recent, "rb"):                                # held open: a live writer's
        assert atomic.remove_stale_temporaries([out]) == []
    assert atomic.remove_stale_temporaries([out]) == [str(recent)]


# ------------------------------------------------------------------ warnings where results are doubtful

def test_vote_fill_of_an_open_mesh_warns_once(first_run):
    r = first_run.result
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "warning:" in line]
    assert len(warned) == 1, r.stderr
    assert "open_knot.obj: warning: the mesh is not watertight" in warned[0]
    assert "fill='vote' is wrong where two" in warned[0]
    assert "vote fill grid" in r.stdout and hivox.load(first_run.dir / "open.npz").count() > 0
    closed = knot_file(first_run.dir / "closed_knot.obj")
    r = hivox_cli("voxelize", closed, "--fill", "vote", "-r", "12", "-o",
                  first_run.dir / "closed.npz", env=first_run.env)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


def test_repair_warns_when_the_closing_leaves_holes_open(first_run, tmp_path):
    from ref_apps import torus
    v, f = torus(1.0, 0.4, 48, 24)
    near = np.linalg.norm(v[f].mean(axis=1) - [1.4, 0.0, 0.0], axis=1) < 0.22
    broken = tmp_path / "holed.obj"
    trimesh.Trimesh(v, f[~near], process=False).export(broken)   # a hole about 7 voxels wide
    r = hivox_cli("repair", broken, tmp_path / "a.obj", "-r", "48", "--close", "2",
                  env=first_run.env)
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "warning:" in line]
    assert len(warned) == 1, r.stderr
    assert re.search(r"hivox repair: warning: close=2 enclosed \d+ interior voxels, only \d+ % "
                     r"of the \d+ that a parity vote", warned[0]), warned[0]
    r = hivox_cli("repair", broken, tmp_path / "b.obj", "-r", "48", "--close", "4",
                  env=first_run.env)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


# ------------------------------------------------------------------ which way is up

def test_default_up_per_source(tmp_path):
    assert [cli.default_up(s) for s in ("knot", None, "a.npz", "a.binvox", "a.vox")] == ["z"] * 5
    assert [cli.default_up(s) for s in ("a.obj", "a.glb", "a.gltf", "a.ply", "a.stl", "a.off")] \
        == ["y"] * 6
    assert cli.default_up("a.3mf") == "z"
    (tmp_path / "z.dae").write_text("<COLLADA><asset><up_axis>Z_UP</up_axis></asset></COLLADA>")
    (tmp_path / "y.dae").write_text("<COLLADA><asset></asset></COLLADA>")
    assert cli.default_up(tmp_path / "z.dae") == "z" and cli.default_up(tmp_path / "y.dae") == "y"


def ell():
    """An L of voxels, different seen from every side."""
    a = np.zeros((6, 4, 8), bool)
    a[:, 0, 0] = True
    a[0, :, 0] = True
    a[0, 0, :] = True
    return hivox.BitGrid.from_dense(a, origin=(1, 2, 3), pitch=0.5)


def read_png(path):
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB"))


def test_render_and_slices_draw_the_up_axis_upward(tmp_path, capsys):
    pytest.importorskip("PIL")
    g = ell()
    hivox.save(g, tmp_path / "l.npz")
    assert hivox.render is hivox.rendering.preview.render
    assert hivox.slices is hivox.rendering.preview.slices
    assert hivox.render_grid_ao is hivox.rendering.ao.render_grid_ao
    z_up = hivox.render(g, size=48, method="project")
    y_up = hivox.render(g, size=48, method="project", up="y")
    assert not np.array_equal(z_up, y_up)
    for up, expected in ((None, z_up), ("y", y_up)):
        argv = ["render", str(tmp_path / "l.npz"), "-o", str(tmp_path / "l.png"), "--size", "48",
                "--method", "project"] + (["--up", up] if up else [])
        assert main(argv) == 0
        np.testing.assert_array_equal(read_png(tmp_path / "l.png"), expected)
        assert f"{up or 'z'} up; load " in capsys.readouterr().out

    # slices across y: z up (x right) with up="z"; z right (x up) without
    col = np.zeros((4, 1, 8), bool)
    col[0, 0, :] = True                          # a line along z at x = 0
    line = hivox.BitGrid.from_dense(col)

    def dark_box(img):
        ys, xs = np.nonzero(np.all(img == (38, 58, 110), axis=2))
        return ys.max() - ys.min() + 1, xs.max() - xs.min() + 1

    tall, wide = dark_box(hivox.slices(line, axis="y", up="z", count=1, labels=False))
    assert tall > wide                           # the z line stands upright
    tall, wide = dark_box(hivox.slices(line, axis="y", count=1, labels=False))
    assert wide > tall                           # right-handed default: z to the right
    hivox.save(line, tmp_path / "line.npz")
    assert main(["slices", str(tmp_path / "line.npz"), "-o", str(tmp_path / "s.png"), "--axis",
                 "y", "--count", "1"]) == 0     # the CLI default for grid files: z up
    np.testing.assert_array_equal(read_png(tmp_path / "s.png"),
                                  hivox.slices(line, axis="y", up="z", count=1))


def test_shadows_orbit_the_up_axis_of_the_source(first_run, tmp_path):
    pytest.importorskip("PIL")
    from hivox.rendering.shadows import _ground_quad
    bounds = np.array([[0.0, -1.0, 2.0], [1.0, 3.0, 4.0]])
    v, f = _ground_quad(bounds, "y")
    assert np.ptp(v[:, 1]) == 0 and v[0, 1] < bounds[0, 1]          # across y, under it
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(n[:, 1] > 0) and np.allclose(n[:, [0, 2]], 0)     # facing up
    mesh = knot_file(tmp_path / "k.obj")
    small = ["-r", "8", "--spp", "1", "--size", "16", "12", "--no-progress"]
    r = hivox_cli("shadows", mesh, "-o", tmp_path / "y.png", *small, env=first_run.env)
    assert r.returncode == 0, r.stderr
    assert ", y up:" in r.stdout                                     # a mesh file: y-up
    r = hivox_cli("shadows", mesh, "-o", tmp_path / "z.png", "--up", "z", *small,
                  env=first_run.env)
    assert r.returncode == 0 and ", z up:" in r.stdout, r.stderr
    assert not np.array_equal(read_png(tmp_path / "y.png"), read_png(tmp_path / "z.png"))


# ------------------------------------------------------------------ other tools' lattices

def test_lattice_flag_gives_the_api_grid(first_run):
    """``--lattice open3d --pitch h`` writes exactly ``hivox.voxelize(...,
    pitch=h, lattice="open3d")``; without --pitch it is a usage error; the
    flag's choices are the library's lattices."""
    from hivox._inputs import LATTICES
    assert cli.LATTICE_NAMES == LATTICES
    mesh = knot_file(first_run.dir / "lattice_knot.obj")
    for lattice in ("open3d", "trimesh"):
        out = first_run.dir / f"{lattice}.npz"
        r = hivox_cli("voxelize", mesh, "--pitch", "0.17", "--lattice", lattice, "-o", out,
                      env=first_run.env)
        assert r.returncode == 0, r.stderr
        from hivox.io.mesh import load_mesh
        v, f = load_mesh(mesh)
        assert hivox.load(out) == hivox.voxelize(v, f, pitch=0.17, lattice=lattice)
    r = hivox_cli("voxelize", mesh, "-r", "12", "--lattice", "open3d", "-o",
                  first_run.dir / "x.npz", env=first_run.env)
    assert r.returncode == 2 and "`--lattice open3d` needs `--pitch`" in r.stderr, r.stderr
    assert not (first_run.dir / "x.npz").exists()
