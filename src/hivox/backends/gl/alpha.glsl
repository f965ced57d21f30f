// Alpha test (raster.alpha_kept / raster.texel_alpha): per-corner texture
// coordinates of every face, the alpha image as an r32f texture (texel
// (x, y) = image row y, column x: row 0 is the TOP of the image, v points
// up), nearest texel, repeat wrap; fragments below the threshold are killed.
layout(std430, binding = 0) readonly buffer CornerUV {
    double u_uv[];   // (F, 3, 2): face f, corner c, component t at 6 f + 2 c + t
};
uniform sampler2D u_alpha;
uniform float u_threshold;

// floor(x) mod n for a whole number x (Python's %: never negative)
int wrap(double x, int n)
{
    return int(x - double(n) * floor(x / double(n)));
}

float texel_alpha(double u, double v)
{
    ivec2 size = textureSize(u_alpha, 0);
    int x = wrap(floor(u * double(size.x)), size.x);
    int y = wrap(floor((1.0 - v) * double(size.y)), size.y);
    return texelFetch(u_alpha, ivec2(x, y), 0).r;
}

bool alpha_kept(int f, dvec3 w)
{
    int o = 6 * f;
    precise double u = w.x * u_uv[o] + w.y * u_uv[o + 2] + w.z * u_uv[o + 4];
    precise double v = w.x * u_uv[o + 1] + w.y * u_uv[o + 3] + w.z * u_uv[o + 5];
    return texel_alpha(u, v) >= u_threshold;
}
