#version 330 core
// Half-resolution AO up to full resolution, guided by the G-buffer (the request option ao_resolution
// "half"). Half texel q was computed at full texel 2q (shaders/downsample.frag), so its surface point is the
// full G-buffer's there. A full-resolution pixel takes the 2x2 half-resolution samples around it: bilinear weights, each
// times how close the sample's surface point lies to the pixel's tangent plane (distance over the pixel's
// depth, against u_plane_sigma and u_depth_steps of the 16-bit depth in quadrature), so that samples
// across a depth edge, a crease or on another surface drop out and a wall seen at a grazing angle still
// interpolates along itself. When every sample drops out, the one nearest
// the plane is taken. NumPy twin: service/render/upsample.py.
// With BENT 1 the half-resolution bent normals (u_bent) come up with the same weights (u_bent_out, or the
// second colour target).
// With GUIDED_AO 1 (the denoiser ran: its last pass kept the guided texel, packing.glsl's guided_ao) a half
// texel holds its AO and depth together: one fetch a sample instead of the AO and the full G-buffer at 2q,
// and the AO reaches the upsample in 16 bits, not 8.
// With STORED_QUADS 1 (GL 4.2: compiled with #version 420) a fragment per half texel q writes the four full
// pixels 2q + (0|1, 0|1) with image stores (OUT_FORMAT: r8, or r32f for float AO): they read the same 2x2
// half texels, so a fragment fetches 4 of them instead of 16, and weighs them as the one-pixel pass does,
// bit for bit.
#include "packing.glsl"
#ifndef GUIDED_AO
#define GUIDED_AO 0
#endif
#ifndef STORED_QUADS
#define STORED_QUADS 0
#endif
#ifndef OUT_FORMAT
#define OUT_FORMAT r8
#endif
#ifndef BENT
#define BENT 0
#endif
const float ORTHO_DEPTH = 2.7474774;  // 1 / tan(20 degrees): upsample.py's ORTHO_DEPTH
uniform sampler2D u_ao;             // half resolution, NEAREST: R8, or (GUIDED_AO) the guided texel
uniform sampler2D u_gbuffer;        // the full-resolution G-buffer (NEAREST, texelFetch)
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
uniform float u_plane_sigma;
uniform float u_depth_steps;
uniform sampler2D u_bent;           // BENT: the half-resolution bent normals (RGBA16F xyz, not normalised)
#if STORED_QUADS
layout(OUT_FORMAT) uniform writeonly image2D u_out;  // the full-resolution AO (r8, or r32f for float AO)
layout(rgba16f) uniform writeonly image2D u_bent_out;  // BENT: and its bent normals
#else
layout(location = 0) out float f_ao;
#if BENT
layout(location = 1) out vec4 f_bent;
#endif
#endif

// The 2x2 half texels from q0: whether each holds a surface, its point (at the full texel it was computed
// at), its AO and (BENT) bent normal.
struct Taps {
    bool ok[4];
    vec3 p[4];
    float ao[4];
    vec3 bent[4];
};

Taps fetch_taps(ivec2 q0, vec2 size) {
    Taps taps;
    for (int k = 0; k < 4; ++k) {
        ivec2 q = q0 + ivec2(k & 1, k >> 1);
        ivec2 fq = min(2 * q, ivec2(size) - 1);  // the full texel it was computed at
#if GUIDED_AO
        vec4 g = texelFetch(u_ao, q, 0);
        taps.ok[k] = g.g < 1.0;  // not the background's depth/far
        taps.p[k] = point_at_depth(fq, g.g, size, u_ndc_scale, u_ndc_offset, u_far);
        taps.ao[k] = g.r;
#else
        vec4 tq = texelFetch(u_gbuffer, fq, 0);
        taps.ok[k] = !is_background(tq);
        taps.p[k] = texel_position(fq, tq, size, u_ndc_scale, u_ndc_offset, u_far);
        taps.ao[k] = texelFetch(u_ao, q, 0).r;
#endif
        taps.bent[k] = BENT == 1 ? texelFetch(u_bent, q, 0).xyz : vec3(0.0);
    }
    return taps;
}

