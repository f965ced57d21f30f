// The tile's words: an r32ui 3D image whose texel (w, j, i) is word w of
// column (i, j) relative to the tile, so that reading it back gives BitGrid's
// words[i, j, w] order (bit b of word w is voxel z = 32 w + b).  Bits are set
// with imageAtomicOr: fragments of every primitive and projection merge by OR,
// in any order.
layout(r32ui, binding = 0) uniform uimage3D u_words;

// Set voxel v (global indices, inside the tile).
void set_voxel(ivec3 v)
{
    ivec3 l = v - u_tile_lo;
    imageAtomicOr(u_words, ivec3(l.z >> 5, l.y, l.x), 1u << uint(v.z & 31));
}

// Set the z indices k0..k1 (global, inside the tile) of column (i, j): one
// atomic per word.
void set_column(int i, int j, int k0, int k1)
{
    int x = i - u_tile_lo.x;
    int y = j - u_tile_lo.y;
    int w0 = u_tile_lo.z >> 5;
    for (int w = k0 >> 5; w <= (k1 >> 5); w++)
        imageAtomicOr(u_words, ivec3(w - w0, y, x), word_mask(w, k0, k1));
}

// Global pixel of this fragment in projection `ax` (axes from proj_axes), or
// false when it lies outside the tile's rectangle of that projection (the
// viewport is the union of the three rectangles).
bool tile_pixel(ivec3 ax, out ivec2 g)
{
    ivec2 pix = ivec2(gl_FragCoord.xy);
    g = pix + ivec2(u_tile_lo[ax.x], u_tile_lo[ax.y]);
    return pix.x < u_tile_size[ax.x] && pix.y < u_tile_size[ax.y];
}

// Whether index k along axis `axis` lies in the tile.
bool in_tile(int axis, int k)
{
    return k >= u_tile_lo[axis] && k < u_tile_lo[axis] + u_tile_size[axis];
}
