"""The ``hivox`` command line through ``main(argv)`` (and once as a
subprocess): batches with failures, resuming, formats, info, convert,
pictures, help and exit codes."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

import hivox
from hivox.cli import COMMANDS, EXAMPLES, main

trimesh = pytest.importorskip("trimesh")


@pytest.fixture
def meshes(tmp_path):
    d = tmp_path / "models"
    (d / "sub").mkdir(parents=True)
    trimesh.creation.box((1.0, 2.0, 0.5)).export(d / "box.obj")
    trimesh.creation.icosphere(subdivisions=1).export(d / "sub" / "ball.stl")
    (d / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")          # face indices out of range
    (d / "notes.txt").write_text("not a mesh")
    return d


def test_voxelize_scene_prints_one_line(tmp_path, capsys):
    out = tmp_path / "knot.npz"
    assert main(["voxelize", "--scene", "knot", "-r", "16", "-o", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    assert re.match(r"knot: 16x16x16 conservative grid, \d+ voxels set; load [\d.]+ m?s, voxelize "
                    r"[\d.]+ m?s( \(\+ [\d.]+ s (compiling|loading compiled) kernels\))?, write "
                    r"[\d.]+ m?s -> .*knot\.npz$", lines[0])
    assert "JIT compile included" not in lines[0]
    g = hivox.load(out)
    assert g.shape == (16, 16, 16) and g.count() > 0


def test_batch_over_a_folder_reports_failures_and_goes_on(meshes, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["voxelize", str(meshes), "--out-dir", str(out), "--format", "binvox", "-r", "8",
                 "--no-progress"])
    assert code == 1                                   # one input failed
    io = capsys.readouterr()
    assert sorted(os.listdir(out)) == ["box.binvox", "sub"]
    assert os.listdir(out / "sub") == ["ball.binvox"]  # folder layout mirrored
    assert hivox.load(out / "box.binvox").shape == (8, 8, 8)
    assert "3 inputs: 2 written, 0 skipped, 1 failed" in io.out
    failed = [line for line in io.err.splitlines() if "broken.obj" in line]
    assert len(failed) == 1 and "broken.obj: FAILED" in failed[0]     # said once
    assert re.search(r"\[\d/3\] ", io.out)             # plain progress lines without a bar

    # resuming: finished outputs are skipped, the broken input fails again
    code = main(["voxelize", str(meshes), "--out-dir", str(out), "--format", "binvox", "-r", "8",
                 "--skip-existing"])
    io = capsys.readouterr()
    assert code == 1 and "3 inputs: 0 written, 2 skipped, 1 failed" in io.out


def test_glob_inputs_any_format_and_options(meshes, tmp_path, capsys):
    out = tmp_path / "vox"
    code = main(["voxelize", str(meshes / "**" / "*.stl"), str(meshes / "box.obj"), "--out-dir",
                 str(out), "--format", "ply", "--pitch", "0.25", "-m", "paper"])
    assert code == 0
    assert sorted(os.listdir(out)) == ["ball.ply", "box.ply"]
    box = hivox.load(out / "box.ply")
    np.testing.assert_allclose(box.pitch, 0.25)
    assert box.shape == (4, 8, 2)
    assert "2 inputs: 2 written" in capsys.readouterr().out
    code = main(["voxelize", str(meshes / "box.obj"), "-o", str(tmp_path / "b.npz"),
                 "--bounds", "-1", "-1", "-1", "1", "1", "1", "-r", "4", "8", "2"])
    assert code == 0
    g = hivox.load(tmp_path / "b.npz")
    assert g.shape == (4, 8, 2)
    np.testing.assert_allclose(g.bounds, [[-1, -1, -1], [1, 1, 1]])


def test_unmatched_pattern_and_missing_file_are_per_input_failures(tmp_path, capsys):
    code = main(["voxelize", str(tmp_path / "*.obj"), str(tmp_path / "nope.obj"), "--out-dir",
                 str(tmp_path), "--no-progress"])
    io = capsys.readouterr()
    assert code == 1
    assert "no file matches" in io.err and "no such file" in io.err


@pytest.mark.parametrize("argv, message", [
    (["voxelize", "a.obj", "b.obj", "-o", "x.npz"], "one output file"),
    (["voxelize", "a.obj"], "-o OUT"),
    (["voxelize"], "at least one INPUT"),
    (["voxelize", "a.obj", "-o", "x.unknown"], "extension"),
    (["voxelize", "a.obj", "--out-dir", "d", "--format", "gif"], "`format` must be one of"),
    (["voxelize", "a.obj", "-o", "x.npz", "-r", "1", "2"], "`--resolution` takes 1 or 3"),
    (["voxelize", "a.obj", "-o", "x.npz", "-r", "0"], "`--resolution` must be positive, got 0"),
    (["voxelize", "a.obj", "-o", "x.npz", "--pitch", "-1"], "`--pitch` must be positive"),
    (["voxelize", "a.obj", "-o", "x.npz", "-r", "4", "--pitch", "1"], "not both"),
    (["voxelize", "a.obj", "-o", "x.npz", "--device", "tpu"], "`--device` must be"),
    (["voxelize", "a.obj", "-o", "x.npz", "--device", "gl", "--fill", "flood"], "solid fill"),
    (["voxelize", "a.obj", "-o", "x.npz", "--bounds", "0", "0", "0", "-1", "1", "1"],
     "`--bounds`"),
    (["render", "a.npz", "-o", "a.png", "--size", "1", "2", "3"], "`--size` takes 1 or 2"),
    (["render", "a.npz", "-o", "a.png", "--size", "0"], "`--size` must be from 1"),
    (["render", "a.npz", "-o", "a.jpg"], "`--output` must name a .png"),
    (["render", "a.npz", "-o", "a.png", "--ao", "--ao-rays", "0"], "`--ao-rays`"),
    (["slices", "a.npz", "-o", "a.png", "--count", "0"], "`--count` must be positive"),
    (["shadows", "--scene", "knot", "-o", "a.png", "--spp", "0"], "`--spp` must be from 1"),
    (["shadows", "--scene", "knot", "-o", "a.png", "-r", "0"], "`--resolution`"),
    (["convert", "a.npz", "b.gif"], "extension"),
    (["repair", "a.obj", "b.obj", "--close", "2", "--fill", "vote"], "`--close`"),
])
def test_usage_errors(argv, message, capsys):
    """Exit 2, the command's own usage line, the error once; no input is read
    (none of these files exists)."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err
    assert err.startswith(f"usage: hivox {argv[0]} ")
    assert err.count("error:") == 1


