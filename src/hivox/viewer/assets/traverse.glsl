// traverse.glsl: the per-ray walk of hivox/_kernels/traverse.py, ported to
// GLSL ES 3.00 (WebGL2).  One design, a third target: the Python module's
// docstring is the specification; this file follows it function by function
// (same names where GLSL allows, same state, same robustness rules) and says
// below where WebGL forces a difference.
//
// Data (see viewer.js, uploadGrid)
// --------------------------------
// uWords    R32UI 3D texture of width nw, height ny, depth nx: texel (w, j, i)
//           is words[i, j, w], the 32 z voxels 32w..32w+31 of column (i, j)
//           (bit b = voxel 32w+b, hivox/grid.py).  NumPy's C order of the
//           (nx, ny, nw) words IS this texture's layout: no transposition.
// uPyramid  R32UI 3D texture holding the xy-mip levels 1..top of
//           hierarchy.levels (full z kept, paper Figure 4a) side by side:
//           level L's texel (w, J, I) is at (w, uLevel[L].y + J, uLevel[L].x + I).
// uLevel[L] (depth offset, row offset, X_L, Y_L) of level L (level 0: 0, 0, nx, ny).
//           Python packs the same levels into one flat array with meta[L] =
//           (offset, X_L, Y_L); only the addressing differs.
//
// Python -> GLSL, side by side
// ----------------------------
//   _at(o, d, e, t, t1)           at(o, d, t)        no exact-end rule: every ray
//                                                    here is infinite (t1 = BIG),
//                                                    so t == t1 never happens.
//   _exit(i, s, o, d)             exitT(i, s, o, d)  BIG stands for inf.
//   _pick(c, inv_s, lo, hi, ...)  pick(...)          identical (closed start).
//   _slab(o, d, n, t_lo, t_hi)    slab(...)          against the box
//                                                    [uBoxLo, uBoxHi] (the grid
//                                                    box cut by the clipping
//                                                    planes) and it remembers
//                                                    which face gave t_lo.
//   _cells(zlo, zhi, nz)          zbits(zlo, zhi)    z cells of uZc bits (1 for
//                                                    the voxels and xy-mip levels,
//                                                    2^k for octree level k),
//                                                    returned as a bit range.
//   column_any / first_set        columnAny / firstSet   word_mask per word, one
//                                                    texelFetch per 32 cells;
//                                                    lowest/highest bit by
//                                                    binary search (GLSL ES 3.00
//                                                    has no findLSB/findMSB).
//   _voxel_entry                  zEntry             also names the entry face.
//   _ascend                       inline in walk     same condition and order.
//   _probe                        probe              at level uFin, not 0.
//   walk(...)                     walk(...)          HIT at level uFin (the
//                                                    displayed level), not 0.
//   _sides / trace                sides / trace      same 4-bit set of side runs.
//
// State of one walk (as in Python, a handful of scalars, never a stack):
// level lvl, cell size s = 2^lvl and its inverse, column (I, J), entry
// parameter tIn and height zIn, exit parameters tx, ty; plus `axis`, the
// axis of the face the ray entered the current column by (-1: it started
// inside), which the viewer shades with and Python does not need.
//
// Showing level k (the hierarchy slider).  The walk descends to uFin = k
// instead of 0 and reports HIT there: a level-k column is a 2^k x 2^k prism
// with the full z resolution, so the adaptive column mask is exact at that
// level exactly as it is at level 0 (xy-mip display, uZc = 1).  For octree
// level k the z axis is quantized to cells of uZc = 2^k bits at EVERY level
// (a coarse column is tested over whole z cells), so the walk is exact for
// octree[k], the OR of 2^k cubes.  uFin = 0, uZc = 1 is the Python walk.
//
// Where WebGL's float32 differs from the float64 CPU walk
// -------------------------------------------------------
// - Everything is float32 (highp).  At 512^3 a grid coordinate carries
//   about 3e-5 voxel of rounding, so a pixel ray passing that close to a
//   voxel edge may be given the neighbouring voxel (or graze past a
//   silhouette).  The page's test bounds how often that happens.
// - GLSL ES only promises division to 2.5 ULP (not correctly rounded), so
//   "equal real quotients round to equal numbers" does not hold: a ray
//   exactly through a column corner may not be seen as a tie, and the
//   corner probe is then skipped; the column it probes touches the ray in one
//   point.  What still holds, and is what keeps columns gap-free: the step
//   reuses the stored exit value (tIn = tx), never a recomputed one.
// - inf is not guaranteed in GLSL ES 3.00: BIG = 3e38 stands for it; the
//   d == 0 branches never divide (handles d = +/-0 as in Python).
// - Loops are bounded by uMaxIter (a bound on the column steps a ray can
//   take, computed by viewer.js from the grid size): a walk that reaches it
//   reports axis = -2 instead of hanging the GPU.  Tests check it never does.

