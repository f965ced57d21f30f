"""Every tunable of hivox, in one place.

Each tunable is a field of :data:`config`, read once from its environment
variable when hivox is imported (an unparsable value is an error naming the
variable).  Code reads ``config.<field>`` at the point of use; tests and
benchmarks change a value for a block with :func:`override`::

    from hivox._config import config, override
    with override(trace_threads=32, cuda_fast_launch=False):
        ...

One variable is not a tunable but a message to a process: HIVOX_NUM_THREADS,
set by :func:`hivox.batch.local_cpu_cluster` for its workers and read by each
task when it runs (``hivox.scale.batch.limit_threads``).

Fields marked *compile time* are baked into kernels when those are first
compiled (block sizes that size shared arrays, register caps): set them
through the environment, or override them before the first call that
compiles the kernels.  Kernels that take such a value as a specialization
key (noted per field) are recompiled for a new value.
"""

import contextlib
import dataclasses
import os
import threading


def _int(name, default):
    value = os.environ.get(name, "")
    if value == "":
        return default
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"environment variable {name} must be an integer, got {value!r}") from None


def _flag(name, default):
    value = os.environ.get(name, "")
    if value == "":
        return default
    return value not in ("0", "false", "False", "no", "off")


@dataclasses.dataclass
class Config:
    # ---- the JIT (hivox._jit)
    #: HIVOX_JIT_CACHE: cache compiled CPU kernels on disk (0 turns it off)
    jit_cache: bool = True
    #: HIVOX_CACHE_DIR: where (default ~/.cache/hivox, or $XDG_CACHE_HOME/hivox)
    cache_dir: str = ""
    #: HIVOX_COMPILE_NOTICE: print one line on stderr before a first, uncached compile
    compile_notice: bool = True

    # ---- CUDA (hivox.backends.cuda)
    #: NUMBA_ENABLE_CUDASIM: numba-cuda's simulator replaces the GPU (tests)
    cuda_simulator: bool = False
    #: HIVOX_CUDA_BLOCK: threads per block of the grid-stride kernels, a power of
    #: two in [1, 1024] (compile time: sizes the block reductions; tests use 4)
    cuda_block: int = 128
    #: HIVOX_CUDA_GRID: blocks of the grid-stride kernels (0: 4 per multiprocessor)
    cuda_grid_blocks: int = 0
    #: HIVOX_CUDA_MAXREG: register cap of the voxelizer's kernels (0: the
    #: compiler's choice; a specialization key)
    cuda_max_registers: int = 0
    #: HIVOX_CUDA_FAST_LAUNCH: re-issue repeated launches without numba's
    #: argument marshalling (0: numba's own dispatch for every launch)
    cuda_fast_launch: bool = True
    #: HIVOX_CUDA_VOX_BLOCK: threads per block of the voxelizer's pipeline (0:
    #: cuda_block; compile time, a power of two: it sizes the block's prefix
    #: sums and its shared memory, 64 doubles per thread for the paper's method)
    cuda_vox_block: int = 64
    #: HIVOX_CUDA_BIG_UNITS: rows x units (columns or pixels) above which a
    #: triangle is cut into queued items shared by every block (0: 1024 per thread)
    cuda_big_units: int = 0
    #: HIVOX_CUDA_QUEUE: items the big-triangle queue holds (a fuller queue
    #: leaves triangles in their chunk: slower, never wrong)
    cuda_queue_items: int = 1 << 18
    #: HIVOX_CUDA_SKIP_SET: drop a triangle (or a conservative row) whose box is
    #: set already (exact either way; fewer units on dense scenes, one more
    #: read of the words on sparse ones)
    cuda_skip_set_boxes: bool = True
    #: HIVOX_CUDA_SPREAD: the voxelizer takes a big mesh's triangles in SPREAD
    #: phases, phase q holding the faces q, q + SPREAD, q + 2 SPREAD, ...: the
    #: first phase sketches the whole mesh, so the later ones find more of
    #: their boxes set already (the same voxels in any order; 1: the mesh's
    #: own order; which meshes and grids: cuda/voxelize.py spread_phases)
    cuda_spread: int = 16
    #: HIVOX_CUDA_SPREAD_LOAD: phases only for meshes of at least this many
    #: triangles per thread of the launch (0: every mesh into a small grid)
    cuda_spread_load: int = 4

    # ---- ray queries and renderers on CUDA (hivox.backends.cuda.trace)
    #: HIVOX_TRACE_THREADS: threads per block of the ray kernels
    trace_threads: int = 128
    #: HIVOX_TRACE_MAPPING: "ray" (a thread per shadow ray) or "pixel"
    trace_mapping: str = "ray"
    #: HIVOX_TRACE_MAXREG: register cap of the ray kernels (0: the compiler's),
    #: for the queries and for renderer passes of fewer than trace_many_rays
    trace_max_registers: int = 0
    #: HIVOX_TRACE_MAXREG_MANY: the renderers' rays kernel's cap for a pass of
    #: at least trace_many_rays (pixels x samples): more warps per
    #: multiprocessor, a few spilled registers (0: as trace_max_registers)
    trace_max_registers_many: int = 64
    #: HIVOX_TRACE_MANY_RAYS: the pass size (pixels x samples) from which
    #: trace_max_registers_many applies
    trace_many_rays: int = 1 << 22

    # ---- collision (hivox.backends.*.apps)
    #: HIVOX_COLLIDE_FRONTIER: node pairs the breadth-first CUDA rounds expand
    #: before depth-first walks take over (contact queries)
    collide_frontier: int = 1 << 15
    #: the same for a yes/no query (fewer rounds, earlier exit)
    collide_frontier_yes_no: int = 1 << 11
    #: HIVOX_CPU_RIGID_FRONTIER: pairs before the CPU's depth-first walks take
    #: over (0: 64 per thread)
    cpu_rigid_frontier: int = 0

    @classmethod
    def from_env(cls):
        c = cls(
            jit_cache=_flag("HIVOX_JIT_CACHE", True),
            cache_dir=os.environ.get("HIVOX_CACHE_DIR", ""),
            compile_notice=_flag("HIVOX_COMPILE_NOTICE", True),
            cuda_simulator=_flag("NUMBA_ENABLE_CUDASIM", False),
            cuda_block=_int("HIVOX_CUDA_BLOCK", 128),
            cuda_grid_blocks=_int("HIVOX_CUDA_GRID", 0),
            cuda_max_registers=_int("HIVOX_CUDA_MAXREG", 0),
            cuda_fast_launch=_flag("HIVOX_CUDA_FAST_LAUNCH", True),
            cuda_vox_block=_int("HIVOX_CUDA_VOX_BLOCK", 64),
            cuda_big_units=_int("HIVOX_CUDA_BIG_UNITS", 0),
            cuda_queue_items=_int("HIVOX_CUDA_QUEUE", 1 << 18),
            cuda_skip_set_boxes=_flag("HIVOX_CUDA_SKIP_SET", True),
            cuda_spread=_int("HIVOX_CUDA_SPREAD", 16),
            cuda_spread_load=_int("HIVOX_CUDA_SPREAD_LOAD", 4),
            trace_threads=_int("HIVOX_TRACE_THREADS", 128),
            trace_mapping=os.environ.get("HIVOX_TRACE_MAPPING", "") or "ray",
            trace_max_registers=_int("HIVOX_TRACE_MAXREG", 0),
            trace_max_registers_many=_int("HIVOX_TRACE_MAXREG_MANY", 64),
            trace_many_rays=_int("HIVOX_TRACE_MANY_RAYS", 1 << 22),
            collide_frontier=_int("HIVOX_COLLIDE_FRONTIER", 1 << 15),
            cpu_rigid_frontier=_int("HIVOX_CPU_RIGID_FRONTIER", 0),
        )
        c.check()
        return c

    def check(self):
        b = self.cuda_block
        if b < 1 or b & (b - 1) or b > 1024:
            raise ValueError(f"HIVOX_CUDA_BLOCK must be a power of two in [1, 1024], got {b}")
        t = self.trace_threads
        if t < 1 or t > 1024:
            raise ValueError(f"HIVOX_TRACE_THREADS must be in [1, 1024], got {t}")
        if self.trace_mapping not in ("ray", "pixel"):
            raise ValueError(f"HIVOX_TRACE_MAPPING must be 'ray' or 'pixel', got "
                             f"{self.trace_mapping!r}")
        v = self.cuda_vox_block
        if v < 0 or v & (v - 1) or v > 1024:
            raise ValueError(f"HIVOX_CUDA_VOX_BLOCK must be 0 or a power of two up to 1024, "
                             f"got {v}")
        if self.cuda_queue_items < 1:
            raise ValueError(f"HIVOX_CUDA_QUEUE must be positive, got {self.cuda_queue_items}")
        if self.cuda_spread < 1:
            raise ValueError(f"HIVOX_CUDA_SPREAD must be positive, got {self.cuda_spread}")
        for name in ("cuda_grid_blocks", "cuda_max_registers", "cuda_big_units",
                     "cuda_spread_load",
                     "trace_max_registers", "trace_max_registers_many", "trace_many_rays",
                     "cpu_rigid_frontier"):
            if getattr(self, name) < 0:
                raise ValueError(f"config.{name} must be >= 0, got {getattr(self, name)}")
        if self.collide_frontier < 1 or self.collide_frontier_yes_no < 1:
            raise ValueError("the collision frontiers must be positive")


config = Config.from_env()
_lock = threading.RLock()


@contextlib.contextmanager
def override(**changes):
    """Set config fields for the duration of a ``with`` block (restored on
    exit, exceptions included).  Unknown names are an error."""
    names = {f.name for f in dataclasses.fields(Config)}
    for k in changes:
        if k not in names:
            raise TypeError(f"hivox config has no field {k!r}; fields: {', '.join(sorted(names))}")
    with _lock:
        saved = {k: getattr(config, k) for k in changes}
        try:
            for k, v in changes.items():
                setattr(config, k, v)
            config.check()
            yield config
        finally:
            for k, v in saved.items():
                setattr(config, k, v)


__all__ = ["config", "override", "Config"]