// Full pixel px's AO (its G-buffer texel t, a surface) from the taps around it (q0: the first of them), and
// (BENT) its bent normal, weighed alike: (AO, bent xyz).
vec4 upsampled(ivec2 px, vec4 t, vec2 size, ivec2 q0, Taps taps) {
    vec3 p = texel_position(px, t, size, u_ndc_scale, u_ndc_offset, u_far);
    vec3 n = gbuffer_normal(t, px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    // Perspective: the plane distance over the pixel's depth. Orthographic: over the depth at which a 40
    // degree perspective frame is as tall as this one (ORTHO_DEPTH / ndc_scale.y), not the eye's distance,
    // which an orthographic view leaves free.
    float depth = ORTHOGRAPHIC == 1 ? ORTHO_DEPTH / u_ndc_scale.y : max(-p.z, 1e-6);
    float quantum = u_depth_steps * u_far / DEPTH_LEVELS / depth;
    float sigma = sqrt(u_plane_sigma * u_plane_sigma + quantum * quantum);
    // this pixel's centre in half-resolution texel coordinates (texel centres at integers: q at full 2q)
    vec2 uv = vec2(px) * 0.5;
    vec2 f = clamp(uv - vec2(q0), 0.0, 1.0);
    float sum = 0.0;
    float wsum = 0.0;
    float best = 1e30;
    float best_ao = 1.0;
    vec3 bent = vec3(0.0);
    vec3 best_bent = vec3(0.0);
    for (int k = 0; k < 4; ++k) {
        if (!taps.ok[k]) continue;
        ivec2 d = ivec2(k & 1, k >> 1);
        float dist = abs(dot(n, taps.p[k] - p)) / depth;
        float wb = (d.x == 1 ? f.x : 1.0 - f.x) * (d.y == 1 ? f.y : 1.0 - f.y);
        float w = wb * exp(-dist / sigma);
        sum += taps.ao[k] * w;
        wsum += w;
        if (BENT == 1) bent += taps.bent[k] * w;
        if (dist < best) { best = dist; best_ao = taps.ao[k]; best_bent = taps.bent[k]; }
    }
    return wsum > 1e-4 ? vec4(sum / wsum, bent / wsum) : vec4(best_ao, best_bent);
}

void main() {
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    ivec2 hsize = textureSize(u_ao, 0);
#if STORED_QUADS
    ivec2 q = ivec2(gl_FragCoord.xy);
    ivec2 q0 = clamp(q, ivec2(0), hsize - 2);  // floor(px / 2) for px = 2q and 2q + 1, clamped as below
    Taps taps = fetch_taps(q0, size);
    for (int k = 0; k < 4; ++k) {
        ivec2 px = 2 * q + ivec2(k & 1, k >> 1);
        if (px.x >= int(size.x) || px.y >= int(size.y)) continue;
        vec4 t = texelFetch(u_gbuffer, px, 0);
        vec4 up = is_background(t) ? vec4(1.0, 0.0, 0.0, 0.0) : upsampled(px, t, size, q0, taps);
        imageStore(u_out, px, vec4(up.x));
#if BENT
        imageStore(u_bent_out, px, vec4(up.yzw, 0.0));
#endif
    }
#else
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 t = texelFetch(u_gbuffer, px, 0);
    vec4 up = vec4(1.0, 0.0, 0.0, 0.0);
    if (!is_background(t)) {
        ivec2 q0 = clamp(ivec2(floor(vec2(px) * 0.5)), ivec2(0), hsize - 2);
        up = upsampled(px, t, size, q0, fetch_taps(q0, size));
    }
    f_ao = up.x;
#if BENT
    f_bent = vec4(up.yzw, 0.0);
#endif
#endif
}
