"""What every benchmark script shares: the machine it ran on, the timing of
a renderer's passes, and the JSON writer (atomic: a run cut short never
leaves a half-written file)."""

import json
import os
import platform

import numpy as np


def cpu_name():
    """The CPU's model name (/proc/cpuinfo), else what platform says."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(gpu=False):
    """CPU, cores, Numba threads, memory and versions; with ``gpu`` the
    current CUDA device's name too, when there is one."""
    import numba
    info = {"cpu": cpu_name(), "cores": os.cpu_count(), "threads": numba.get_num_threads(),
            "memory_gib": round(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2 ** 30, 1),
            "python": platform.python_version(), "numba": numba.__version__,
            "numpy": np.__version__}
    if gpu:
        try:
            from numba import cuda
            if cuda.is_available():
                name = cuda.get_current_device().name
                info["gpu"] = name.decode() if isinstance(name, bytes) else str(name)
        except Exception:  # noqa: BLE001 - no GPU information is fine
            pass
    return info


def pass_times(trace, device, passes, repeats):
    """Seconds of each of ``passes`` (callables run in turn, ``repeats``
    times): ``[[pass 0's times], [pass 1's], ...]``, between a renderer
    backend's marks (``trace.events``: CUDA events on the stream, the host
    clock on the CPU); the device is waited on only at the end."""
    n = len(passes) + 1
    marks = trace.events(device, n * repeats)
    for r in range(repeats):
        trace.record(marks[n * r])
        for k, run in enumerate(passes):
            run()
            trace.record(marks[n * r + k + 1])
    trace.synchronize(device)
    return [[trace.elapsed(marks[n * r + k], marks[n * r + k + 1]) for r in range(repeats)]
            for k in range(len(passes))]


def write_json(path, obj, **kw):
    """Write ``obj`` as JSON to ``path`` atomically (temporary file + rename)."""
    from hivox.io.atomic import atomic_open
    kw.setdefault("indent", 1)
    with atomic_open(path, "w") as fh:
        json.dump(obj, fh, **kw)
