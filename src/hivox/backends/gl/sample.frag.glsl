#version 450
// Sampling methods, exact variant: the CPU's fragment rule at this pixel
// (raster.column_rows / xproj_rows, see sampled_fragment in
// common.glsl) in double precision, the alpha test, and the voxel's bit ORed
// into the words (writer.glsl).
#include "common.glsl"
#include "tile.glsl"
#include "store.glsl"
#include "writer.glsl"
#ifdef USE_ALPHA
#include "alpha.glsl"
#endif

flat in dvec3 f_a;
flat in dvec3 f_b;
flat in dvec3 f_c;
flat in int f_proj;
flat in int f_face;

void main()
{
    begin_fragment();
    ivec3 ax = proj_axes(f_proj);
    ivec2 g;
    if (!tile_pixel(ax, g))
        REJECT;
    // the -x projection's rows are the CPU's slabs: no explicit row range
    int k = sampled_fragment(f_a, f_b, f_c, g.x, g.y, u_shape[ax.z], f_proj != 2);
    if (!in_tile(ax.z, k))
        REJECT;   // also k == -1: no fragment, or outside the grid
#ifdef USE_ALPHA
    // raster.alpha_at: barycentric weights from the edge functions
    dvec3 e = edge_functions(f_a.xy, f_b.xy, f_c.xy, dvec2(g) + 0.5);
    double area = projected_area(f_a, f_b, f_c);
    precise double wa = e.y / area;
    precise double wb = e.z / area;
    precise double wc = e.x / area;
    if (!alpha_kept(f_face, dvec3(wa, wb, wc)))
        REJECT;
#endif
    write_voxel(ax, g, k);
}
