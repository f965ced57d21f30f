// hivox GL backend: the grid-unit maths shared by the voxelization shaders.
//
// A line-for-line port of hivox/_kernels/raster.py: the same operations in
// the same order, in double precision, every intermediate `precise` so that
// the compiler may not fuse or reorder them.  The GPU then rounds like the
// CPU (up to division, which GLSL does not promise to round correctly), so
// the voxel sets agree bit for bit, ties included, where division rounds
// correctly (Mesa llvmpipe), and up to floating-point ties elsewhere.
//
// Coordinates are GRID UNITS (voxel (i, j, k) is the closed box
// [i, i+1] x [j, j+1] x [k, k+1], see hivox/grid.py), often permuted into
// (a, b, c): a, b the pixel axes of a projection and c its depth axis.

// Stands for the CPU's inf (grid coordinates are far below it).
const double INF = 1.0e300LF;
const double TIE_PAD = 1.0e-9LF;    // raster.TIE_PAD
const double QMAX = 16777216.0LF;   // raster.QMAX: 2^24 grid units, no axis is longer

// Axes (a, b, c) of projection p, as indices into (x, y, z):
// 0 = along -z: pixels (x, y), depth z; 1 = -y: pixels (x, z), depth y;
// 2 = -x: pixels (y, z), depth x (the CPU's argument orders in
// raster.column_rows (-z, -y) and xproj_rows).
ivec3 proj_axes(int p)
{
    return p == 0 ? ivec3(0, 1, 2) : (p == 1 ? ivec3(0, 2, 1) : ivec3(1, 2, 0));
}

dvec3 permute(dvec3 v, int p)
{
    return p == 0 ? v.xyz : (p == 1 ? v.xzy : v.yzx);
}

// 2D edge functions of P against the edges AB, BC, CA (raster.edge_functions).
dvec3 edge_functions(dvec2 A, dvec2 B, dvec2 C, dvec2 P)
{
    precise double e0 = (B.x - A.x) * (P.y - A.y) - (B.y - A.y) * (P.x - A.x);
    precise double e1 = (C.x - B.x) * (P.y - B.y) - (C.y - B.y) * (P.x - B.x);
    precise double e2 = (A.x - C.x) * (P.y - C.y) - (A.y - C.y) * (P.x - C.x);
    return dvec3(e0, e1, e2);
}

// Twice the signed area of the projection of ABC on (a, b).
double projected_area(dvec3 A, dvec3 B, dvec3 C)
{
    precise double up = B.x - A.x;
    precise double uq = B.y - A.y;
    precise double vp = C.x - A.x;
    precise double vq = C.y - A.y;
    precise double area = up * vq - uq * vp;
    return area;
}

// Voxel index of a sample at grid coordinate d along an axis of n voxels, or
// -1 outside; a sample exactly on the max face belongs to the last voxel
// (raster.depth_index).
int depth_index(double d, int n)
{
    if (d < 0.0 || d > double(n))
        return -1;
    int k = int(floor(d));
    return k >= n ? n - 1 : k;
}

// Bits of word w covering the z indices k0..k1 (inclusive) (raster.word_mask).
uint word_mask(int w, int k0, int k1)
{
    int lo = max(k0 - 32 * w, 0);
    int hi = min(k1 - 32 * w, 31);
    if (lo > hi)
        return 0u;
    return (0xFFFFFFFFu >> uint(31 - hi)) & (0xFFFFFFFFu << uint(lo));
}

// ---- the separating-axis test as intervals (raster.edge_term and friends)
//
// An edge term (lo, hi, slope, plo, phi) holds for a box centre (pc, qc)
// iff plo <= pc <= phi and lo + slope * pc <= qc <= hi + slope * pc.

struct Term {
    double lo;
    double hi;
    double slope;
    double plo;
    double phi;
};

