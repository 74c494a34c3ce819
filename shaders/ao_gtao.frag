#version 330 core
// Ground-truth-based AO (Jimenez et al. 2016), following the structure of Intel's XeGTAO, reading only the
// packed G-buffer. Estimates AO = 1/pi ∫ V_R(w) max(0, n·w) dw.
//
// The hemisphere is parametrised by slices: planes through the view vector v, at screen angle phi, with
// theta the angle from v inside a slice (dw = |sin theta| dtheta dphi, phi in [0, pi)). In each slice two
// horizons are searched, one on each side: the largest cosine (to v) of the horizon each rebuilt surface
// point implies, faded towards the lowest possible horizon by a distance falloff. With gamma the angle of
// the normal projected into the slice and |n_p| its length, n·w = |n_p| cos(theta - gamma), and the visible
// arc [h0, h1] integrates in closed form:
//   ∫_0^{h} cos(theta - gamma) |sin theta| dtheta = (cos gamma + 2 h sin gamma - cos(2h - gamma)) / 4
// and AO = the mean over slices of |n_p| (a(h0) + a(h1)). For the open hemisphere (h = gamma ± pi/2) a slice
// gives |n_p| (cos gamma + gamma sin gamma), whose mean over phi is exactly 1 on the view axis (within 3% 23
// degrees off it: service/render/horizon_weights.py, its NumPy twin, and its test), so AO is estimated as 1 -
// mean over slices of |n_p| (open - a(h0) - a(h1)): exactly 1 where nothing occludes, and unbiased at any
// slice count. Dividing the visible sum by the open one (as before) weighed each slice's occluded share by 1
// instead of |n_p| open(gamma): with one slice a pixel (16 samples) its expectation was not the many-slice
// one, and more slices changed the answer, not the noise (pooled at 256², training / held-out: 16 samples
// 24.18 / 24.76 -> 24.36 / 25.10 dB, as 32 samples gave 24.37 / 25.15; its 512² image against its own
// 256-sample one, 9-33 px band, 9.9 -> 3.5 thousandths RMS). The noise from tile to tile rose
// (tests/gl/test_jitter.py: the cornell-box's blotch 4.9 -> 6.1), the error in that band against the truth
// fell on all four samples (cornell-box 19.0 -> 17.1).
//
// Slices drawn by their weight (IMPORTANCE; packing.glsl: slice_bins, slice_angle, with hbao): on a surface
// seen at a slant |n_p| runs from near 0 to 1 over the half turn, so with one slice a pixel drawn evenly what
// a pixel adds changed with its rotation as much as with its occluders. The slice angle is now drawn from the
// density of 8 bins of |n_p| (the pixel's rotation its quantile) and weighs |n_p| over its bin's: about 1, the
// same expectation. Measured against even slices: the noise on the cornell-box sample at 512² (one frame less
// the mean of 8 with the tile rolled; RMS, the worst window's blotch, thousandths) 4.22, 5.77 -> 3.74, 4.70;
// pooled at 256² (54 views, training / held-out) 24.81 / 26.54 -> 24.83 / 26.53 dB; the samples at 512²
// (still-life / cornell-box / stairs / crease) 27.73 / 23.08 / 33.76 / 38.66 -> 27.69 / 23.05 / 33.83 / 38.51;
// tests/gl/test_stability.py's depth clusters lower (at 10 units 0.074 -> 0.055 RMSE at 80²); the AO pass
// 1.00-1.03x (256² chart views and the cornell-box at 512², interleaved against the shader before it).
//
// Thin-occluder compensation (XeGTAO's heuristic): the falloff distance scales the depth component of the
// sample offset by (1 + thickness), so samples well in front of or behind the point (thin objects, other
// surfaces) fade out sooner. Steps along a slice are distributed as s^power (power > 1 crowds them near
// the centre, where the horizon matters most).
//
// Thin occluders seen edge-on: the guess above fades a sample by its depth offset, right for a slat seen
// face-on (the space behind it is free) but wrong for a wall receding from a crease, whose samples lie far in
// front of p because the wall itself spans that depth: the Cornell box's back wall beside its side walls, a
// floor beside a stair's riser, read too open. So a sample's share of the thickness falls with the square of
// |n_s.v_s| (its own normal and view ray) to EDGE_FLOOR where it is seen edge-on, unless p lies behind its
// plane (n_s.(p - s) <= 0: not a face that p sees). Two samples cannot tell a wall that reaches the crease
// from a slat's side face that stops short of it (the fence), so the guess keeps a floor: EDGE_FLOOR 0, 0.375,
// 0.5, 1 (as before) gave docs/stability.md's thin fence 0.0592, 0.0554, 0.0529, 0.0501 (issue 11's
// baseline: 0.0539) and pooled PSNR at 256² (54 views, training / held-out) 24.31 / 25.70, 24.30 / 25.49,
// 24.30 / 25.42, 24.36 / 25.10 dB; at 0.5, 52 of the 54 views gained (median +0.24 dB; slats/front -1.0),
// the samples at 512² (docs/samples.md: still-life / cornell-box / stairs / crease) 27.6 / 21.3 / 32.9 / 36.7
// -> 27.7 / 21.7 / 33.4 / 38.2 dB; the AO pass 1.09x, the frame 1.05x (256² chart views and the cornell-box at
// 512², one interleaved run of 7 rounds).
//
// The solid behind a sample beyond R, as hbao's (shaders/ao_hbao.frag says why; packing.glsl: behind_span): a
// sample past the radius above the tangent plane stands for a solid BEHIND_R x R deep along its eye ray (at most
// BEHIND_DEPTH of its depth), whose three points within R give the side a horizon as samples do, at their true
// distance; the guess holds only if the side's next sample is no deeper than that thickness behind it
// (BEHIND_NEXT: behind a slat lies the wall, far deeper), and each side takes its first guess that held, after the
// march. XeGTAO's thickness heuristic above still fades what lies in front within R. Measured (pooled at 256², 54
// views, training / held-out): 24.30 / 25.42 -> 24.81 / 26.54 dB (in the march, every guess: 0.5 R 24.85 / 26.62,
// 0.75 R 24.83 / 26.50, 1 R 24.76 / 26.13; without the next sample's say 24.69 / 26.27 and the fence 0.0676, past
// issue 11's baseline 0.0539); docs/stability.md 84 better, 0 worse against 309f744 (against the run before,
// better: the corner 0.0250 -> 0.0219, the depth cluster at 1 0.0659 -> 0.0399, fov 90 0.0673 -> 0.0447, the
// bad-geometry rows 0.068 -> 0.037; worse: the fence 0.0529 -> 0.0553, near-cut 0.0430 -> 0.0439, the 16 frames
// 0.0374 -> 0.0392); sphere-floor/low (the contact shadow issue 11 named) 0.0924 -> 0.0536 RMSE at 128²; the
// samples at 512² (still-life / cornell-box / stairs / crease) 27.73 / 21.68 / 33.42 / 38.19 -> 27.73 / 23.08 /
// 33.76 / 38.66 dB; the AO pass 1.12-1.34x (256² chart views and the cornell-box at 512², interleaved against the
// shader before it in one process, three runs on a loaded host).
//
// Refinement (REFINE), as hbao's (shaders/ao_hbao.frag says why): per side, the interval where a surface
// above the tangent plane first left the falloff's range is bisected after the march. Measured (54 bench
// views at 256², 16 samples, pooled PSNR training / held-out): 24.12 / 24.00 -> 24.17 / 24.78 dB with 2
// fetches a side (1 fetch: 24.24 / 24.58, 3: 24.16 / 24.83), the AO pass 1.23-1.24x the time (512², bunny
// front and cornell), where 32 samples without it (two slices, about 2x) gave 24.50 / 24.41. The tuned
// parameters searched again with it (bench/tune.py) did not generalise better and stay.
//
// Split of u_samples (= depth fetches): pairs = samples / 2 (one fetch on each side per step);
// steps = min(pairs, 8), slices = pairs / steps: 8 -> 1 slice x 4 steps, 16 -> 1x8, 32 -> 2x8, 64 -> 4x8.
#include "packing.glsl"

uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
uniform sampler2D u_noise;     // JITTER_TILE: the 4x4 slice rotations in RG, the step jitter in B
uniform int u_samples;
uniform float u_radius;        // world units
uniform float u_radius_scale;  // search radius = radius_scale * R (XeGTAO's radius multiplier)
uniform float u_falloff;       // fraction of the search radius over which a sample's weight fades to 0
uniform float u_thickness;     // thin-occluder compensation, >= 0
uniform float u_power;         // sample distribution power
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
layout(location = 0) out vec4 f_ao;  // guided_ao: AO in .r, what the blur's weights read beside it
#ifdef BENT
layout(location = 1) out vec4 f_bent;
#endif
// Compiled twice (service/render/pipeline.py): with BENT defined it also writes the bent normal to f_bent;
// without it (no bent_normal asked for) the default path pays nothing for them.

const float PI = 3.14159265358979;
const float HALF_PI = 1.57079632679490;
// Steps per side before slices are added. While developing (bench views at 256², 16 samples) 1 slice x 8
// steps had a clearly lower held-out RMSE than 2 x 4: with the per-pixel slice rotation and the blur, the
// 16 pixels of a noise tile already cover 16 slice angles; what a pixel needs is a finer horizon search.
const int MAX_STEPS = 8;
// Floor of the projected normal's length when a sample's elevation is measured in its own plane:
// 8-bit normals are off by up to ~0.004, which a plane grazing the surface would amplify by 1/|n_q|.
const float MIN_PROJECTED_NORMAL = 0.1;
#ifndef EDGE_FLOOR
#define EDGE_FLOOR 0.5  // the share of the thin-occluder guess kept for a surface seen edge-on (the header)
#endif
#ifndef BEHIND_R
#define BEHIND_R 0.5  // the solid guessed behind a sample beyond R, as a part of R (the header)
#endif
#ifndef BEHIND_DEPTH
#define BEHIND_DEPTH 0.25  // and at most this part of the sample's depth
#endif
#ifndef BEHIND_NEXT
#define BEHIND_NEXT 1  // the guess holds only if the next sample is no deeper than its end (0: always; tests)
#endif
#ifndef IMPORTANCE
#define IMPORTANCE 1  // the slices drawn by their weight (the header); 0: evenly (tests)
#endif
#ifndef REFINE
#define REFINE 2  // bisection fetches a side (the header's refinement)
#endif

