"""Plain maths shared by the CPU and CUDA backends (see raster.py, bits.py)."""
