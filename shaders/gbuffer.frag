#version 330 core
#include "packing.glsl"
in vec3 v_pos;
in vec3 v_normal;
uniform float u_far;
out vec4 f_gbuffer;

void main() {
    vec3 n = v_normal;
    float len = length(n);
    // Interpolation of opposite normals can cancel; fall back to the face's own normal.
    n = len > 1e-6 ? n / len : normalize(cross(dFdx(v_pos), dFdy(v_pos)));
    // Winding is not trusted (inverted or mixed meshes are common): face the viewer.
    if (dot(n, v_pos) > 0.0) n = -n;
    f_gbuffer = pack_gbuffer(n, -v_pos.z / u_far);
}
