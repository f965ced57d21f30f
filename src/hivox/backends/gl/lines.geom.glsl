#version 450
// Lines (GL_LINES), conservative: every voxel whose closed box meets the
// closed segment.  Each segment is rasterized conservatively in the xy plane
// as the rectangle around it (see conservative.geom), and conservative.frag
// sets each column's exact voxel range for the degenerate triangle
// (a, b, b): the CPU's formulation of a segment.
layout(lines) in;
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
    double z0 = double(u_tile_lo.z);
    double z1 = z0 + double(u_tile_size.z);
    if (max(A.z, B.z) < z0 || min(A.z, B.z) > z1)
        return;
    dvec2 off = dvec2(u_tile_lo.xy);
    g_a = A;
    g_b = B;
    g_c = B;
    g_proj = 0;
    emit_grown_hull(A.xy - off, B.xy - off, B.xy - off, 0.5 * double(u_grow), double(u_eps),
                    dvec2(u_tile_size.xy));
}
