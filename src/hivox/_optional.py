"""The one place an optional dependency is imported: :func:`require`.

hivox's core needs NumPy, Numba and trimesh; everything else is an extra that
is imported inside the function that needs it, never at ``import hivox``.  A
missing extra fails at that call with one sentence of the same shape
everywhere::

    ImportError: solid-grid repair (surface='marching_cubes') needs scikit-image:
    pip install 'hivox[repair]' (or pip install scikit-image)
"""

import importlib

# module -> (extra of hivox's pyproject, the package to pip install)
EXTRAS = {
    "numba.cuda": ("cuda", "numba-cuda[cu13]"),
    "moderngl": ("gl", "moderngl glcontext"),
    "trimesh": (None, "trimesh"),      # a core dependency: missing only in a broken install
    "embreex": ("shadows", "embreex"),
    "tqdm": ("cli", "tqdm"),
    "PIL": ("cli", "pillow"),
    "skimage": ("repair", "scikit-image"),
    "skimage.measure": ("repair", "scikit-image"),
    "distributed": ("dask", "dask[distributed]"),
    "dask": ("dask", "dask[distributed]"),
    "zarr": ("zarr", "zarr>=3"),
    "tifffile": ("formats", "tifffile"),
    "nrrd": ("formats", "pynrrd"),
    "torch": ("torch", "torch"),
    "cupy": (None, "cupy-cuda12x"),
    "open3d": (None, "open3d"),
    "pyarrow": (None, "pyarrow"),
}


def install_hint(module):
    """``pip install 'hivox[extra]' (or pip install package)`` for ``module``."""
    extra, package = EXTRAS.get(module, (None, module.split(".")[0]))
    if extra is None:
        return f"pip install {package}"
    return f"pip install 'hivox[{extra}]' (or pip install {package})"


def require(module, what):
    """Import and return ``module``; if it is missing, raise ImportError
    saying that ``what`` needs it and how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        name = EXTRAS.get(module, (None, module))[1].split(">")[0].split("[")[0]
        raise ImportError(f"{what} needs {name}: {install_hint(module)}") from exc


__all__ = ["require", "install_hint", "EXTRAS"]
