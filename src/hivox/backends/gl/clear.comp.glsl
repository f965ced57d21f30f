#version 450
// Zero the words of a tile.
#include "linear.glsl"
layout(r32ui, binding = 0) writeonly uniform uimage3D u_dst;
uniform ivec3 u_dst_size;

void main()
{
    ivec3 t;
    if (this_texel(u_dst_size, t))
        imageStore(u_dst, t, uvec4(0u));
}
