#version 450
// Vertices to grid units, in double precision: the geometry shader projects
// them and the fragment shaders test against them exactly.
in dvec3 in_pos;
out dvec3 v_pos;
uniform dvec3 u_origin;   // the grid's placement: grid units = (p - origin) / pitch,
uniform dvec3 u_pitch;    // (0, 0, 0) and (1, 1, 1) when the host converted already

void main()
{
    precise dvec3 u = (in_pos - u_origin) / u_pitch;
    v_pos = u;
}
