// One level of the OR pyramids (hivox/hierarchy.py, paper section 2.3) from
// the one below, on the GPU: images of words, texel (w, j, i) = word w of
// column (i, j) (BitGrid order).
#include "linear.glsl"
layout(r32ui, binding = 0) readonly uniform uimage3D u_src;
layout(r32ui, binding = 1) writeonly uniform uimage3D u_dst;
uniform ivec3 u_src_size;
uniform ivec3 u_dst_size;

// word w of the OR of the 2x2 source columns under column (I, J); columns
// past an odd edge do not exist (backends.cpu.mip_xy)
uint column_or(int w, int I, int J)
{
    uint v = imageLoad(u_src, ivec3(w, 2 * J, 2 * I)).r;
    bool y1 = 2 * J + 1 < u_src_size.y;
    if (y1)
        v |= imageLoad(u_src, ivec3(w, 2 * J + 1, 2 * I)).r;
    if (2 * I + 1 < u_src_size.z) {
        v |= imageLoad(u_src, ivec3(w, 2 * J, 2 * I + 1)).r;
        if (y1)
            v |= imageLoad(u_src, ivec3(w, 2 * J + 1, 2 * I + 1)).r;
    }
    return v;
}

// OR each bit pair (2b, 2b+1) into bit b of a 16-bit result (bits.pair_or_compress)
uint pair_or_compress(uint x)
{
    uint y = (x | (x >> 1)) & 0x55555555u;
    y = (y | (y >> 1)) & 0x33333333u;
    y = (y | (y >> 2)) & 0x0F0F0F0Fu;
    y = (y | (y >> 4)) & 0x00FF00FFu;
    y = (y | (y >> 8)) & 0x0000FFFFu;
    return y;
}
