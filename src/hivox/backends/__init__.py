"""Backends: cpu (Numba, the default), cuda (numba-cuda), gl (moderngl/EGL).

Each exposes ``voxelize_triangles_into(grid, verts, faces, method, uv, alpha,
threshold)`` and ``voxelize_points_into(grid, points)`` (vertices in grid
units, grid words cleared), plus ``mip_xy``/``mip_xyz`` for the hierarchy.
"""
