// fullscreen.vert.glsl: one triangle covering the canvas; the fragment
// shader makes its own ray from gl_FragCoord (no per-voxel geometry).
precision highp float;

void main() {
  // vertices (-1, -1), (3, -1), (-1, 3) from gl_VertexID: no buffer needed
  vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
  gl_Position = vec4(p, 0.0, 1.0);
}