precision highp float;
precision highp int;
precision highp usampler3D;

const float BIG = 3.0e38;              // stands for inf (see above)

uniform highp usampler3D uWords;
uniform highp usampler3D uPyramid;
uniform ivec4 uLevel[MAX_LEVELS];
uniform int uTop;                      // top level of the xy pyramid (1 x 1 columns)
uniform int uFin;                      // level the walk descends to (the displayed level)
uniform int uNz;                       // z voxels of the grid
uniform int uZc;                       // z cell size in bits: 1, or 2^k for octree level k
uniform int uZcShift;                  // log2(uZc)
uniform int uNcz;                      // z cells: ceil(uNz / uZc)
uniform int uMaxIter;
uniform vec3 uBoxLo;                   // the walk's box (grid units): the level's box,
uniform vec3 uBoxHi;                   // cut by the clipping planes

struct Hit {
  bool hit;
  float t;                             // entry parameter of the hit cell
  ivec3 cell;                          // (I, J, K) of the displayed level
  int axis;                            // entry face axis; -1 started inside; -2 iteration cap
};

Hit noHit(int axis) {
  Hit h;
  h.hit = false;
  h.t = BIG;
  h.cell = ivec3(-1);
  h.axis = axis;
  return h;
}

// one word of a level: level 0 from uWords, the others from the atlas
uint fetchWord(int lvl, int I, int J, int w) {
  if (lvl == 0) {
    return texelFetch(uWords, ivec3(w, J, I), 0).r;
  }
  ivec4 L = uLevel[lvl];
  return texelFetch(uPyramid, ivec3(w, L.y + J, L.x + I), 0).r;
}

// raster.word_mask: the bits of word w covering z indices k0..k1
uint wordMask(int w, int k0, int k1) {
  int lo = max(k0 - 32 * w, 0);
  int hi = min(k1 - 32 * w, 31);
  if (lo > hi) {
    return 0u;
  }
  return (0xFFFFFFFFu >> uint(31 - hi)) & (0xFFFFFFFFu << uint(lo));
}

int lowestBit(uint v) {                // v != 0
  int b = 0;
  if ((v & 0x0000FFFFu) == 0u) { b += 16; v >>= 16; }
  if ((v & 0x000000FFu) == 0u) { b += 8; v >>= 8; }
  if ((v & 0x0000000Fu) == 0u) { b += 4; v >>= 4; }
  if ((v & 0x00000003u) == 0u) { b += 2; v >>= 2; }
  if ((v & 0x00000001u) == 0u) { b += 1; }
  return b;
}

int highestBit(uint v) {               // v != 0
  int b = 0;
  if ((v & 0xFFFF0000u) != 0u) { b += 16; v >>= 16; }
  if ((v & 0x0000FF00u) != 0u) { b += 8; v >>= 8; }
  if ((v & 0x000000F0u) != 0u) { b += 4; v >>= 4; }
  if ((v & 0x0000000Cu) != 0u) { b += 2; v >>= 2; }
  if ((v & 0x00000002u) != 0u) { b += 1; }
  return b;
}

// column_any: whether any bit k0..k1 of column (I, J) of level lvl is set,
// the adaptive column mask (paper Figure 10b)
bool columnAny(int lvl, int I, int J, int k0, int k1) {
  for (int w = k0 >> 5; w <= (k1 >> 5); ++w) {
    if ((fetchWord(lvl, I, J, w) & wordMask(w, k0, k1)) != 0u) {
      return true;
    }
  }
  return false;
}

// first_set: the first set bit of k0..k1 in ray order, or -1
int firstSet(int lvl, int I, int J, int k0, int k1, bool up) {
  if (up) {
    for (int w = k0 >> 5; w <= (k1 >> 5); ++w) {
      uint v = fetchWord(lvl, I, J, w) & wordMask(w, k0, k1);
      if (v != 0u) {
        return 32 * w + lowestBit(v);
      }
    }
  } else {
    for (int w = k1 >> 5; w >= (k0 >> 5); --w) {
      uint v = fetchWord(lvl, I, J, w) & wordMask(w, k0, k1);
      if (v != 0u) {
        return 32 * w + highestBit(v);
      }
    }
  }
  return -1;
}

// _at: coordinate of p(t) along one axis; no t * 0 with t = BIG (handles d = +/-0)
float at(float o, float d, float t) {
  return d == 0.0 ? o : o + t * d;
}

// _exit: parameter where the ray leaves cell i (size s) along one axis
float exitT(int i, float s, float o, float d) {
  if (d > 0.0) {
    return (float(i + 1) * s - o) / d;
  }
  if (d < 0.0) {
    return (float(i) * s - o) / d;
  }
  return BIG;                          // d = +/-0: never leaves
}

