"""The core commands: ``hivox voxelize`` (built-in scene -> .npz) and
``hivox info``, through ``hivox.cli.main`` and once as a real subprocess;
and the .npz round trip they rely on."""

import os
import subprocess
import sys

import numpy as np
import pytest

import hivox
from hivox import BitGrid
from hivox.cli import main
from hivox.io.npz import load_npz, save_npz

import reference as ref

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")


def test_voxelize_scene_then_info(tmp_path, capsys):
    out = tmp_path / "x.npz"
    assert main(["voxelize", "--scene", "knot", "-r", "32", "-o", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "32x32x32" in printed and "voxels set" in printed and str(out) in printed
    g = load_npz(out)
    v, f = hivox.scenes.knot()
    assert g == hivox.voxelize(v, f, resolution=32)
    assert f"{g.count()} voxels set" in printed
    assert main(["info", str(out)]) == 0
    info = capsys.readouterr().out
    assert "32 x 32 x 32" in info and f"voxels  {g.count()} set of 32768" in info
    assert "levels  6 xy-mip, 6 octree" in info


def test_voxelize_file_with_options(tmp_path, capsys):
    trimesh = pytest.importorskip("trimesh")
    mesh = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=2).export(mesh)
    out = tmp_path / "ball.npz"
    assert main(["voxelize", str(mesh), "-r", "12", "10", "40", "-m", "paper", "-o", str(out),
                 "--no-progress"]) == 0
    g = load_npz(out)
    assert g.shape == (12, 10, 40)
    assert g == hivox.voxelize(mesh, resolution=(12, 10, 40), method="paper")
    capsys.readouterr()


def test_cli_errors(tmp_path, capsys):
    out = tmp_path / "x.npz"
    assert main(["voxelize", str(tmp_path / "missing.obj"), "-o", str(out), "--no-progress"]) != 0
    assert not out.exists()
    assert main(["voxelize", "--scene", "spheres", "-r", "0", "-o", str(out), "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "resolution" in err
    assert not out.exists()
    assert main(["info", str(tmp_path / "nothing.npz")]) != 0


def test_as_a_subprocess(tmp_path):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
               HIVOX_JIT_CACHE="0")
    out = tmp_path / "x.npz"
    r = subprocess.run([sys.executable, "-m", "hivox.cli", "voxelize", "--scene", "knot", "-r", "32",
                        "-o", str(out), "--no-progress"], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert "32x32x32" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hivox.cli", "info", str(out)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "32 x 32 x 32" in r.stdout
    v, f = hivox.scenes.knot()
    assert load_npz(out) == hivox.voxelize(v, f, resolution=32)


# --------------------------------------------------------------------- npz

@pytest.mark.parametrize("shape", [(1, 1, 1), (3, 4, 33), (5, 2, 64), (2, 3, 97)])
def test_npz_round_trip(tmp_path, shape):
    rng = np.random.default_rng(sum(shape))
    g = BitGrid.from_dense(rng.random(shape) < 0.4, origin=(-1.5, 2.0, 0.25), pitch=(0.5, 0.25, 2.0))
    for compress in (True, False):
        path = tmp_path / f"g{compress}.npz"
        save_npz(g, path, compress=compress)
        h = load_npz(path)
        assert h == g and h.words.dtype == np.uint32 and h.words.flags.c_contiguous
        ref.dense(h)
        np.testing.assert_array_equal(h.origin, g.origin)
        np.testing.assert_array_equal(h.pitch, g.pitch)


def test_npz_rejects_corrupt_files(tmp_path):
    g = BitGrid.from_dense(np.ones((2, 2, 5), bool))
    path = tmp_path / "bad.npz"
    words = g.words.copy()
    words[0, 0, 0] |= np.uint32(1 << 20)      # a bit past nz = 5
    np.savez(path, words=words, shape=np.array(g.shape), origin=g.origin, pitch=g.pitch,
             format_version=np.int64(1))
    with pytest.raises(ValueError, match="past nz"):
        load_npz(path)
    np.savez(path, words=g.words, shape=np.array(g.shape), origin=g.origin)
    with pytest.raises(ValueError, match="missing"):
        load_npz(path)
    np.savez(path, words=g.words[:, :1], shape=np.array(g.shape), origin=g.origin, pitch=g.pitch,
             format_version=np.int64(1))
    with pytest.raises(ValueError, match="words"):
        load_npz(path)
    path.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        load_npz(path)
