#version 450
// Points (GL_POINTS): the voxel holding each point by the CPU's rule (floor,
// the grid's max face closed), in double precision; the point is drawn at the
// centre of its column's pixel in the -z projection, so the rasterizer makes
// exactly one fragment.  Points outside the tile are moved outside the clip
// volume, which drops them.
#include "common.glsl"
#include "tile.glsl"

in dvec3 in_pos;
flat out ivec3 f_voxel;
uniform dvec3 u_origin;   // grid units = (p - origin) / pitch (see voxelize.vert)
uniform dvec3 u_pitch;

void main()
{
    precise dvec3 u = (in_pos - u_origin) / u_pitch;
    ivec3 v = ivec3(depth_index(u.x, u_shape.x), depth_index(u.y, u_shape.y),
                    depth_index(u.z, u_shape.z));
    ivec3 l = v - u_tile_lo;
    f_voxel = v;
    if (any(lessThan(v, ivec3(0))) || any(lessThan(l, ivec3(0))) || any(greaterThanEqual(l, u_tile_size))) {
        gl_Position = vec4(4.0, 4.0, 0.0, 1.0);
        return;
    }
    gl_Position = vec4((vec2(l.xy) + 0.5) / u_viewport * 2.0 - 1.0, 0.0, 1.0);
}