// _pick: the cell whose closed box holds c; on a face between two cells the
// one BEHIND the ray (closed start), or the `side` one when d == 0
int pick(float c, float invS, int lo, int hi, float d, int side) {
  float q = c * invS;                  // s is a power of two: exact
  int i = int(floor(q));
  if (q == float(i)) {
    if (d > 0.0 || (d == 0.0 && side == 0)) {
      i -= 1;
    }
  }
  return clamp(i, lo, hi);
}

// _cells in z cells of uZc bits, returned as the bit range they cover
// (clamped to the grid): x > y when the heights meet no cell
ivec2 zbits(float zlo, float zhi) {
  float inv = 1.0 / float(uZc);        // a power of two: exact
  int k0 = max(int(ceil(zlo * inv)) - 1, 0);
  int k1 = min(int(floor(zhi * inv)), uNcz - 1);
  return ivec2(k0 * uZc, min((k1 + 1) * uZc, uNz) - 1);
}

// _probe at level uFin: the closed cells of column (px, py) at height z,
// the corner probe; the hit cell or -1
int probe(int px, int py, float z, float dz, bool first) {
  ivec4 L = uLevel[uFin];
  if (px < 0 || py < 0 || px >= L.z || py >= L.w) {
    return -1;
  }
  ivec2 b = zbits(z, z);
  if (b.x > b.y) {
    return -1;
  }
  if (!first) {
    return columnAny(uFin, px, py, b.x, b.y) ? (b.x >> uZcShift) : -1;
  }
  int bit = firstSet(uFin, px, py, b.x, b.y, dz >= 0.0);
  return bit < 0 ? -1 : (bit >> uZcShift);
}

// _voxel_entry: where the ray enters z cell K of a column it entered at tIn;
// .y = 1 when that is the cell's z face, 0 when it is the column's side
vec2 zEntry(float tIn, int K, float oz, float dz) {
  float tz = -BIG;
  if (dz > 0.0) {
    tz = (float(K * uZc) - oz) / dz;
  } else if (dz < 0.0) {
    tz = (float((K + 1) * uZc) - oz) / dz;
  }
  return tz > tIn ? vec2(tz, 1.0) : vec2(tIn, 0.0);
}

// walk: one top-down walk of the pyramid from uTop over [tLo, tHi]
// (already clipped to the box); `first` false stops at any hit
Hit walk(vec3 o, vec3 d, float tLo, float tHi, int loAxis, int sideX, int sideY, bool first) {
  int sx = d.x > 0.0 ? 1 : (d.x < 0.0 ? -1 : 0);
  int sy = d.y > 0.0 ? 1 : (d.y < 0.0 ? -1 : 0);
  int lvl = uTop;
  float s = float(1 << uTop);          // cell size of the level, a power of two
  float invS = 1.0 / s;                // exact
  int X = uLevel[lvl].z;
  int Y = uLevel[lvl].w;
  float tIn = tLo;
  float zIn = at(o.z, d.z, tIn);
  int I = pick(at(o.x, d.x, tIn), invS, 0, X - 1, d.x, sideX);
  int J = pick(at(o.y, d.y, tIn), invS, 0, Y - 1, d.y, sideY);
  float tx = exitT(I, s, o.x, d.x);
  float ty = exitT(J, s, o.y, d.y);
  int axis = loAxis;
  for (int it = 0; it < uMaxIter; ++it) {
    float tNext = min(tx, ty);
    float tOut = min(tNext, tHi);
    float zOut = at(o.z, d.z, tOut);
    // cells past the last column of an odd level hold nothing
    if (I < X && J < Y) {
      ivec2 b = zbits(min(zIn, zOut), max(zIn, zOut));
      if (b.x <= b.y && columnAny(lvl, I, J, b.x, b.y)) {
        if (lvl == uFin) {
          Hit h;
          h.hit = true;
          if (!first) {
            h.t = tIn;
            h.cell = ivec3(I, J, b.x >> uZcShift);
            h.axis = axis;
            return h;
          }
          int K = firstSet(lvl, I, J, b.x, b.y, d.z >= 0.0) >> uZcShift;
          vec2 e = zEntry(tIn, K, o.z, d.z);
          h.t = e.x;
          h.cell = ivec3(I, J, K);
          h.axis = e.y > 0.5 ? 2 : axis;
          return h;
        }
        // DESCEND into the child holding p(tIn) (closed start)
        lvl -= 1;
        s *= 0.5;
        invS *= 2.0;
        X = uLevel[lvl].z;
        Y = uLevel[lvl].w;
        I = pick(at(o.x, d.x, tIn), invS, 2 * I, 2 * I + 1, d.x, sideX);
        J = pick(at(o.y, d.y, tIn), invS, 2 * J, 2 * J + 1, d.y, sideY);
        tx = exitT(I, s, o.x, d.x);
        ty = exitT(J, s, o.y, d.y);
        continue;
      }
    }
    // a ray parallel to z has no next column
    if (tNext > tHi || tNext >= BIG) {
      return noHit(-1);
    }
    bool up = false;
    if (tx <= ty) {
      if (tx == ty) {
        // corner probe: the ray passes exactly through a column edge; the
        // side column the x-then-y step skips is touched there only
        int sh = lvl - uFin;
        int px = sx > 0 ? ((I + 1) << sh) - 1 : (I << sh);
        int py = sy > 0 ? ((J + 1) << sh) : (J << sh) - 1;
        int K = probe(px, py, zOut, d.z, first);
        if (K >= 0) {
          Hit h;
          h.hit = true;
          h.t = tx;
          h.cell = ivec3(px, py, K);
          h.axis = 0;
          return h;
        }
      }
      I += sx;
      tIn = tx;
      zIn = zOut;
      axis = 0;
      if (I < 0 || I >= X) {
        return noHit(-1);
      }
      // ASCEND while the step left the parent block
      while (lvl < uTop && (I & 1) == (sx > 0 ? 0 : 1)) {
        I >>= 1;
        J >>= 1;
        lvl += 1;
        s *= 2.0;
        invS *= 0.5;
        up = true;
      }
      tx = exitT(I, s, o.x, d.x);
      if (up) {
        ty = exitT(J, s, o.y, d.y);
      }
    } else {
      J += sy;
      tIn = ty;
      zIn = zOut;
      axis = 1;
      if (J < 0 || J >= Y) {
        return noHit(-1);
      }
      while (lvl < uTop && (J & 1) == (sy > 0 ? 0 : 1)) {
        J >>= 1;
        I >>= 1;
        lvl += 1;
        s *= 2.0;
        invS *= 0.5;
        up = true;
      }
      ty = exitT(J, s, o.y, d.y);
      if (up) {
        tx = exitT(I, s, o.x, d.x);
      }
    }
    if (up) {
      X = uLevel[lvl].z;
      Y = uLevel[lvl].w;
    }
  }
  return noHit(-2);                    // iteration cap: reported, never silent
}