// Bent normal of a slice (NumPy twin: service/render/bent.py, gtao_slice_bent): ∫_0^h w(theta)
// cos(theta - gamma) |sin theta| dtheta with w = cos(theta) v + sin(theta) o (o: the slice's unit direction
// perpendicular to v), the same integrand as the AO's arc integral times the direction, in closed form:
//   along v: (cos g (1 - cos³h) + sin g sin³h) / 3,   along o: (cos g sin³h + sin g (2 - 3 cos h + cos³h)) / 3.
// The same expression holds for h < 0 (the -omega side), as for the AO's.
vec2 slice_bent(float h, float cos_g, float sin_g) {
    float sh = sin(h);
    float ch = cos(h);
    float sh3 = sh * sh * sh;
    float ch3 = ch * ch * ch;
    return vec2(cos_g * (1.0 - ch3) + sin_g * sh3, cos_g * sh3 + sin_g * (2.0 - 3.0 * ch + ch3)) / 3.0;
}

// The horizon cosine on side `side` of the point p + delta above the tangent plane (|delta| = dist): below.
float elevation_horizon(vec3 delta, float dist, vec3 n, vec3 v, float gamma, int side) {
    vec3 a = cross(delta, v);
    float a2 = max(dot(a, a), 1e-30);
    float nq_len = sqrt(max(1.0 - dot(n, a) * dot(n, a) / a2, 0.0));
    float e = asin(clamp(dot(n, delta) / (max(nq_len, MIN_PROJECTED_NORMAL) * dist), 0.0, 1.0));
    return side == 0 ? cos(max(gamma + HALF_PI - e, 0.0)) : cos(min(gamma - HALF_PI + e, 0.0));
}