// raster.edge_term: the 2D separating axis m = (mp, mq) of a projected edge,
// ta, tb, tc the vertices' projections on it, boxes of half-widths (hp, hq).
Term edge_term(double mp, double mq, double ta, double tb, double tc, double hp, double hq)
{
    precise double r = hp * abs(mp) + hq * abs(mq) + TIE_PAD * (abs(mp) + abs(mq));
    precise double lo = min(ta, min(tb, tc)) - r;
    precise double hi = max(ta, max(tb, tc)) + r;
    if (abs(mq) > 1.0e-12LF * abs(mp)) {
        precise double inv = 1.0 / mq;
        precise double lo_i = lo * inv;
        precise double hi_i = hi * inv;
        precise double s = -mp * inv;
        if (mq > 0.0)
            return Term(lo_i, hi_i, s, -INF, INF);
        return Term(hi_i, lo_i, s, -INF, INF);
    }
    // m along p: the term bounds pc only, widened so that dropping qc never
    // loses a voxel
    precise double w = abs(mq) * QMAX;
    precise double lw = lo - w;
    precise double hw = hi + w;
    if (mp > 0.0) {
        precise double a = lw / mp;
        precise double b = hw / mp;
        return Term(-INF, INF, 0.0, a, b);
    }
    if (mp < 0.0) {
        precise double a = hw / mp;
        precise double b = lw / mp;
        return Term(-INF, INF, 0.0, a, b);
    }
    if (lw <= 0.0 && 0.0 <= hw)
        return Term(-INF, INF, 0.0, -INF, INF);
    return Term(-INF, INF, 0.0, INF, -INF);
}

// raster.projection_terms: the three edge terms of the triangle projected on
// (p, q) -- vertex coordinates (pa, qa), (pb, qb), (pc, qc).
void projection_terms(double pa, double qa, double pb, double qb, double pc, double qc,
                      double hp, double hq, out Term t0, out Term t1, out Term t2)
{
    precise double m0p = qa - qb;
    precise double m0q = pb - pa;
    precise double m1p = qb - qc;
    precise double m1q = pc - pb;
    precise double m2p = qc - qa;
    precise double m2q = pa - pc;
    precise double a0 = m0p * pa + m0q * qa;
    precise double a1 = m0p * pb + m0q * qb;
    precise double a2 = m0p * pc + m0q * qc;
    precise double b0 = m1p * pa + m1q * qa;
    precise double b1 = m1p * pb + m1q * qb;
    precise double b2 = m1p * pc + m1q * qc;
    precise double c0 = m2p * pa + m2q * qa;
    precise double c1 = m2p * pb + m2q * qb;
    precise double c2 = m2p * pc + m2q * qc;
    t0 = edge_term(m0p, m0q, a0, a1, a2, hp, hq);
    t1 = edge_term(m1p, m1q, b0, b1, b2, hp, hq);
    t2 = edge_term(m2p, m2q, c0, c1, c2, hp, hq);
}

// raster.apply_term: narrow [r.x, r.y] (empty when r.x > r.y).
dvec2 apply_term(dvec2 r, Term t, double pc)
{
    if (pc < t.plo || pc > t.phi)
        return dvec2(INF, -INF);
    precise double lo = t.lo + t.slope * pc;
    precise double hi = t.hi + t.slope * pc;
    return dvec2(max(r.x, lo), min(r.y, hi));
}

dvec2 apply_terms(Term t0, Term t1, Term t2, double pc, dvec2 r)
{
    r = apply_term(r, t0, pc);
    r = apply_term(r, t1, pc);
    return apply_term(r, t2, pc);
}

