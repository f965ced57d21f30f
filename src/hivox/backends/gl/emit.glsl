// Geometry-shader output: the primitive's vertices permuted into the axes of
// its projection (flat, for the exact per-fragment tests), the projection,
// the face index, and its footprint in the tile's pixels.
//
// Footprints are grown so that the rasterizer's fragments are a SUPERSET of
// the pixels the CPU would touch; the fragment shader then decides exactly.
// A triangle is grown by moving each edge out by the support of the square
// [-h, h]^2 along its normal plus a margin eps, and its corners are cut by
// its grown bounding box through clip distances (Hasselgren, Akenine-Moller
// and Ohlsson, "Conservative rasterization", GPU Gems 2, 2005).  With h = 1/2
// this covers every pixel whose closed square meets the closed triangle
// (conservative rasterization by dilation); with h = 0 it covers every pixel
// centre within eps of it, which the fill rule and vertex snapping cannot
// lose.  Slivers whose grown corners would reach far fall back to a
// rectangle along their longest edge, primitives far outside the tile to
// their grown bounding box cut to the tile: correct (the fragment test is
// exact), only slower.
flat out dvec3 f_a;
flat out dvec3 f_b;
flat out dvec3 f_c;
flat out int f_proj;
flat out int f_face;
out gl_PerVertex {
    vec4 gl_Position;
    float gl_ClipDistance[4];
};

dvec3 g_a;
dvec3 g_b;
dvec3 g_c;
int g_proj = 0;
int g_face = 0;

const double MITER_LIMIT = 16.0;   // pixels a grown corner may move

// Emit one vertex at local pixel position X, clipped to `clip` (xmin, ymin, xmax, ymax).
void put(dvec2 X, dvec4 clip)
{
    // outputs are undefined after EmitVertex: set them for every vertex
    f_a = g_a;
    f_b = g_b;
    f_c = g_c;
    f_proj = g_proj;
    f_face = g_face;
    dvec2 ndc = X / dvec2(u_viewport) * 2.0 - 1.0;
    gl_Position = vec4(vec2(ndc), 0.0, 1.0);
    gl_ClipDistance[0] = float(X.x - clip.x);
    gl_ClipDistance[1] = float(clip.z - X.x);
    gl_ClipDistance[2] = float(X.y - clip.y);
    gl_ClipDistance[3] = float(clip.w - X.y);
#ifdef LAYERED
    gl_Layer = g_proj;   // the logic-op writer's layer of this projection
#endif
    EmitVertex();
}

bool outside_rect(dvec4 box, dvec2 rect)
{
    return box.z < 0.0 || box.w < 0.0 || box.x > rect.x || box.y > rect.y;
}

// The box (xmin, ymin, xmax, ymax) cut to the tile's rectangle (plus a pixel) as a quad.
void emit_box(dvec4 box, dvec2 rect)
{
    dvec4 b = dvec4(max(box.xy, dvec2(-1.0)), min(box.zw, rect + 1.0));
    dvec4 clip = dvec4(b.xy - 1.0, b.zw + 1.0);
    put(b.xy, clip);
    put(b.zy, clip);
    put(b.xw, clip);
    put(b.zw, clip);
    EndPrimitive();
}

bool far_away(dvec2 P, dvec2 rect)
{
    double far = 2.0 * max(rect.x, rect.y) + 64.0;
    return abs(P.x) > far || abs(P.y) > far;
}

// The rectangle along the longest edge of P0 P1 P2 that holds their hull's
// Minkowski sum with the square [-h, h]^2, plus eps: the footprint of slivers,
// segments (P2 = P1) and points (a square).
void emit_grown_hull(dvec2 P0, dvec2 P1, dvec2 P2, double h, double eps, dvec2 rect)
{
    double g = h + eps;
    dvec4 box = dvec4(min(P0, min(P1, P2)) - g, max(P0, max(P1, P2)) + g);
    if (outside_rect(box, rect))
        return;
    if (far_away(P0, rect) || far_away(P1, rect) || far_away(P2, rect)) {
        emit_box(box, rect);
        return;
    }
    dvec2 D = P1 - P0;
    if (dot(P2 - P1, P2 - P1) > dot(D, D))
        D = P2 - P1;
    if (dot(P0 - P2, P0 - P2) > dot(D, D))
        D = P0 - P2;
    double len = length(D);
    if (!(len > 0.0)) {
        emit_box(box, rect);   // a point: its square
        return;
    }
    dvec2 u = D / len;
    dvec2 n = dvec2(-u.y, u.x);
    double ru = h * (abs(u.x) + abs(u.y)) + eps;
    double rn = h * (abs(n.x) + abs(n.y)) + eps;
    double u0 = min(dot(u, P0), min(dot(u, P1), dot(u, P2))) - ru;
    double u1 = max(dot(u, P0), max(dot(u, P1), dot(u, P2))) + ru;
    double n0 = min(dot(n, P0), min(dot(n, P1), dot(n, P2))) - rn;
    double n1 = max(dot(n, P0), max(dot(n, P1), dot(n, P2))) + rn;
    dvec4 clip = dvec4(box.xy - eps, box.zw + eps);
    put(u0 * u + n0 * n, clip);
    put(u0 * u + n1 * n, clip);
    put(u1 * u + n0 * n, clip);
    put(u1 * u + n1 * n, clip);
    EndPrimitive();
}

// Triangle P0 P1 P2 (local pixel coordinates), grown by h and eps (see above).
void emit_grown_triangle(dvec2 P0, dvec2 P1, dvec2 P2, double h, double eps, dvec2 rect)
{
    double g = h + eps;
    dvec4 box = dvec4(min(P0, min(P1, P2)) - g, max(P0, max(P1, P2)) + g);
    if (outside_rect(box, rect))
        return;
    dvec2 P[3] = dvec2[3](P0, P1, P2);
    double area = (P1.x - P0.x) * (P2.y - P0.y) - (P1.y - P0.y) * (P2.x - P0.x);
    double scale = max(dot(P1 - P0, P1 - P0), max(dot(P2 - P1, P2 - P1), dot(P0 - P2, P0 - P2)));
    bool ok = abs(area) > 1.0e-9 * scale
              && !far_away(P0, rect) && !far_away(P1, rect) && !far_away(P2, rect);
    dvec2 V[3];
    if (ok) {
        double orient = area > 0.0 ? 1.0 : -1.0;
        dvec3 L[3];   // edge e: the line m . X = d, m its unit outward normal
        for (int e = 0; e < 3; e++) {
            dvec2 D = P[(e + 1) % 3] - P[e];
            dvec2 m = orient * dvec2(D.y, -D.x) / length(D);
            L[e] = dvec3(m, dot(m, P[e]) + h * (abs(m.x) + abs(m.y)) + eps);
        }
        for (int i = 0; i < 3; i++) {
            dvec3 l0 = L[(i + 2) % 3];   // the two grown edges meeting at P[i]
            dvec3 l1 = L[i];
            double det = l0.x * l1.y - l0.y * l1.x;
            V[i] = dvec2(l0.z * l1.y - l1.z * l0.y, l0.x * l1.z - l1.x * l0.z) / det;
            if (!(distance(V[i], P[i]) <= MITER_LIMIT))   // also catches det == 0
                ok = false;
        }
    }
    if (!ok) {
        emit_grown_hull(P0, P1, P2, h, eps, rect);
        return;
    }
    dvec4 clip = dvec4(box.xy - eps, box.zw + eps);
    put(V[0], clip);
    put(V[1], clip);
    put(V[2], clip);
    EndPrimitive();
}
