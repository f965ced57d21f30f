// How a fragment shader writes its voxels.
//
// Default: imageAtomicOr into the tile's words image (store.glsl).
// LOGIC_OP: the paper's writer -- each voxel bit as a mask in one of NATT
// RGBA32UI render targets (128 depth bits each, u_chunk_lo the depth of the
// first bit), layer = projection, merged by the OR logic op; a compute pass
// (union.comp) then ORs the three projections' grids into the words.
#ifdef LOGIC_OP
layout(location = 0) out uvec4 o_bits[NATT];
uniform int u_chunk_lo;
#define REJECT discard

void begin_fragment()
{
    for (int a = 0; a < NATT; a++)
        o_bits[a] = uvec4(0u);
}

// bits lo..hi (tile-local depth) of this fragment's column
void write_range(ivec3 ax, int k0, int k1)
{
    int lo = max(k0 - u_tile_lo[ax.z] - u_chunk_lo, 0);
    int hi = min(k1 - u_tile_lo[ax.z] - u_chunk_lo, 128 * NATT - 1);
    if (lo > hi)
        discard;
    for (int a = 0; a < NATT; a++) {
        uvec4 m;
        for (int c = 0; c < 4; c++)
            m[c] = word_mask(4 * a + c, lo, hi);
        o_bits[a] = m;
    }
}

void write_voxel(ivec3 ax, ivec2 g, int k)
{
    write_range(ax, k, k);
}
#else
#define REJECT return

void begin_fragment()
{
}

void write_range(ivec3 ax, int k0, int k1)
{
    ivec2 g = ivec2(gl_FragCoord.xy) + ivec2(u_tile_lo[ax.x], u_tile_lo[ax.y]);
    set_column(g.x, g.y, k0, k1);   // only used with ax.z == z
}

void write_voxel(ivec3 ax, ivec2 g, int k)
{
    ivec3 v;
    v[ax.x] = g.x;
    v[ax.y] = g.y;
    v[ax.z] = k;
    set_voxel(v);
}
#endif
