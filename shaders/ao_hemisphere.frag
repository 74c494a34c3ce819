#version 330 core
// Classic normal-oriented hemisphere SSAO (Crytek / LearnOpenGL lineage), reading only the packed G-buffer.
#include "packing.glsl"
const int MAX_SAMPLES = 256;

in vec3 v_far_ray;
uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
uniform sampler2D u_noise;     // 4x4 tiled rotation vectors in RG (unorm, mapped to [-1,1])
uniform vec3 u_kernel[MAX_SAMPLES];
uniform int u_samples;
uniform float u_radius;        // world units
uniform float u_bias;          // fraction of the radius
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
out float f_ao;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    vec4 t = texelFetch(u_gbuffer, px, 0);
    if (is_background(t)) { f_ao = 1.0; return; }
    vec3 p = v_far_ray * unpack_depth01(t);
    vec3 n = unpack_normal(t);

    vec2 r = texelFetch(u_noise, px % 4, 0).rg * 2.0 - 1.0;
    vec3 rnd = vec3(r, 0.0);
    vec3 tangent = rnd - n * dot(rnd, n);
    // A rotation vector parallel to n leaves no tangent: pick any perpendicular.
    if (dot(tangent, tangent) < 1e-6) tangent = abs(n.x) < 0.9 ? cross(n, vec3(1, 0, 0)) : cross(n, vec3(0, 1, 0));
    tangent = normalize(tangent);
    mat3 tbn = mat3(tangent, cross(n, tangent), n);

    // Lift the sample off the surface along the normal: quantised depth and 8-bit normals otherwise
    // put samples of a flat surface behind itself (acne at grazing angles).
    vec3 origin = p + n * (u_bias * u_radius);
    float occlusion = 0.0;
    for (int i = 0; i < u_samples; ++i) {
        vec3 s = origin + tbn * u_kernel[i] * u_radius;
        if (s.z >= 0.0) continue;
        vec2 tc = project_to_texel(s, size, u_ndc_scale, u_ndc_offset);
        if (any(lessThan(tc, vec2(0.0))) || any(greaterThanEqual(tc, size))) continue;
        ivec2 q = ivec2(tc);
        vec4 ts = texelFetch(u_gbuffer, q, 0);
        if (is_background(ts)) continue;
        vec3 ps = far_ray(vec2(q), size, u_ndc_scale, u_ndc_offset, u_far) * unpack_depth01(ts);
        // The depth test "scene in front of the sample", made at the fetched texel's centre rather than at
        // the sample's own sub-pixel position: along one ray, being in front is being higher above p's
        // tangent plane. Comparing heights keeps a flat surface from occluding itself through texel
        // snapping, which at grazing angles spans more depth than any bias.
        float scene_height = dot(n, ps - p);
        float sample_height = dot(n, s - p);
        // Range check: an occluder far in front of the point (another object) does not count.
        float range = smoothstep(0.0, 1.0, u_radius / max(abs(p.z - ps.z), 1e-12));
        occlusion += (scene_height > sample_height ? 1.0 : 0.0) * range;
    }
    f_ao = 1.0 - occlusion / float(u_samples);
}
