// mesh.vert.glsl: the input mesh's triangles beside the voxels (toggle
// "mesh"), vertices in the grid units of the grid shown.
precision highp float;

in vec3 aPosition;                     // grid units
uniform mat4 uViewProj;                // grid units -> clip space (viewer.js, meshMatrix)
out vec3 vGrid;

void main() {
  vGrid = aPosition;
  gl_Position = uViewProj * vec4(aPosition, 1.0);
}