def test_info_convert_render_slices(tmp_path, capsys):
    rng = np.random.default_rng(5)
    g = hivox.BitGrid.from_dense(rng.random((12, 12, 12)) < 0.2, origin=(1, 2, 3), pitch=0.5)
    hivox.save(g, tmp_path / "g.npz")
    assert main(["convert", str(tmp_path / "g.npz"), str(tmp_path / "g.binvox")]) == 0
    assert main(["convert", str(tmp_path / "g.binvox"), str(tmp_path / "g.vox")]) == 0
    assert main(["convert", str(tmp_path / "g.vox"), str(tmp_path / "h.npz"), "--origin", "1", "2",
                 "3", "--pitch", "0.5"]) == 0
    assert hivox.load(tmp_path / "h.npz") == g
    capsys.readouterr()
    assert main(["info", str(tmp_path / "g.npz"), str(tmp_path / "g.binvox")]) == 0
    out = capsys.readouterr().out
    assert out.count("shape   12 x 12 x 12") == 2
    assert f"voxels  {g.count()} set of 1728" in out
    assert "levels  5 xy-mip, 5 octree" in out and "memory  " in out
    assert main(["render", str(tmp_path / "g.binvox"), "-o", str(tmp_path / "v.png"), "--size",
                 "64", "48", "--method", "project", "--azimuth", "10", "--elevation", "40"]) == 0
    assert main(["slices", str(tmp_path / "g.npz"), "-o", str(tmp_path / "s.png"), "--count",
                 "4", "--axis", "x"]) == 0
    for name in ("v.png", "s.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if pytest.importorskip("PIL"):
        from PIL import Image
        assert Image.open(tmp_path / "v.png").size == (64, 48)


def test_command_errors_exit_1(tmp_path, capsys):
    (tmp_path / "bad.binvox").write_bytes(b"#binvox 9\n")
    assert main(["info", str(tmp_path / "bad.binvox")]) == 1
    assert "unsupported binvox version" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "missing.npz"), str(tmp_path / "x.npz")]) == 1
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("command", list(EXAMPLES))
def test_help_shows_an_example(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "example" in out and f"hivox {command}" in out


def test_every_command_has_a_handler():
    import argparse
    sub = argparse.ArgumentParser().add_subparsers()
    for add in COMMANDS:
        add(sub)
    for name, p in sub.choices.items():
        assert callable(p.get_default("func")), name


def test_as_a_subprocess(tmp_path):
    g = hivox.BitGrid.from_dense(np.eye(4, dtype=bool)[:, :, None] * np.ones(4, bool))
    hivox.save(g, tmp_path / "g.npz")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [os.path.join(os.path.dirname(__file__), "..", "src"), os.environ.get("PYTHONPATH", "")]))
    run = subprocess.run([sys.executable, "-m", "hivox.cli", "convert", str(tmp_path / "g.npz"),
                          str(tmp_path / "g.binvox")], capture_output=True, text=True, env=env,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert "g.npz -> " in run.stdout
    assert hivox.load(tmp_path / "g.binvox") == g
    run = subprocess.run([sys.executable, "-m", "hivox.cli", "convert", str(tmp_path / "nope.npz"),
                          str(tmp_path / "x.binvox")], capture_output=True, text=True, env=env,
                         timeout=120)
    assert run.returncode == 1 and "no such file" in run.stderr
