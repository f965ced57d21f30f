#version 450
// Sampling methods ("paper", "single-axis"), exact variant: each triangle is
// emitted once per projection direction (-z; with THREE_AXES also -y and -x,
// the paper's single submission of the geometry), grown by eps so that every
// pixel centre in the closed projected triangle gets a fragment; the
// fragment shader (sample.frag) applies the CPU's exact test.
layout(triangles) in;
layout(triangle_strip, max_vertices = 12) out;

#include "common.glsl"
#include "tile.glsl"
#include "emit.glsl"

in dvec3 v_pos[];
uniform float u_eps;

#ifdef THREE_AXES
const int NPROJ = 3;
#else
const int NPROJ = 1;
#endif

void main()
{
    g_face = gl_PrimitiveIDIn;
    for (int p = 0; p < NPROJ; p++) {
        dvec3 A = permute(v_pos[0], p);
        dvec3 B = permute(v_pos[1], p);
        dvec3 C = permute(v_pos[2], p);
        if (projected_area(A, B, C) == 0.0)
            continue;   // no fragment: the rasterizer's rule, and the CPU's
        ivec3 ax = proj_axes(p);
        double c0 = double(u_tile_lo[ax.z]);
        double c1 = c0 + double(u_tile_size[ax.z]);
        if (max(A.z, max(B.z, C.z)) < c0 || min(A.z, min(B.z, C.z)) > c1)
            continue;   // every depth outside the tile
        dvec2 off = dvec2(u_tile_lo[ax.x], u_tile_lo[ax.y]);
        g_a = A;
        g_b = B;
        g_c = C;
        g_proj = p;
        emit_grown_triangle(A.xy - off, B.xy - off, C.xy - off, 0.0, double(u_eps),
                            dvec2(u_tile_size[ax.x], u_tile_size[ax.y]));
    }
}
