// One invocation per texel of a (width, height, depth) = u_size image, over a
// 2D grid of 64-wide work groups (a dimension holds at most 65535 groups).
layout(local_size_x = 64) in;

// texel of this invocation, false past the end
bool this_texel(ivec3 size, out ivec3 t)
{
    uint idx = (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * 64u + gl_LocalInvocationID.x;
    uint sx = uint(size.x);
    uint sy = uint(size.y);
    uint total = sx * sy * uint(size.z);
    t = ivec3(int(idx % sx), int((idx / sx) % sy), int(idx / (sx * sy)));
    return idx < total;
}
