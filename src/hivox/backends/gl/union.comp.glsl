#version 450
// The logic-op writer's union pass (the paper's "GPGPU pass performs the
// union of the three grids"): one attachment of the layered render targets
// (layer = projection, texel (a, b) = 128 depth bits of the pixel's column
// along that projection) ORed into the tile's words.  The -z layer is
// already in the words' layout (a plain copy by OR); the -y and -x layers are
// transposed bit by bit (the fragments' bits are sparse: surface voxels).
#include "common.glsl"
#include "linear.glsl"
layout(r32ui, binding = 0) uniform uimage3D u_words;
uniform usampler2DArray u_att;
uniform ivec3 u_tile_size;
uniform ivec3 u_fb;         // framebuffer width, height, layers
uniform int u_depth0;       // tile-local depth of the attachment's bit 0

void main()
{
    ivec3 t;
    if (!this_texel(u_fb, t))
        return;
    int p = t.z;
    ivec3 ax = proj_axes(p);
    if (t.x >= u_tile_size[ax.x] || t.y >= u_tile_size[ax.y])
        return;
    uvec4 m = texelFetch(u_att, t, 0);
    for (int c = 0; c < 4; c++) {
        uint bits = m[c];
        int d0 = u_depth0 + 32 * c;
        if (bits == 0u || d0 >= u_tile_size[ax.z])
            continue;
        if (p == 0) {
            imageAtomicOr(u_words, ivec3(d0 >> 5, t.y, t.x), bits);
            continue;
        }
        while (bits != 0u) {
            int b = findLSB(bits);
            bits &= bits - 1u;
            ivec3 v;
            v[ax.x] = t.x;
            v[ax.y] = t.y;
            v[ax.z] = d0 + b;
            imageAtomicOr(u_words, ivec3(v.z >> 5, v.y, v.x), 1u << uint(v.z & 31));
        }
    }
}
