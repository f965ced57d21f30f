#version 450
// levels[k] from levels[k-1]: each column the OR of its 2x2 children, full
// z resolution (the paper's Figure 4a).
#include "mip.glsl"

void main()
{
    ivec3 t;
    if (this_texel(u_dst_size, t))
        imageStore(u_dst, t, uvec4(column_or(t.x, t.z, t.y)));
}