// _slab against [lo, hi]; `loAxis` becomes `axis` when this slab raised tLo
void slab(float o, float d, float lo, float hi, int axis,
          inout float tLo, inout float tHi, inout int loAxis) {
  if (d == 0.0) {                      // handles d = +/-0: parallel to the slab
    if (o < lo || o > hi) {
      tLo = 1.0;
      tHi = 0.0;
    }
    return;
  }
  float ta = (lo - o) / d;
  float tb = (hi - o) / d;
  if (ta > tb) {
    float tmp = ta;
    ta = tb;
    tb = tmp;
  }
  if (ta > tLo) {
    tLo = ta;
    loAxis = axis;
  }
  tHi = min(tHi, tb);
}

// _sides: both side runs only for a ray with d == 0 lying exactly on an
// inner grid plane; one side otherwise (the inner one on the box's faces)
int sides(float o, float d, float lo, float hi) {
  if (d == 0.0 && o == floor(o)) {
    if (o <= lo) {
      return 2;
    }
    if (o >= hi) {
      return 1;
    }
    return 3;
  }
  return 1;
}

// trace: the first (first = true) or any set cell met by the ray o + t d,
// t >= 0, inside the box
Hit trace(vec3 o, vec3 d, bool first) {
  float tLo = 0.0;
  float tHi = BIG;
  int loAxis = -1;
  slab(o.x, d.x, uBoxLo.x, uBoxHi.x, 0, tLo, tHi, loAxis);
  slab(o.y, d.y, uBoxLo.y, uBoxHi.y, 1, tLo, tHi, loAxis);
  slab(o.z, d.z, uBoxLo.z, uBoxHi.z, 2, tLo, tHi, loAxis);
  if (!(tLo <= tHi)) {
    return noHit(-1);
  }
  int runsX = sides(o.x, d.x, uBoxLo.x, uBoxHi.x);
  int runsY = sides(o.y, d.y, uBoxLo.y, uBoxHi.y);
  Hit best = noHit(-1);
  for (int r = 0; r < 4; ++r) {
    if (((runsX >> (r & 1)) & 1) == 0 || ((runsY >> (r >> 1)) & 1) == 0) {
      continue;
    }
    Hit h = walk(o, d, tLo, tHi, loAxis, r & 1, r >> 1, first);
    if (h.axis == -2) {
      return h;
    }
    if (h.hit) {
      if (!first) {
        return h;
      }
      if (!best.hit || h.t < best.t) {
        best = h;
      }
    }
  }
  return best;
}
