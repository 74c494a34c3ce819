#version 330 core
in vec3 in_position;
in vec3 in_normal;
uniform mat4 u_view;
uniform mat4 u_proj;
out vec3 v_pos;     // camera space
out vec3 v_normal;  // camera space

void main() {
    vec4 p = u_view * vec4(in_position, 1.0);
    v_pos = p.xyz;
    // The view is rigid (validated), so its rotation transforms normals too.
    v_normal = mat3(u_view) * in_normal;
    gl_Position = u_proj * p;
}
