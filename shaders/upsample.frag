#version 330 core
// Half-resolution AO up to full resolution, guided by the G-buffer (the request option ao_resolution
// "half"). Half texel q was computed at full texel 2q (shaders/downsample.frag), so its surface point is the
// full G-buffer's there. A full-resolution pixel takes the 2x2 half-resolution samples around it: bilinear weights, each
// times how close the sample's surface point lies to the pixel's tangent plane (distance over the pixel's
// depth, against u_plane_sigma), so that samples across a depth edge or on another surface drop out and a
// wall seen at a grazing angle still interpolates along itself. When every sample drops out, the one nearest
// the plane is taken. NumPy twin: service/render/upsample.py.
// With GUIDED_AO 1 (the denoiser ran: its last pass kept the guided texel, packing.glsl's guided_ao) a half
// texel holds its AO and depth together: one fetch a sample instead of the AO and the full G-buffer at 2q,
// and the AO reaches the upsample in 16 bits, not 8.
#include "packing.glsl"
#ifndef GUIDED_AO
#define GUIDED_AO 0
#endif
uniform sampler2D u_ao;             // half resolution, NEAREST: R8, or (GUIDED_AO) the guided texel
uniform sampler2D u_gbuffer;        // the full-resolution G-buffer (NEAREST, texelFetch)
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
uniform float u_plane_sigma;
out float f_ao;

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    ivec2 hsize = textureSize(u_ao, 0);
    vec4 t = texelFetch(u_gbuffer, px, 0);
    if (is_background(t)) { f_ao = 1.0; return; }
    vec3 p = texel_position(px, t, size, u_ndc_scale, u_ndc_offset, u_far);
    vec3 n = gbuffer_normal(t, px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    float depth = max(-p.z, 1e-6);
    // this pixel's centre in half-resolution texel coordinates (texel centres at integers: q at full 2q)
    vec2 uv = vec2(px) * 0.5;
    ivec2 q0 = clamp(ivec2(floor(uv)), ivec2(0), hsize - 2);
    vec2 f = clamp(uv - vec2(q0), 0.0, 1.0);
    float sum = 0.0;
    float wsum = 0.0;
    float best = 1e30;
    float best_ao = 1.0;
    for (int k = 0; k < 4; ++k) {
        ivec2 d = ivec2(k & 1, k >> 1);
        ivec2 q = q0 + d;
        ivec2 fq = min(2 * q, ivec2(size) - 1);  // the full texel it was computed at
#if GUIDED_AO
        vec4 g = texelFetch(u_ao, q, 0);
        if (g.g >= 1.0) continue;  // the background's depth/far
        vec3 pq = point_at_depth(fq, g.g, size, u_ndc_scale, u_ndc_offset, u_far);
        float ao = g.r;
#else
        vec4 tq = texelFetch(u_gbuffer, fq, 0);
        if (is_background(tq)) continue;
        vec3 pq = texel_position(fq, tq, size, u_ndc_scale, u_ndc_offset, u_far);
        float ao = texelFetch(u_ao, q, 0).r;
#endif
        float dist = abs(dot(n, pq - p)) / depth;
        float wb = (d.x == 1 ? f.x : 1.0 - f.x) * (d.y == 1 ? f.y : 1.0 - f.y);
        float w = wb * exp(-dist / u_plane_sigma);
        sum += ao * w;
        wsum += w;
        if (dist < best) { best = dist; best_ao = ao; }
    }
    f_ao = wsum > 1e-4 ? sum / wsum : best_ao;
}
