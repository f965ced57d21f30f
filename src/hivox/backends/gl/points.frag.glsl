#version 450
#include "common.glsl"
#include "tile.glsl"
#include "store.glsl"

flat in ivec3 f_voxel;

void main()
{
    set_voxel(f_voxel);
}
