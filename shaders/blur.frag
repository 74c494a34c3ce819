#version 330 core
// One pass of the surface-aware denoiser (NumPy twin: service/render/denoise.py): taps along one axis at
// the filter's offsets (TAP_OFFSETS), u_step pixels apart (1 for the blur, 1 and 2 in its coarse schedule;
// 1, 2, 4 for the a-trous), each weighed by the kernel and by how well the neighbour lies on the centre
// pixel's surface:
//   - its distance h to the centre's tangent plane, in units of u_plane * R and u_depth_steps steps of the
//     16-bit depth added in quadrature (the step, far/65535, can exceed R for near objects, and a flat
//     surface rebuilt from quantised depth is off its own plane by up to a step): a slanted wall blurs
//     along itself in both directions (a relative-depth weight made streaks there: along one axis
//     neighbours differ a lot in depth on such a wall and got no weight);
//   - normal similarity, max(u_normal_floor, n0.nq)^(2^NORMAL_SQUARINGS): keeps convex edges, where the
//     other face passes near the tangent plane (a floor of 1 turns it off: where the 16-bit depth step is
//     a sizeable part of R, service/render/denoise.py's coarse schedule);
//   - with USE_EXTENT, its 3-D distance r, in units of u_extent * R: AO varies over about R, so the
//     filter's world footprint stays a fraction of R whatever R's size in pixels.
// weight = kernel[|k|] * exp(-h^2 - r^2) * similarity. With BENT defined the bent normals (RGBA16F, not
// normalised) are averaged with the same weights in the same pass.
//
// One texel a tap: the AO pass (packing.glsl: guided_ao) and every pass but the last (GUIDE_OUT) write the
// "guided" texel, AO beside what the weights need: (AO, depth/far, the G-buffer's two normal bytes), RGBA16
// (UNORM; 16 bits hold the depth code and the bytes exactly, and AO finer than the R16F it replaces) or
// RGBA32F for float AO and the float G-buffer; the last pass writes AO alone (R8 / R32F) for readback.
// Reading AO and the packed G-buffer from two textures, the second fetch cost about 30% of the pass (512²
// hemisphere on the bunny, interleaved; the normal term is now ~5% and the 3-D extent ~3%). exp is kept:
// the rational 1 / (1 + x + x²/2) cost 7% more (llvmpipe's exp is a polynomial; the divide is not cheap).
//
// The pipeline compiles one program per filter, normal encoding, bent-normal need and output, prepending
//   #define TAP_COUNT n, TAP_OFFSETS int[n](...), NORMAL_SQUARINGS n, USE_EXTENT 0|1, GUIDE_OUT 0|1,
//   ORTHOGRAPHIC 0|1, VIEW_ENCODING 0|1 (and BENT)
// because llvmpipe runs both sides of a branch on a uniform; the tap loop is unrolled over the constant
// offsets, the neighbour's position is its depth times the centre's ray plus k ray steps, the power is
// squarings.
#include "packing.glsl"

#ifndef TAP_COUNT
#define TAP_COUNT 4
#define TAP_OFFSETS int[4](-2, -1, 1, 2)
#endif
#ifndef GUIDE_OUT
#define GUIDE_OUT 0
#endif
const int OFFSETS[TAP_COUNT] = TAP_OFFSETS;  // the taps besides the centre, in steps

uniform sampler2D u_ao;        // guided texel (AO, depth/far, normal bytes), NEAREST, read with texelFetch
uniform sampler2D u_bent_in;   // RGBA16F bent normals (xyz), with BENT
uniform ivec2 u_direction;     // (1,0) or (0,1)
uniform int u_step;            // pixels between taps
uniform float u_kernel[3];     // weight of tap |k|, k = 0, 1, 2
uniform float u_radius;        // AO radius R, world units
uniform float u_plane;         // tangent-plane distance scale, fraction of R
uniform float u_depth_steps;   // and in steps of the 16-bit depth, added in quadrature
uniform float u_extent;        // 3-D distance scale, fraction of R (USE_EXTENT)
uniform float u_normal_floor;  // floor of n0.nq: 1e-4, or 1 (no normal weight)
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
#if GUIDE_OUT
layout(location = 0) out vec4 f_ao;  // the guided texel again, for the next pass
#else
layout(location = 0) out float f_ao;
#endif
#ifdef BENT
layout(location = 1) out vec4 f_bent;
#endif

