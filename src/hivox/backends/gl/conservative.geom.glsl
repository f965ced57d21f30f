#version 450
// Conservative method: each triangle is rasterized conservatively in the xy
// plane, the CPU's columns, so that every column (i, j) whose closed square
// meets the closed projected triangle gets one fragment: grown by half a
// pixel (u_grow = 1, the Hasselgren et al. dilation) or by eps only when
// NV_conservative_raster does the rest (u_grow = 0).  The fragment shader
// (conservative.frag) sets the column's exact voxel range.  A triangle
// whose xy projection has no area (vertical, or degenerate: a segment or a
// point, as voxelize_lines' CPU path makes) gets the rectangle around it.
layout(triangles) in;
layout(triangle_strip, max_vertices = 4) out;

#include "common.glsl"
#include "tile.glsl"
#include "emit.glsl"

in dvec3 v_pos[];
uniform float u_eps;
uniform float u_grow;

void main()
{
    g_face = gl_PrimitiveIDIn;
    dvec3 A = v_pos[0];
    dvec3 B = v_pos[1];
    dvec3 C = v_pos[2];
    double z0 = double(u_tile_lo.z);
    double z1 = z0 + double(u_tile_size.z);
    if (max(A.z, max(B.z, C.z)) < z0 || min(A.z, min(B.z, C.z)) > z1)
        return;   // no voxel box of the tile reaches these depths
    dvec2 off = dvec2(u_tile_lo.xy);
    dvec2 rect = dvec2(u_tile_size.xy);
    double h = 0.5 * double(u_grow);
    double eps = double(u_eps);
    g_a = A;
    g_b = B;
    g_c = C;
    g_proj = 0;
    if (projected_area(A, B, C) == 0.0)
        emit_grown_hull(A.xy - off, B.xy - off, C.xy - off, h, eps, rect);
    else
        emit_grown_triangle(A.xy - off, B.xy - off, C.xy - off, h, eps, rect);
}