// raster.plane_term: the triangle-normal axis for boxes of half-widths h.
// Returns kind (1: centre z in [lo + sx xc + sy yc, hi + ...]; 0: plane
// parallel to z, |sx xc + sy yc - lo| <= hi; 2: degenerate, no plane).
int plane_term(dvec3 A, dvec3 B, dvec3 C, dvec3 h, out dvec4 t)
{
    precise double ux = B.x - A.x;
    precise double uy = B.y - A.y;
    precise double uz = B.z - A.z;
    precise double vx = C.x - A.x;
    precise double vy = C.y - A.y;
    precise double vz = C.z - A.z;
    precise double nx = uy * vz - uz * vy;
    precise double ny = uz * vx - ux * vz;
    precise double nz = ux * vy - uy * vx;
    t = dvec4(0.0);
    if (nx == 0.0 && ny == 0.0 && nz == 0.0)
        return 2;
    // all three vertices projected (raster.plane_term: n may be rounding noise)
    precise double ta = nx * A.x + ny * A.y + nz * A.z;
    precise double tb = nx * B.x + ny * B.y + nz * B.z;
    precise double tc = nx * C.x + ny * C.y + nz * C.z;
    precise double tmin = min(ta, min(tb, tc));
    precise double tmax = max(ta, max(tb, tc));
    precise double r = h.x * abs(nx) + h.y * abs(ny) + h.z * abs(nz) + TIE_PAD * (abs(nx) + abs(ny) + abs(nz));
    if (abs(nz) > 1.0e-12LF * (abs(nx) + abs(ny))) {
        precise double inv = 1.0 / nz;
        precise double lo = (tmin - r) * inv;
        precise double hi = (tmax + r) * inv;
        precise double sx = -nx * inv;
        precise double sy = -ny * inv;
        t = nz > 0.0 ? dvec4(lo, hi, sx, sy) : dvec4(hi, lo, sx, sy);
        return 1;
    }
    precise double w = 0.5 * (tmax - tmin) + r + abs(nz) * QMAX;
    t = dvec4(0.5 * (tmin + tmax), w, nx, ny);
    return 0;
}

// raster.apply_plane
dvec2 apply_plane(dvec2 r, int kind, dvec4 t, double xc, double yc)
{
    if (kind == 1) {
        precise double base = t.z * xc + t.w * yc;
        precise double lo = t.x + base;
        precise double hi = t.y + base;
        return dvec2(max(r.x, lo), min(r.y, hi));
    }
    if (kind == 0) {
        precise double s = t.z * xc + t.w * yc - t.x;
        if (abs(s) > t.y)
            return dvec2(INF, -INF);
    }
    return r;
}

// Whether cell c's centre lies in [r.x, r.y] (raster.centre_span), in
// double so that far geometry cannot overflow an int.
bool centre_in(dvec2 r, int c)
{
    return r.x <= r.y && ceil(r.x - 0.5) <= double(c) && floor(r.y - 0.5) >= double(c);
}

// The depth plane r = r0 + sp p + sq q over (p, q), for the raw hardware
// path's depth slopes, and the projected doubled area (raster.projected_area;
// 0: no fragment) in .w.  The exact path interpolates along row spans
// instead (line_span below), as the CPU does.
dvec4 depth_plane(dvec3 A, dvec3 B, dvec3 C)
{
    precise double up = B.x - A.x;
    precise double uq = B.y - A.y;
    precise double ur = B.z - A.z;
    precise double vp = C.x - A.x;
    precise double vq = C.y - A.y;
    precise double vr = C.z - A.z;
    precise double area = up * vq - uq * vp;
    if (area == 0.0)
        return dvec4(0.0);
    precise double n_p = uq * vr - ur * vq;
    precise double n_q = ur * vp - up * vr;
    precise double sp = -n_p / area;
    precise double sq = -n_q / area;
    precise double r0 = A.z - sp * A.x - sq * A.y;
    return dvec4(r0, sp, sq, area);
}

// raster._span_edge: fold where edge PQ (as (a, b, depth)) meets the line
// a = x into the span s = (b0, c0, b1, c1).
void span_edge(dvec3 P, dvec3 Q, double x, inout dvec4 s)
{
    if (P.x == Q.x) {
        if (P.x == x) {
            if (P.y < s.x) s.xy = P.yz;
            if (P.y > s.z) s.zw = P.yz;
            if (Q.y < s.x) s.xy = Q.yz;
            if (Q.y > s.z) s.zw = Q.yz;
        }
        return;
    }
    if (x < min(P.x, Q.x) || x > max(P.x, Q.x))
        return;
    precise double t = (x - P.x) / (Q.x - P.x);
    precise double b = P.y + t * (Q.y - P.y);
    precise double c = P.z + t * (Q.z - P.z);
    if (b < s.x) s.xy = dvec2(b, c);
    if (b > s.z) s.zw = dvec2(b, c);
}

// raster.line_span: where the line a = x crosses the closed triangle ABC,
// (b0, c0, b1, c1); b0 > b1 when it misses.
dvec4 line_span(dvec3 A, dvec3 B, dvec3 C, double x)
{
    dvec4 s = dvec4(INF, 0.0, -INF, 0.0);
    span_edge(A, B, x, s);
    span_edge(B, C, x, s);
    span_edge(C, A, x, s);
    return s;
}

