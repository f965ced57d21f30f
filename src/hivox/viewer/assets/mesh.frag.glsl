// mesh.frag.glsl: flat-shaded triangles (normal from the screen-space
// derivatives of the position), cut by the same clipping planes as the voxels.
precision highp float;

in vec3 vGrid;
uniform vec3 uPitch;
uniform vec3 uHead;
uniform vec3 uKey;
uniform vec3 uMeshColor;
uniform float uAlpha;
uniform vec3 uClipLo;                  // grid units; the voxels' clipping box
uniform vec3 uClipHi;
out vec4 outColor;

void main() {
  if (any(lessThan(vGrid, uClipLo)) || any(greaterThan(vGrid, uClipHi))) {
    discard;
  }
  vec3 pw = vGrid * uPitch;
  vec3 n = normalize(cross(dFdx(pw), dFdy(pw)));
  if (dot(n, uHead) < 0.0) {
    n = -n;                            // two-sided
  }
  float light = 0.25 + 0.4 * max(dot(n, uHead), 0.0) + 0.5 * max(dot(n, uKey), 0.0);
  outColor = vec4(clamp(uMeshColor * light, 0.0, 1.0), uAlpha);
}
