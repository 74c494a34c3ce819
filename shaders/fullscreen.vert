#version 330 core
// Full-screen quad. Each corner carries its camera-space ray to the far plane; the rasteriser
// interpolates it linearly, which is exact because the ray is linear in NDC.
in vec2 in_ndc;
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
out vec3 v_far_ray;

void main() {
    v_far_ray = vec3((in_ndc - u_ndc_offset) / u_ndc_scale, -1.0) * u_far;
    gl_Position = vec4(in_ndc, 0.0, 1.0);
}
