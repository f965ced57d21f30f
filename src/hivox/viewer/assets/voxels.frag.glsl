// voxels.frag.glsl: one ray per pixel through the bit-packed grid
// (traverse.glsl), shaded from the hit face, or, compiled with HIVOX_INDEX,
// the hit cell itself as integers (the pick and the test's read-back).
// viewer.js prepends "#version 300 es", the defines and traverse.glsl
// (which sets the precisions).

// the camera model of hivox/viewer/camera.py, in grid units:
// o = uO0 + fx uOX + fy uOY, d = uD0 + fx uDX + fy uDY, (fx, fy) = gl_FragCoord.xy
uniform vec3 uO0;
uniform vec3 uOX;
uniform vec3 uOY;
uniform vec3 uD0;
uniform vec3 uDX;
uniform vec3 uDY;
uniform vec2 uPixel;                   // added to gl_FragCoord (the 1 x 1 pick pass)
uniform vec3 uCutLo;                   // 1 where the box's min face on that axis is a clipping plane
uniform vec3 uCutHi;                   // the same for the max faces

#ifdef HIVOX_INDEX
// .x = 1 | face axis + 1 << 1 | cut << 3 | sign of the face normal << 4 (0 when missed,
// 0x80000000 when the walk met its iteration cap); .yzw = the hit cell (I, J, K)
out uvec4 outIndex;
#else
uniform vec3 uPitch;                   // world size of a fine voxel
uniform vec3 uHead;                    // world unit vector toward the eye (the headlight)
uniform vec3 uKey;                     // world unit vector toward the key light
uniform vec3 uKeyGrid;                 // the same direction in grid units (the shadow ray)
uniform vec3 uColor;
uniform vec3 uCutColor;
uniform vec3 uBackground;
uniform bool uShadows;
uniform bool uEdges;
uniform vec2 uDepthRange;              // world distances to fade over (depth cue)
out vec4 outColor;
#endif

// whether the hit entered through a clipping plane (at the walk's start)
bool cutFace(Hit h, vec3 d) {
  if (h.axis < 0) {
    return false;
  }
  float dir = d[h.axis];
  return dir > 0.0 ? uCutLo[h.axis] > 0.5 : uCutHi[h.axis] > 0.5;
}

void main() {
  vec2 f = gl_FragCoord.xy + uPixel;
  vec3 o = uO0 + f.x * uOX + f.y * uOY;
  vec3 d = uD0 + f.x * uDX + f.y * uDY;
  Hit h = trace(o, d, true);
  // a hit on a box face counts as a cut only when the walk started there
  bool cut = false;
  if (h.hit && h.axis >= 0) {
    vec3 p0 = o + h.t * d;
    float plane = d[h.axis] > 0.0 ? uBoxLo[h.axis] : uBoxHi[h.axis];
    cut = cutFace(h, d) && abs(p0[h.axis] - plane) < 1e-3;
  }
#ifdef HIVOX_INDEX
  if (h.axis == -2) {
    outIndex = uvec4(0x80000000u, 0u, 0u, 0u);
  } else if (!h.hit) {
    outIndex = uvec4(0u);
  } else {
    uint flags = 1u | (uint(h.axis + 1) << 1) | (cut ? 8u : 0u);
    if (h.axis >= 0 && d[h.axis] < 0.0) {
      flags |= 16u;                    // the face's normal points to +axis
    }
    outIndex = uvec4(flags, uvec3(h.cell));
  }
#else
  if (!h.hit) {
    // the iteration cap shows as magenta, never as background
    outColor = vec4(h.axis == -2 ? vec3(1.0, 0.0, 1.0) : uBackground, 1.0);
    return;
  }
  vec3 dw = normalize(d * uPitch);     // world direction of the ray
  vec3 n = -dw;                        // a ray starting inside a cell faces the eye
  if (h.axis >= 0) {
    n = vec3(0.0);
    n[h.axis] = d[h.axis] > 0.0 ? -1.0 : 1.0;
  }
  vec3 p = o + h.t * d;                // grid units
  float head = max(dot(n, uHead), 0.0);
  float key = max(dot(n, uKey), 0.0);
  if (uShadows && key > 0.0) {
    // a hard shadow through the same walk: any set cell toward the key light
    // from 1/64 voxel off the face (float32 carries ~2e-4 voxel at 2048)
    Hit s = trace(p + n * (1.0 / 64.0), uKeyGrid, false);
    if (s.hit) {
      key = 0.0;
    }
  }
  vec3 base = cut ? uCutColor : uColor;
  // the faces of different axes keep a slightly different tone even
  // where both lights hit them alike
  float tone = h.axis == 2 ? 1.0 : (h.axis == 1 ? 0.94 : 0.88);
  float light = 0.2 + 0.36 * head + 0.66 * key;
  vec3 c = base * light * tone;
  // mild depth cue
  float dist = length((p - o) * uPitch);
  float cue = 1.0 - 0.22 * clamp((dist - uDepthRange.x) / max(uDepthRange.y - uDepthRange.x, 1e-30), 0.0, 1.0);
  c *= cue;
  if (uEdges && h.axis >= 0) {
    // dark cell edges once a cell spans several pixels: distance to the
    // face's border against the pixel's footprint there
    float cs = float(1 << uFin);
    vec3 size = vec3(cs, cs, float(uZc));
    vec3 local = (p - vec3(h.cell) * size) / size;
    vec3 border = min(local, 1.0 - local);
    border[h.axis] = 1.0;
    float foot = (length(uOX) + h.t * length(uDX)) / min(size.x, size.z);   // cell units per pixel
    float edge = min(border.x, min(border.y, border.z));
    if (foot < 0.125) {                // cells of 8 pixels or more
      c *= mix(0.72, 1.0, smoothstep(0.6 * foot, 1.2 * foot, edge));
    }
  }
  outColor = vec4(clamp(c, 0.0, 1.0), 1.0);
#endif
}
