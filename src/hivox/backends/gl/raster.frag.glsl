#version 450
// Sampling methods, "raster" variant: the paper's fragment program in single
// precision -- the fragment's depth from its window position picks the
// voxel (floor, the max face closed), the alpha test kills transparent
// fragments, the bit is ORed in.
#include "common.glsl"
#include "tile.glsl"
#include "store.glsl"
#include "writer.glsl"

flat in vec4 f_plane;
flat in vec2 f_slope;
flat in int f_proj;
#ifdef USE_ALPHA
noperspective in vec2 v_uv;
uniform sampler2D u_alpha;
uniform float u_threshold;
#endif

void main()
{
    begin_fragment();
    ivec3 ax = proj_axes(f_proj);
    ivec2 g;
    if (!tile_pixel(ax, g))
        REJECT;
    int n = u_shape[ax.z];
    vec2 rel = gl_FragCoord.xy - f_plane.xy;
    float d = f_plane.z + f_slope.x * rel.x + f_slope.y * rel.y;
    if (d < 0.0 || d > float(n))
        REJECT;
    int k = min(int(floor(d)), n - 1);
    if (!in_tile(ax.z, k))
        REJECT;
#ifdef USE_ALPHA
    ivec2 size = textureSize(u_alpha, 0);
    int x = int(mod(floor(v_uv.x * float(size.x)), float(size.x)));
    int y = int(mod(floor((1.0 - v_uv.y) * float(size.y)), float(size.y)));
    if (texelFetch(u_alpha, ivec2(x, y), 0).r < u_threshold)
        REJECT;
#endif
    write_voxel(ax, g, k);
}
