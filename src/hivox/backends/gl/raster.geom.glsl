#version 450
// Sampling methods, "raster" variant: the paper's pipeline as it stands.
// Each triangle is emitted once per projection direction, unchanged; the
// rasterizer alone decides which pixels get a fragment (its fill rule
// decides pixel centres exactly on an edge), and the fragment program turns
// its window position into a depth in single precision, as the paper's
// does (its viewport-to-world matrix is the triangle's plane here: a flat
// (vertex, slopes), which stays accurate for triangles reaching far outside
// the viewport, where an interpolated varying does not).
layout(triangles) in;
layout(triangle_strip, max_vertices = 9) out;

#include "common.glsl"
#include "tile.glsl"

in dvec3 v_pos[];
flat out vec4 f_plane;   // (a, b) of vertex A in local pixels, its depth c, unused
flat out vec2 f_slope;   // dc/da, dc/db
flat out int f_proj;
#ifdef USE_ALPHA
noperspective out vec2 v_uv;
layout(std430, binding = 0) readonly buffer CornerUV {
    double u_uv[];
};
#endif

#ifdef THREE_AXES
const int NPROJ = 3;
#else
const int NPROJ = 1;
#endif

void main()
{
    for (int p = 0; p < NPROJ; p++) {
        ivec3 ax = proj_axes(p);
        dvec2 off = dvec2(u_tile_lo[ax.x], u_tile_lo[ax.y]);
        dvec3 A = permute(v_pos[0], p);
        dvec4 pl = depth_plane(A, permute(v_pos[1], p), permute(v_pos[2], p));
        if (pl.w == 0.0)
            continue;   // no area: no fragment
        for (int c = 0; c < 3; c++) {
            dvec3 X = permute(v_pos[c], p);
            dvec2 ndc = (X.xy - off) / dvec2(u_viewport) * 2.0 - 1.0;
            gl_Position = vec4(vec2(ndc), 0.0, 1.0);
            f_plane = vec4(vec2(A.xy - off), float(A.z), 0.0);
            f_slope = vec2(pl.yz);
            f_proj = p;
#ifdef LAYERED
            gl_Layer = p;
#endif
#ifdef USE_ALPHA
            int o = 6 * gl_PrimitiveIDIn + 2 * c;
            v_uv = vec2(u_uv[o], u_uv[o + 1]);
#endif
            EmitVertex();
        }
        EndPrimitive();
    }
}
