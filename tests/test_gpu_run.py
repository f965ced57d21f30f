"""``bench/gpu_run.sh``, the GPU machine's phases, run here with every
program it starts replaced: each ``python bench/SCRIPT.py ARGS`` has its
arguments parsed by the script's own parser (or bound to its ``main``'s
parameters) and is then stopped, so a flag a script does not take, or a
script that moved, is found here and not in a device call, where the minutes
are few.  ``python -m`` commands, ``nvidia-smi``, ``ncu`` and the peer
executable are stand-ins."""

import os
import pathlib
import re
import stat
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
RUN = ROOT / "bench" / "gpu_run.sh"

# the stand-in `python`: a bench script's arguments checked, nothing run
CHECK = r'''
import argparse, importlib.util, inspect, os, sys
log = open(os.environ["GPU_RUN_CHECK_LOG"], "a")
args = sys.argv[1:]
if not args or args[0] in ("-m", "-c"):
    log.write("SKIP " + " ".join(args[:2]) + "\n")
    sys.exit(1 if args[:2] == ["-c", "import xdist"] else 0)
script, rest = args[0], args[1:]
if not os.path.isfile(script):
    log.write(f"BAD {script}: no such script\n")
    sys.exit(0)


class Parsed(Exception):
    pass


real = argparse.ArgumentParser.parse_args


def parse_args(self, argv=None, namespace=None):
    real(self, argv, namespace)
    raise Parsed


argparse.ArgumentParser.parse_args = parse_args
sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
name = os.path.splitext(os.path.basename(script))[0]
spec = importlib.util.spec_from_file_location(name, script)
mod = importlib.util.module_from_spec(spec)
sys.modules[name] = mod
spec.loader.exec_module(mod)
sig = inspect.signature(mod.main)
try:
    if "argv" in sig.parameters:
        mod.main(rest)
        log.write(f"BAD {script}: main() ran past its parser\n")
    else:
        sig.bind(*rest)         # positional mains: the arguments fit its parameters
        log.write(f"OK {script} {' '.join(rest)}\n")
except Parsed:
    log.write(f"OK {script} {' '.join(rest)}\n")
except TypeError as e:
    log.write(f"BAD {script} {' '.join(rest)}: {e}\n")
except SystemExit as e:
    log.write(f"BAD {script} {' '.join(rest)}: the parser exited ({e.code})\n")
'''


def _exe(path, text):
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IEXEC)


def phases():
    """The phases of the script's case statement."""
    body = RUN.read_text()
    return re.findall(r"^  ([a-z_]+)\)", body, re.M)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every phase run once, in a folder holding the bench/ and tests/ folders,
    a stand-in peer executable and stand-in programs first on PATH:
    {phase: the checker's lines}."""
    work = tmp_path_factory.mktemp("gpu_run")
    for d in ("bench", "tests", "src"):
        (work / d).symlink_to(ROOT / d)
    (work / ".peers").mkdir()
    _exe(work / ".peers" / "cuda_voxelizer", "#!/bin/sh\nexit 0\n")
    shim = work / "shim"
    shim.mkdir()
    (shim / "check.py").write_text(CHECK)
    for name in ("python", "python3"):
        _exe(shim / name, f'#!/bin/sh\nexec "{sys.executable}" "{shim / "check.py"}" "$@"\n')
    _exe(shim / "nvidia-smi", "#!/bin/sh\necho 'stand-in GPU, 1 MiB, 0'\n")
    # ncu's own options first, then the program it profiles
    _exe(shim / "ncu", '#!/bin/sh\nwhile [ $# -gt 0 ] && [ "$1" != python ]; do shift; done\n'
                       'exec "$@"\n')
    out = {}
    for p in phases():
        log = work / f"{p}.log"
        log.write_text("")
        env = dict(os.environ, PATH=f"{shim}:{os.environ['PATH']}", OUT=str(work / f"out_{p}"),
                   GPU_RUN_CHECK_LOG=str(log))
        r = subprocess.run(["bash", str(work / "bench" / "gpu_run.sh"), p], cwd=work, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (p, r.stdout[-2000:], r.stderr[-2000:])
        out[p] = log.read_text().splitlines()
    return out


def test_the_phases_are_found_and_named_in_the_docs():
    found = phases()
    assert {"smoke", "tests", "bench", "shadows", "dynamic"} <= set(found)
    head = RUN.read_text().split("set -u")[0]
    unknown = RUN.read_text().split("unknown phase")[1].split("exit 2")[0]
    dev = (ROOT / "DEVELOPERS.md").read_text()
    for p in found:
        assert f"gpu_run.sh {p} " in head, p
        assert re.search(rf"\b{p}\b", unknown), p
        assert f"`{p}`" in dev, p


def test_every_bench_command_of_every_phase_parses(runs):
    bad = [f"{p}: {line}" for p, lines in runs.items() for line in lines
           if line.startswith("BAD")]
    assert not bad, "\n".join(bad)
    # a phase that runs no bench script only runs the test suite and the lint
    for p, lines in runs.items():
        if p not in ("tests", "smoke"):
            assert any(line.startswith("OK") for line in lines), (p, lines)


def test_the_checker_finds_a_flag_no_script_takes(tmp_path):
    log = tmp_path / "check.log"
    shim = tmp_path / "check.py"
    shim.write_text(CHECK)
    env = dict(os.environ, GPU_RUN_CHECK_LOG=str(log))
    for args in (["bench/bench_batch.py", "--gpus", "1", "--device", "cuda"],
                 ["bench/bench_batch.py", "--gpus", "1"],
                 ["bench/profile_voxelize.py", "tree", "1024", "paper", "4", "extra"],
                 ["bench/no_such_script.py"]):
        subprocess.run([sys.executable, str(shim)] + args, cwd=ROOT, env=env, check=True,
                       capture_output=True, timeout=300)
    lines = log.read_text().splitlines()
    assert [line.split()[0] for line in lines] == ["BAD", "OK", "BAD", "BAD"], lines