// Camera-space point of texel q's centre at depth/far d, either projection: linear in q for a given d
// (perspective: the texel's ray times d; orthographic: the texel's own x, y and z = -far d).
vec3 texel_point(vec2 q, vec2 size, float d) {
    if (ORTHOGRAPHIC == 1) {
        vec2 ndc = (q + 0.5) / size * 2.0 - 1.0;
        return vec3((ndc - u_ndc_offset) / u_ndc_scale, -u_far * d);
    }
    return far_ray(q, size, u_ndc_scale, u_ndc_offset, u_far) * d;
}

void write_ao(float ao, vec4 t) {
#if GUIDE_OUT
    f_ao = vec4(ao, t.gba);
#else
    f_ao = ao;
#endif
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    ivec2 isize = textureSize(u_ao, 0);
    vec2 size = vec2(isize);
    vec4 t = texelFetch(u_ao, px, 0);
#ifdef BENT
    f_bent = vec4(0.0);
    vec3 bent = vec3(0.0);
#endif
    if (t.g >= 1.0) { write_ao(1.0, t); return; }  // background: depth/far 1
    // The normal bytes where the G-buffer holds them (packing.glsl's unpack_normal reads .rg)
    vec3 n0 = gbuffer_normal(vec4(t.ba, 0.0, 0.0), px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    // A neighbour k taps away at depth d is at base0 + k base_step + d (ray0 + k ray_step)
    vec3 base0 = texel_point(vec2(px), size, 0.0);
    vec3 ray0 = texel_point(vec2(px), size, 1.0) - base0;
    vec2 q1 = vec2(px + u_direction * u_step);
    vec3 base_step = texel_point(q1, size, 0.0) - base0;
    vec3 ray_step = texel_point(q1, size, 1.0) - base_step - base0 - ray0;
    vec3 p0 = base0 + ray0 * t.g;
    float plane = u_plane * u_radius;
    float quantum = u_depth_steps * u_far / DEPTH_LEVELS;
    float inv_plane = inversesqrt(max(plane * plane + quantum * quantum, 1e-30));
#if USE_EXTENT
    float inv_extent = 1.0 / max(u_extent * u_radius, 1e-30);
#endif
    // The centre tap lies on its own plane with its own normal: its weight is the kernel's alone.
    float wsum = u_kernel[0];
    float sum = t.r * wsum;
#ifdef BENT
    bent = texelFetch(u_bent_in, px, 0).xyz * wsum;
#endif
    for (int j = 0; j < TAP_COUNT; ++j) {
        int i = OFFSETS[j];
        ivec2 q = px + u_direction * (i * u_step);
        bool inside = all(greaterThanEqual(q, ivec2(0))) && all(lessThan(q, isize));
        q = clamp(q, ivec2(0), isize - 1);
        vec4 tq = texelFetch(u_ao, q, 0);
        vec3 d = base0 + float(i) * base_step + (ray0 + float(i) * ray_step) * tq.g - p0;
#if VIEW_ENCODING
        vec3 nq = unpack_normal_view(vec4(tq.ba, 0.0, 0.0), pixel_to_eye(vec2(q), size, u_ndc_scale, u_ndc_offset));
#else
        vec2 xy = tq.ba * 2.0 - 1.0;  // unpack_normal without its normalize: unit up to rounding
        vec3 nq = vec3(xy, sqrt(max(0.0, 1.0 - dot(xy, xy))));
#endif
        float h = dot(n0, d) * inv_plane;
#if USE_EXTENT
        float r2 = dot(d, d) * (inv_extent * inv_extent);
#else
        const float r2 = 0.0;
#endif
        float c = max(dot(n0, nq), u_normal_floor);
        for (int s = 0; s < NORMAL_SQUARINGS; ++s) c *= c;
        float w = (inside && tq.g < 1.0) ? u_kernel[abs(i)] * exp(-h * h - r2) * c : 0.0;
        sum += tq.r * w;
#ifdef BENT
        bent += texelFetch(u_bent_in, q, 0).xyz * w;
#endif
        wsum += w;
    }
    // kernel[0] > 0, so wsum > 0.
    write_ao(sum / max(wsum, 1e-30), t);
#ifdef BENT
    f_bent = vec4(bent / max(wsum, 1e-30), 0.0);
#endif
}
