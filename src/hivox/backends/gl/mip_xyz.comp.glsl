#version 450
// octree[k] from octree[k-1]: each voxel the OR of its 2x2x2 children: the
// 2x2 column OR, then bit pairs ORed within the words (the paper's Figure 4b).
#include "mip.glsl"

void main()
{
    ivec3 t;
    if (!this_texel(u_dst_size, t))
        return;
    uint outw = 0u;
    for (int half_ = 0; half_ < 2; half_++) {
        int w = 2 * t.x + half_;
        if (w >= u_src_size.x)
            break;
        outw |= pair_or_compress(column_or(w, t.z, t.y)) << uint(16 * half_);
    }
    imageStore(u_dst, t, uvec4(outw));
}
