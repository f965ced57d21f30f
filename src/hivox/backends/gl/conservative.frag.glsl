#version 450
// Conservative method (and lines): the column (i, j) of this pixel, its exact
// voxel range by the CPU's separating-axis intervals (conservative_column in
// common.glsl, raster.conservative_triangle): every voxel whose closed box
// meets the closed triangle, set one word at a time.
#include "common.glsl"
#include "tile.glsl"
#include "store.glsl"
#include "writer.glsl"

flat in dvec3 f_a;
flat in dvec3 f_b;
flat in dvec3 f_c;

void main()
{
    begin_fragment();
    ivec2 g;
    if (!tile_pixel(ivec3(0, 1, 2), g))
        REJECT;
    ivec2 k = conservative_column(f_a, f_b, f_c, g.x, g.y, u_tile_lo.z,
                                  u_tile_lo.z + u_tile_size.z - 1);
    if (k.x > k.y)
        REJECT;
    write_range(ivec3(0, 1, 2), k.x, k.y);
}