// What one sample at texel q tells side `side`'s horizon: the horizon cosine it implies, faded towards the
// side's lowest (`low`) by the distance falloff; `low` where it is background or below the tangent plane.
// reach: 0 inside the falloff's range, 1 past it above the tangent plane (a surface left the range), 2 past it
// below the plane, -1 background.
float sample_horizon(ivec2 q, vec3 p, vec3 n, vec3 v, float gamma, int side, float low, float falloff_mul,
                     float falloff_add, vec2 size, out float reach, out float sz, out bool beyond) {
    vec4 ts = texelFetch(u_gbuffer, q, 0);
    reach = -1.0;
    sz = -1e30;
    beyond = false;
    if (is_background(ts)) return low;
    vec3 delta = texel_position(q, ts, size, u_ndc_scale, u_ndc_offset, u_far) - p;
    sz = p.z + delta.z;
    // The thin-occluder guess is for what p sees face-on: it falls to EDGE_FLOOR of itself for a surface seen
    // edge-on (the header; packing.glsl: edge_on_share).
    vec3 ns = gbuffer_normal(ts, q, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    float share = edge_on_share(ns, p + delta, delta, EDGE_FLOOR);
    float fb = length(vec3(delta.xy, delta.z * (1.0 + u_thickness * share)));
    float w = clamp(fb * falloff_mul + falloff_add, 0.0, 1.0);
    reach = w > 0.0 ? 0.0 : 1.0;
    // below the tangent plane (or within the depth's rounding of it) nothing occludes
    if (dot(n, delta) <= depth_step_height(n, p, p + delta, u_far)) { reach *= 2.0; return low; }
    float dist = length(delta);
    // The texel centre lies up to half a texel off the slice plane; where the slice is oblique to the
    // surface, its angle to v can put a sample lying on the surface above the slice's tangent line (planes
    // and convex shapes would darken). So the sample's elevation e above the tangent line is measured in its
    // own plane (eye, pixel, sample), sin e = n·d / (|d| |n_q|) with n_q the normal projected into that
    // plane, and carried into the slice: horizon angle = tangent angle (gamma ± pi/2) -/+ e. |n_q| is floored
    // (MIN_PROJECTED_NORMAL) so that the 8-bit normal's error is not amplified without bound.
    beyond = dist >= u_radius * u_radius_scale;
    return mix(low, elevation_horizon(delta, dist, n, v, gamma, side), w);
}

// The horizon the solid guessed behind the sample p + h gives side `side` (the header; packing.glsl:
// behind_span): its span's points, weighed at their true distance; `low` where there is none.
float behind_horizon(vec3 h, vec3 p, vec3 n, vec3 v, float gamma, int side, float low, float falloff_mul, float falloff_add) {
    vec3 d;
    float t_in, t_out;
    if (!behind_span(h, p + h, u_radius * u_radius_scale, BEHIND_R, BEHIND_DEPTH, d, t_in, t_out)) return low;
    float hc = low;
    for (int k = 1; k <= BEHIND_POINTS; ++k) {
        vec3 hq = h + mix(t_in, t_out, float(k) / float(BEHIND_POINTS)) * d;
        if (dot(n, hq) <= 0.0) continue;
        float dq = length(hq);
        float wq = clamp(dq * falloff_mul + falloff_add, 0.0, 1.0);
        hc = max(hc, mix(low, elevation_horizon(hq, dq, n, v, gamma, side), wq));
    }
    return hc;
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    ivec2 isize = ivec2(size);
    vec4 t = texelFetch(u_gbuffer, px, 0);
#ifdef BENT
    f_bent = vec4(0.0);
#endif
    if (is_background(t)) { f_ao = guided_ao(1.0, t); return; }
    vec3 p = texel_position(px, t, size, u_ndc_scale, u_ndc_offset, u_far);
    vec3 n = gbuffer_normal(t, px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    vec3 v = view_vector(p);

    int pairs = max(u_samples / 2, 1);
    int steps = min(pairs, MAX_STEPS);
    int slices = max(pairs / steps, 1);

    vec2 r = texelFetch(u_noise, px % 4, 0).rg * 2.0 - 1.0;
    float slice_noise = fract(atan(r.y, r.x) / (2.0 * PI) + 1.0);
    float step_noise = texelFetch(u_noise, px % JITTER_TILE, 0).b;  // methods.py: step_jitter

    // Pixels per camera-space unit at the pixel's depth, per axis (the real projection).
    vec2 ppu = texels_per_unit(p, size, u_ndc_scale);
    float radius = u_radius * u_radius_scale;
    float falloff_mul = -1.0 / max(u_falloff * radius, 1e-12);
    float falloff_add = 1.0 / max(u_falloff, 1e-6);  // weight = saturate((r - dist) / (falloff r))

    float visibility = 0.0;
    float open = 0.0;
#ifdef BENT
    vec3 deficit = vec3(0.0);
#endif
    float wq[SLICE_BINS];  // |n_p| in bins: the density the slices are drawn from (packing.glsl: slice_bins)
    float w_sum;
    slice_bins(n, v, wq, w_sum);
    for (int i = 0; i < slices; ++i) {
#if IMPORTANCE
        float bin_w;
        float phi = slice_angle(wq, w_sum, (float(i) + slice_noise) / float(slices), bin_w);
        float wgt_mul = w_sum / float(SLICE_BINS) / bin_w;  // (its bin's density divides out: the header)
#else
        float phi = (float(i) + slice_noise) / float(slices) * PI;
        float wgt_mul = 1.0;
#endif
        vec3 dir = vec3(cos(phi), sin(phi), 0.0);      // camera-space direction of the screen line
        vec2 omega = dir.xy * ppu * radius;             // texels from the pixel to the radius along the line
        vec3 ortho = dir - dot(dir, v) * v;             // in the slice plane, perpendicular to v
        vec3 axis = normalize(cross(ortho, v));         // the slice plane's normal
        vec3 pn = n - axis * dot(n, axis);              // normal projected into the slice
        float pn_len = length(pn);
        float cos_n = clamp(dot(pn, v) / max(pn_len, 1e-12), 0.0, 1.0);
        float gamma = sign(dot(ortho, pn)) * acos(cos_n);
        float low0 = cos(gamma + HALF_PI);              // lowest horizon on the +omega side
        float low1 = cos(gamma - HALF_PI);              // and on the -omega side
        float hc0 = low0;
        float hc1 = low1;
        float min_s = 1.3 / max(length(omega), 1e-6);  // keep off the centre texel
        // per side, the refinement's interval: the last step in range, the first where a surface above the
        // tangent plane was past it (< 0: none)
        vec2 lo = vec2(0.0), hi = vec2(-1.0);
        vec2 pend = vec2(-1.0), pend_z = vec2(0.0), cand = vec2(-1.0);  // the steps of a side's guesses (< 0: none)
        for (int j = 0; j < steps; ++j) {
            float s = (float(j) + fract(step_noise + float(i + j * slices) * 0.618034)) / float(steps);
            s = pow(s, u_power) + min_s;
            vec2 off = s * omega;
            for (int side = 0; side < 2; ++side) {
                ivec2 q = ivec2(floor(vec2(px) + 0.5 + (side == 0 ? off : -off)));
                if (q == px || any(lessThan(q, ivec2(0))) || any(greaterThanEqual(q, isize))) continue;
                float reach, sz;
                bool beyond;
                float hc = sample_horizon(q, p, n, v, gamma, side, side == 0 ? low0 : low1, falloff_mul,
                                          falloff_add, size, reach, sz, beyond);
                if (side == 0) hc0 = max(hc0, hc);
                else hc1 = max(hc1, hc);
                // the last sample's solid-behind guess holds if this one is no deeper than that solid's thickness
                // behind it (a slat's far side: the wall; hbao's test follows the eye ray, packing.glsl:
                // behind_end_z: here the step's depth alone, fewer registers in the march); the first that held is
                // taken after the march
                if (cand[side] < 0.0 && pend[side] >= 0.0 && (BEHIND_NEXT == 0 || sz >= pend_z[side])) cand[side] = pend[side];
                pend[side] = beyond && cand[side] < 0.0 ? s : -1.0;
                pend_z[side] = sz - min(BEHIND_R * radius, BEHIND_DEPTH * -sz);
                if (hi[side] < 0.0) {  // before the first exit: track the interval to bisect
                    if (reach == 0.0) lo[side] = s;
                    else if (reach == 1.0) hi[side] = s;
                }
            }
        }
        // each side's first guess that held, fetched again and taken once after the march (its points in the
        // march: 1.8-1.9x the pass, every pixel of llvmpipe's SIMD lanes paying for any lane's branch)
        for (int side = 0; side < 2; ++side) {
            if (cand[side] < 0.0) continue;
            ivec2 q = clamp(ivec2(floor(vec2(px) + 0.5 + (side == 0 ? cand[side] : -cand[side]) * omega)), ivec2(0), isize - 1);
            vec4 ts = texelFetch(u_gbuffer, q, 0);
            vec3 h = texel_position(q, ts, size, u_ndc_scale, u_ndc_offset, u_far) - p;
            float bh = behind_horizon(h, p, n, v, gamma, side, side == 0 ? low0 : low1, falloff_mul, falloff_add);
            if (side == 0) hc0 = max(hc0, bh);
            else hc1 = max(hc1, bh);
        }
#if REFINE > 0
        // A surface above the tangent plane left the range between the last step in it and the next: the
        // highest horizon in range lies between them, where uniform screen steps are sparse (a wall receding
        // in depth packs all of R into a few texels). Bisected after the march, the same fetches in every
        // pixel (a branch inside the march cost twice the pass on llvmpipe).
        for (int side = 0; side < 2; ++side) {
            if (hi[side] < 0.0) continue;
            for (int k = 0; k < REFINE; ++k) {
                float mid = 0.5 * (lo[side] + hi[side]);
                ivec2 q = ivec2(floor(vec2(px) + 0.5 + (side == 0 ? mid : -mid) * omega));
                q = clamp(q, ivec2(0), isize - 1);
                float reach, sz;
                bool beyond;
                float hc = sample_horizon(q, p, n, v, gamma, side, side == 0 ? low0 : low1, falloff_mul,
                                          falloff_add, size, reach, sz, beyond);
                if (side == 0) hc0 = max(hc0, hc);
                else hc1 = max(hc1, hc);
                if (reach == 0.0) lo[side] = mid;
                else hi[side] = mid;
            }
        }
#endif
        float h0 = -acos(clamp(hc1, -1.0, 1.0));
        float h1 = acos(clamp(hc0, -1.0, 1.0));
        h0 = gamma + max(h0 - gamma, -HALF_PI);
        h1 = gamma + min(h1 - gamma, HALF_PI);
        float sin_g = sin(gamma);
        float a0 = (cos_n + 2.0 * h0 * sin_g - cos(2.0 * h0 - gamma)) * 0.25;
        float a1 = (cos_n + 2.0 * h1 * sin_g - cos(2.0 * h1 - gamma)) * 0.25;
        visibility += wgt_mul * pn_len * (a0 + a1);
        open += wgt_mul * pn_len * (cos_n + gamma * sin_g);
#ifdef BENT
        // The occluded arcs' share of E[w]: the open arc's integral less the visible arc's.
        vec2 lost = slice_bent(gamma - HALF_PI, cos_n, sin_g) + slice_bent(gamma + HALF_PI, cos_n, sin_g)
                  - slice_bent(h0, cos_n, sin_g) - slice_bent(h1, cos_n, sin_g);
        vec3 o = ortho / max(length(ortho), 1e-12);
        deficit += wgt_mul * pn_len * (lost.x * v + lost.y * o);
#endif
    }
    // 1 - E[|n_p| (open - visible)]: the occluded share, weighed as the integral weighs it (see the header)
    f_ao = guided_ao(clamp(1.0 - (open - visibility) / float(slices), 0.0, 1.0), t);
#ifdef BENT
    f_bent = vec4(bent_from_deficit(n, deficit / float(slices)), 0.0);
#endif
}
