// The tile being voxelized: voxels u_tile_lo .. u_tile_lo + u_tile_size - 1
// of a grid of u_shape voxels (u_tile_lo.z a multiple of 32), rendered into a
// u_viewport-sized pixel grid whose pixel (0, 0) is the tile's first column
// in every projection.
uniform ivec3 u_shape;
uniform ivec3 u_tile_lo;
uniform ivec3 u_tile_size;
uniform vec2 u_viewport;