// The paper's fragment rule at pixel (pi, qi) of the projection of the
// permuted triangle ABC (raster.column_rows / xproj_rows): the pixel centre
// in the exact interval where its row crosses the closed projected
// triangle, depth interpolated along the row's span (raster.span_depth),
// voxel by depth_index.  Returns the voxel index along c (-1: no
// fragment or outside the grid); `row_range` adds the rows' explicit
// [amin, amax] test of the -z and -y projections.
int sampled_fragment(dvec3 A, dvec3 B, dvec3 C, int pi, int qi, int n, bool row_range)
{
    dvec4 pl = depth_plane(A, B, C);
    if (pl.w == 0.0)
        return -1;
    double pc = double(pi) + 0.5;
    double qc = double(qi) + 0.5;
    if (row_range && (pc < min(A.x, min(B.x, C.x)) || pc > max(A.x, max(B.x, C.x))))
        return -1;
    Term t0, t1, t2;
    projection_terms(A.x, A.y, B.x, B.y, C.x, C.y, 0.0, 0.0, t0, t1, t2);
    dvec2 r = apply_terms(t0, t1, t2, pc, dvec2(min(A.y, min(B.y, C.y)), max(A.y, max(B.y, C.y))));
    if (!centre_in(r, qi))
        return -1;
    dvec4 s = line_span(A, B, C, pc);
    if (s.x > s.z)
        return -1;
    if (s.x == s.z)
        return depth_index(s.y, n);
    precise double t = min(max((qc - s.x) / (s.z - s.x), 0.0), 1.0);
    precise double d = s.y + t * (s.w - s.y);
    return depth_index(d, n);
}

// The conservative column (i, j) of triangle ABC (unpermuted, grid units)
// (raster.conservative_triangle): the range [k0, k1] of the voxels whose
// closed box meets the closed triangle, empty (k0 > k1) when none does.
// Indices clamped to [klo, khi] in double first.
ivec2 conservative_column(dvec3 A, dvec3 B, dvec3 C, int i, int j, int klo, int khi)
{
    // rows the triangle can touch (raster.triangle_row_span, closed cells)
    double xmin = min(A.x, min(B.x, C.x));
    double xmax = max(A.x, max(B.x, C.x));
    if (double(i) < ceil(xmin) - 1.0 || double(i) > floor(xmax))
        return ivec2(1, 0);
    Term a0, a1, a2, b0, b1, b2, c0, c1, c2;
    projection_terms(A.x, A.y, B.x, B.y, C.x, C.y, 0.5, 0.5, a0, a1, a2);
    projection_terms(A.x, A.z, B.x, B.z, C.x, C.z, 0.5, 0.5, b0, b1, b2);
    projection_terms(A.y, A.z, B.y, B.z, C.y, C.z, 0.5, 0.5, c0, c1, c2);
    dvec4 pt;
    int kind = plane_term(A, B, C, dvec3(0.5), pt);
    // box extents: [c, c+1] meets [min, max] iff c + 0.5 in [min - .5, max + .5]
    precise double ylo = min(A.y, min(B.y, C.y)) - 0.5;
    precise double yhi = max(A.y, max(B.y, C.y)) + 0.5;
    precise double zlo = min(A.z, min(B.z, C.z)) - 0.5;
    precise double zhi = max(A.z, max(B.z, C.z)) + 0.5;
    double xc = double(i) + 0.5;
    double yc = double(j) + 0.5;
    dvec2 y = apply_terms(a0, a1, a2, xc, dvec2(ylo, yhi));
    dvec2 z = apply_terms(b0, b1, b2, xc, dvec2(zlo, zhi));
    if (y.x > y.y || z.x > z.y || !centre_in(y, j))
        return ivec2(1, 0);
    dvec2 q = apply_terms(c0, c1, c2, yc, z);
    q = apply_plane(q, kind, pt, xc, yc);
    if (q.x > q.y)
        return ivec2(1, 0);
    double k0 = max(ceil(q.x - 0.5), double(klo));
    double k1 = min(floor(q.y - 0.5), double(khi));
    if (k0 > k1)
        return ivec2(1, 0);
    return ivec2(int(k0), int(k1));
}
