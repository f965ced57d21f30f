"""Beyond one machine's memory and one process: grids voxelized tile by
tile into Zarr stores (``tiled``), datasets of meshes on Dask (``batch``)."""
