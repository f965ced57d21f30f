"""The application examples run headless at a tiny size (CI)."""

import importlib.util
import os

import numpy as np
import trimesh

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "examples")


def load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(EXAMPLES, name + ".py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fluid_obstacles_writes_frames_and_the_obstacle_moves(tmp_path):
    fluid = load("fluid_obstacles")
    out = tmp_path / "frames"
    images = fluid.run(frames=3, size=24, out=str(out), iterations=5, quiet=True)
    assert sorted(os.listdir(out)) == [f"frame_{k:04d}.png" for k in range(3)]
    assert images[0].shape == (24, 24, 3)
    obstacle = [np.all(im == (242, 140, 51), axis=-1) for im in images]
    assert all(o.any() for o in obstacle) and not np.array_equal(obstacle[0], obstacle[2])
    gif = tmp_path / "fluid.gif"
    assert fluid.main(["--frames", "2", "--size", "16", "--out", str(gif),
                       "--iterations", "2"]) == 0
    assert gif.stat().st_size > 0


def test_csg_example(tmp_path):
    csg = load("csg")
    out, mesh = tmp_path / "csg.png", tmp_path / "diff.obj"
    r = csg.run(resolution=20, out=str(out), mesh=str(mesh), size=24, quiet=True)
    a_or_b, a_and_b = r["knot | sphere"].count(), r["knot & sphere"].count()
    assert a_or_b == r["knot - sphere"].count() + r["sphere - knot"].count() + a_and_b
    assert out.stat().st_size > 0
    assert trimesh.load(mesh, process=False).is_watertight
