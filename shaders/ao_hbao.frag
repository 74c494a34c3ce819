#version 330 core
// Horizon-based AO (Bavoil & Sainz 2008), reading only the packed G-buffer, estimating the project's
// quantity AO = 1/pi ∫ V_R(w) max(0, n·w) dw.
//
// Directions: D screen-space directions in opposite pairs, the pairs drawn by their weight at the quantiles
// the 4x4 noise texture rotates per pixel (below). Each is marched over the radius projected at the pixel's
// depth (steps jittered from the 64x64 JITTER_TILE), and the
// rebuilt surface points give the horizon: the highest elevation h above the tangent plane, measured as in
// the classic HBAO inside the plane of the march (eye, pixel, direction) from its cut through the tangent
// plane: sin h = n_p·H/|H|, n_p the unit normal projected into that plane - the plane of each sample
// itself (eye, pixel, sample), as texel centres lie up to half a texel off the march's plane.
//
// Per direction, closed form. Treating the direction as an azimuth about n: in the half-plane of azimuth
// phi, the cosine-weighted measure is cos(theta) sin(theta) dtheta dphi / pi (theta from n). Everything
// below the horizon elevation h is taken as occluded (height-field assumption), so the visible part is
// theta < pi/2 - h, and
//   ∫_0^{pi/2-h} cos sin dtheta = cos²(h)/2,   against   ∫_0^{pi/2} cos sin dtheta = 1/2:
// the cosine-weighted visible fraction of the slice is cos²h = 1 - sin²h (not HBAO's 1 - sin h, which is
// the uniformly weighted obscurance), and AO = mean over azimuths of 1 - sin²h. With distance falloff W the
// occlusion is accumulated as HBAO's per-sample attenuation does: each time the horizon rises from s0 to s1
// (sines), add W(r) (s1² - s0²); W = 1 within R gives exactly sin² of the horizon within R.
// Treating the march's plane as an azimuth about n is exact only where v = n: the plane holds v, and where v
// and n differ its cut through an occluder is tilted from the azimuth's, so the horizon comes out low (a
// NumPy model with exact horizons: +0.02 to +0.07 too open on the cornell back wall beside its side wall, 12
// degrees off axis). Carrying the horizon into the measure of the slice about v instead (gtao's arc
// integral) was exact there and measured 23.82 / 23.43 -> 24.11 / 23.77 dB pooled at 256² (training /
// held-out) for 1.06x the pass, but the heightfield's own bias then showed where the old one had offset it:
// docs/stability.md's thin fence 0.0859 -> 0.0911 (too dark behind the slats) and fov 170 0.0393 -> 0.0438,
// worse than issue 11's baseline; not kept.
// Directions are weighed by |n_p|, the length of the normal projected into their plane (as GTAO weighs its
// slices): a plane that grazes the surface holds little of the cosine lobe, and its in-plane elevation,
// measured against a nearly vanishing n_p, is ill-conditioned. The weighted sum is divided by the number of
// directions times the weight's mean over all of them (a fixed 8-azimuth quadrature, per pixel, within 0.2%
// of the mean: service/render/horizon_weights.py, its NumPy twin, and its test), not by the pixel's own
// weights: with 2 directions a pixel (16 samples), an opposite pair of equal weight, those cancelled, so its
// expectation was the unweighted mean and more directions changed the answer, not the noise (pooled at 256²,
// training / held-out: 16 samples 23.83 / 23.42 -> 24.11 / 23.76 dB, as 32 samples gave 24.14 / 23.79; its
// 512² image against its own 256-sample one, 9-33 px band, 8.1 -> 3.2 thousandths RMS; the AO pass's time
// within the run-to-run noise). Exactly open where nothing occludes, as before. The noise from tile to tile
// rose (tests/gl/test_jitter.py: the cornell-box's blotch 5.4 -> 6.4) and, against the truth, the crease
// sample's 9-33 px band (5.2 -> 7.7: the floor just below the crease darker).
// The pairs are drawn by that weight (IMPORTANCE; packing.glsl: slice_bins, slice_angle): on a surface seen at
// a slant |n_p| runs from near 0 to 1 over the half turn, so with one pair a pixel drawn evenly what a pixel
// adds changed with its rotation as much as with its occluders. A pair's angle is drawn from the density of
// the same 8 bins (the pixel's rotation its quantile) and weighs |n_p| over its bin's: about 1, the same
// expectation. Measured against even pairs: the noise on the cornell-box sample at 512² (one frame less the
// mean of 8 with the tile rolled; RMS, the worst window's blotch, thousandths) 4.21, 8.18 -> 3.94, 5.94, its
// side walls' grain 6.99 -> 6.79; pooled at 256² (54 views, training / held-out) 24.79 / 25.01 -> 24.85 /
// 24.98 dB; the samples at 512² (still-life / cornell-box / stairs / crease) 26.97 / 22.10 / 26.12 / 32.46 ->
// 26.97 / 22.07 / 26.12 / 32.43; the AO pass 0.92-1.01x (256² chart views and the cornell-box at 512²,
// interleaved against the shader before it).
//
// Refinement (REFINE): uniform screen-space steps are sparse exactly where the horizon is made when an
// occluder recedes in depth (a wall seen at a grazing angle packs all of R into a few texels beyond a crease),
// and a horizon taken from the steps that happen to land there comes out low: too open, and noisy, since which
// steps land there follows the jitter. So each direction remembers where a surface above the tangent plane
// first left R (between the last step inside R and that one) and bisects that interval after its march for
// the highest point still inside R. Measured (54 bench views at 256², 16 samples, pooled PSNR training /
// held-out): 23.56 / 23.11 -> 23.82 / 23.43 dB with 2 fetches a direction, 23.84 / 23.45 with 3; the AO pass
// 1.20-1.22x the time (512², bunny front and cornell), where 24 samples (1.5x) gave 23.90 / 23.44. Inside the
// march the same bisection cost 1.9-2.4x (divergent branches); after it, every pixel fetches alike. The tuned
// parameters searched again with it (bench/tune.py) did not generalise better and stay.
//
// The attenuation's distance (weighed_distance): HBAO's W fades a sample by its 3-D distance, so a wall receding
// from a crease (its samples far in front of p, as the wall itself spans that depth) weighed little, and a slat
// seen face-on weighed fully: the Cornell box's back wall beside its side walls read too open, docs/
// stability.md's thin fence too dark (0.0873, bias -0.039). The depth offset now counts EDGE_SHARE of itself
// where the sample's surface is seen edge-on and faces p, and grows by THIN_GUESS where it is seen face-on.
// Measured (pooled at 256², 54 views, training / held-out; fence RMSE): before 24.11 / 23.76 dB, 0.0873; the
// edge-on share alone (0.5) 24.32 / 24.38, 0.0953 (0.875: 24.22 / 24.04, 0.0912; past issue 11's baseline
// 0.0843 either way); with the guess 0.125 / 0.25 / 0.5: 24.45 / 24.15, 0.0493; 24.37 / 24.00, 0.0622; 24.29 /
// 23.77, 0.0665 (too open: bias +0.031). At 0.5 / 0.125, 44 views better, 9 worse (at most
// -0.21 dB, fandisk/above); docs/stability.md 11 hbao rows better, none worse; the AO pass 1.08x at 256², 1.24x
// on the cornell-box at 512² (one interleaved run).
//
// The solid behind a sample beyond R (raise_behind): the depth buffer holds only an occluder's front, and where
// that front lies beyond R (a box's face towards the eye, a sphere resting on a plane) a march found nothing,
// though its solid reaches into R behind the front: the Cornell box's side walls beside the boxes, the contact
// shadow under a sphere read open. A sample beyond R above the tangent plane now stands for a solid BEHIND_R x R
// deep along its eye ray, and at most BEHIND_DEPTH of its own depth (packing.glsl: behind_span; a thin pole
// beside the camera at fov 170 was taken for a thick one: docs/stability.md's fov170 0.0385 -> 0.0762 with R
// alone, 0.0386 with the depth share; the screen-space tracers' thickness grows with depth alike); three points
// of the ray's part within R raise the horizon as samples do, at no fetch, if the march's next sample is no
// deeper than where that solid ends (BEHIND_NEXT: behind a slat lies the wall, far deeper; the fence 0.0686 ->
// 0.0616 with it, pooled the same). Measured (pooled at 256², 54 views, training / held-out): 24.45 / 24.15 ->
// 24.75 / 25.03 dB (R x 0.5: no gain on the cornell-box; x 1.5: 24.78 / 25.09; x 2: 24.67 / 24.71, too dark);
// docs/stability.md's thin fence 0.0493 -> 0.0616 (too dark behind the slats: the one-layer guess cannot tell
// all of them from a box; issue 11's baseline 0.0843), the corner 0.0432 -> 0.0398, the depth cluster at 1
// 0.0684 -> 0.0515, the bad-geometry rows 0.079 -> 0.057; the samples at 512² (still-life / cornell-box / stairs
// / crease) 26.52 / 20.81 / 26.14 / 32.56 -> 26.93 / 22.12 / 26.12 / 32.46 dB. The cornell-box's side walls now
// hold the boxes' shadow, and its noise with it (tests/gl/test_jitter.py: the worst window's blotch 7.0 -> 8.1).
// One guess a direction, the first that held, its points taken after the march: the AO pass 1.15x at 256² and
// on the cornell-box at 512² (against the pass before it, one interleaved run; every guess's points taken in the
// march cost 1.2-1.4x: llvmpipe's SIMD lanes pay for a branch any of them takes). Taking it behind samples
// within R too: cornell-box +0.16 dB, not kept. gtao guesses it too (shaders/ao_gtao.frag).
//
// Split of u_samples: D = max(2, samples / 8) directions (opposite pairs), steps = samples / D: 8 -> 2x4,
// 16 -> 2x8, 32 -> 4x8, 64 -> 8x8 (as for GTAO, a finer march beats more directions once the 4x4
// rotation and the blur spread the directions over the noise tile).
#include "packing.glsl"

uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
uniform sampler2D u_noise;     // JITTER_TILE: the 4x4 rotation vectors in RG, the step jitter in B
uniform int u_samples;
uniform float u_radius;        // world units
uniform float u_bias;          // tangent bias: sine of elevation ignored above the tangent plane
uniform float u_radius_scale;  // search radius r = radius_scale * R
uniform float u_falloff;       // W = 1 up to (1 - falloff) r, then linear to 0 at r
uniform float u_power;         // step distribution: s = ((j + jitter)/steps)^power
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
const float MIN_PROJECTED_NORMAL = 0.1;  // see sample_sine
#ifndef THIN_GUESS
#define THIN_GUESS 0.125  // the thin-occluder guess of the attenuation's distance (the header)
#endif
#ifndef EDGE_SHARE
#define EDGE_SHARE 0.5  // its depth offset's share for a surface seen edge-on (the header)
#endif
#ifndef BEHIND_R
#define BEHIND_R 1.0  // the solid guessed behind a sample beyond R, as a part of R (the header)
#endif
#ifndef BEHIND_DEPTH
#define BEHIND_DEPTH 0.25  // and at most this part of the sample's depth
#endif
#ifndef BEHIND_NEXT
#define BEHIND_NEXT 1  // the guess holds only if the next sample is no deeper than its end (0: always; tests)
#endif
#ifndef IMPORTANCE
#define IMPORTANCE 1  // the direction pairs drawn by their weight (the header); 0: evenly (tests)
#endif
#ifndef REFINE
#define REFINE 2  // bisection fetches a direction (the header's refinement)
#endif

// The sine of the elevation of the point h (from the pixel, |h| = dist) above the tangent plane, measured in
// the sample's own plane (eye, pixel, sample): texel centres lie up to half a texel off the march's plane,
// which would tilt the elevation badly where that plane grazes the surface. In it, sin h = n·H / (|H| |n_q|),
// n_q the normal projected into it; |n_q| is floored so that the 8-bit normal's error (~0.004) is not
// amplified without bound where the plane grazes. Less the tangent bias, rescaled to [0, 1].
float sample_sine(vec3 h, float dist, vec3 n, vec3 v, float inv_range) {
    vec3 a = cross(h, v);
    float a2 = max(dot(a, a), 1e-30);
    float nq_len = sqrt(max(1.0 - dot(n, a) * dot(n, a) / a2, 0.0));
    float sin_h = dot(n, h) / (max(nq_len, MIN_PROJECTED_NORMAL) * dist);
    return clamp((sin_h - u_bias) * inv_range, 0.0, 1.0);
}

// A sample whose sine sin_h rises above the horizon so far (sin_max) adds its rise to the occlusion, weighed
// by the falloff at its distance (HBAO's per-sample attenuation, in sin² for the cosine weighting).
void raise_horizon(float sin_h, float dist, float radius, float inv_falloff, inout float sin_max, inout float occ) {
    if (sin_h <= sin_max) return;
    float w = clamp((1.0 - dist / radius) * inv_falloff, 0.0, 1.0);
    occ += w * (sin_h * sin_h - sin_max * sin_max);
    sin_max = sin_h;
}

// The distance the attenuation W weighs a sample at (the R limit keeps the true one): its depth offset grown by
// a thin-occluder guess, THIN_GUESS, as gtao's (a slat seen face-on, whose far side is free, fades sooner), and
// both scaled down to EDGE_SHARE where the sample's surface is seen edge-on and faces p (a wall receding from a
// crease spans the depth it is seen over; shaders/ao_gtao.frag, ao_hemisphere.frag). Twin:
// service/render/horizon_weights.py, hbao_weighed_distance. See the header for what each part measured.
float weighed_distance(vec3 h, vec3 p, vec4 ts, ivec2 q, vec2 size) {
    vec3 ns = gbuffer_normal(ts, q, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    float share = edge_on_share(ns, p + h, h, EDGE_SHARE);
    return length(vec3(h.xy, h.z * share * (1.0 + THIN_GUESS * share)));
}

// The solid guessed behind a sample beyond R (the header; packing.glsl: behind_span): its span's points raise the
// horizon as samples do, weighed at their true distance. No fetch: the G-buffer says nothing more of them.
void raise_behind(vec3 h, vec3 d, float t_in, float t_out, vec3 n, vec3 v, float radius, float inv_range, float inv_falloff, inout float sin_max, inout float occ) {
    for (int k = 1; k <= BEHIND_POINTS; ++k) {
        vec3 hq = h + mix(t_in, t_out, float(k) / float(BEHIND_POINTS)) * d;
        if (dot(n, hq) <= 0.0) continue;
        float dq = length(hq);
        raise_horizon(sample_sine(hq, dq, n, v, inv_range), dq, radius, inv_falloff, sin_max, occ);
    }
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

    int dirs = max(min(u_samples, 2), u_samples / 8);
    int steps = max(u_samples / dirs, 1);

    // Per-pixel rotation of the direction set: 16 distinct offsets within one direction's sector (evenly drawn;
    // drawn by weight, u_rot below is its quantile).
    vec2 r = texelFetch(u_noise, px % 4, 0).rg * 2.0 - 1.0;
    float r_angle = atan(r.y, r.x);
    float rot = r_angle / float(dirs);
    float jitter = texelFetch(u_noise, px % JITTER_TILE, 0).b;  // methods.py: step_jitter

    // Pixels per camera-space unit at the pixel's depth, per axis (the real projection).
    vec2 ppu = texels_per_unit(p, size, u_ndc_scale);
    float radius = u_radius * u_radius_scale;
    float inv_falloff = 1.0 / max(u_falloff, 1e-4);
    float inv_range = 1.0 / max(1.0 - u_bias, 1e-4);

    // The expected weight of a direction, by a fixed quadrature over the half circle (|n_p| repeats after pi),
    // whose bins the direction pairs are drawn from (packing.glsl: slice_bins; the header).
    float wq[SLICE_BINS];
    float w_sum;
    slice_bins(n, v, wq, w_sum);
    float mean_w = w_sum / float(SLICE_BINS);
    int pairs = max(dirs / 2, 1);
    float u_rot = r_angle / (2.0 * PI) + 0.5;  // the tile's rotation, a fraction of the turn

    float occlusion = 0.0;
#ifdef BENT
    vec3 deficit = vec3(0.0);
#endif
    for (int i = 0; i < dirs; ++i) {
#if IMPORTANCE
        // pair i % pairs at quantile (i % pairs + u) / pairs of the bins' density, i >= pairs its other side
        float bin_w;
        float ang = slice_angle(wq, w_sum, fract((float(i % pairs) + u_rot) / float(pairs)), bin_w)
                  + (i >= pairs ? PI : 0.0);
#else
        float ang = rot + 2.0 * PI * float(i) / float(dirs);
        float bin_w = mean_w;
#endif
        vec3 dir = vec3(cos(ang), sin(ang), 0.0);   // camera-space direction of the screen line
        vec2 step_px = dir.xy * ppu * radius;        // texels from the pixel to the radius along it
        // The march lies in the plane through the eye, v and dir; elevations are measured inside such a
        // plane from its cut through the tangent plane (the classic HBAO's h - t).
        vec3 axis = normalize(cross(dir, v));
        float pn_len = length(n - axis * dot(n, axis));  // |n_p|
        if (pn_len < 1e-4) continue;                 // the plane grazes the surface: nothing to see
        float sin_max = 0.0;
        float occ = 0.0;
        // the refinement's interval: the last step inside R, the first step where a surface above the
        // tangent plane was past it (< 0: none)
        float lo = 0.0;
        float hi = -1.0;
        // a sample's solid-behind guess until the next sample says whether it holds (pend_z: its end's depth)
        vec3 pend_h = vec3(0.0), cand_h = vec3(0.0);
        float pend_z = 1e30;
        bool has_cand = false;
        for (int j = 0; j < steps; ++j) {
            float s = pow((float(j) + fract(jitter + 0.618034 * float(j))) / float(steps), u_power);
            vec2 off = s * step_px + normalize(step_px);  // at least one texel away
            ivec2 q = ivec2(floor(vec2(px) + 0.5 + off));
            if (q == px || any(lessThan(q, ivec2(0))) || any(greaterThanEqual(q, isize))) continue;
            vec4 ts = texelFetch(u_gbuffer, q, 0);
            if (is_background(ts)) { pend_z = 1e30; continue; }  // (the solid ended: no guess)
            vec3 h = texel_position(q, ts, size, u_ndc_scale, u_ndc_offset, u_far) - p;
            // the last sample's guess holds if this one is no deeper than where its solid ends (a slat's far side)
            if (!has_cand && pend_z < 1e29 && (BEHIND_NEXT == 0 || p.z + h.z >= pend_z)) {
                cand_h = pend_h;
                has_cand = true;
            }
            pend_z = 1e30;
            float dist = length(h);
            // below the tangent plane (or within the depth's rounding of it) nothing occludes
            bool above = dot(n, h) > depth_step_height(n, p, p + h, u_far);
            if (dist >= radius) {
                if (above && hi < 0.0) hi = s;
                if (above && !has_cand) {
                    pend_h = h;
                    pend_z = behind_end_z(h, p + h, radius, BEHIND_R, BEHIND_DEPTH);
                }
                continue;
            }
            if (hi < 0.0) lo = s;
            if (!above) continue;
            raise_horizon(sample_sine(h, dist, n, v, inv_range), weighed_distance(h, p, ts, q, size), radius, inv_falloff, sin_max, occ);
        }
        // the first guess that held, its span's points taken once after the march (in the march, every pixel of
        // llvmpipe's SIMD lanes paid for them at every step: 1.2-1.4x the pass)
        vec3 bd;
        float b_in, b_out;
        if (has_cand && behind_span(cand_h, p + cand_h, radius, BEHIND_R, BEHIND_DEPTH, bd, b_in, b_out))
            raise_behind(cand_h, bd, b_in, b_out, n, v, radius, inv_range, inv_falloff, sin_max, occ);
#if REFINE > 0
        for (int k = 0; k < REFINE && hi >= 0.0; ++k) {
            float mid = 0.5 * (lo + hi);
            ivec2 q = clamp(ivec2(floor(vec2(px) + 0.5 + mid * step_px + normalize(step_px))), ivec2(0), isize - 1);
            vec4 ts = texelFetch(u_gbuffer, q, 0);
            vec3 h = texel_position(q, ts, size, u_ndc_scale, u_ndc_offset, u_far) - p;
            float dist = length(h);
            if (is_background(ts) || dist >= radius) { hi = mid; continue; }
            lo = mid;
            if (dot(n, h) <= depth_step_height(n, p, p + h, u_far)) continue;  // still the surface below it
            raise_horizon(sample_sine(h, dist, n, v, inv_range), weighed_distance(h, p, ts, q, size), radius, inv_falloff, sin_max, occ);
        }
#endif
        float wgt = pn_len * mean_w / bin_w;  // (IMPORTANCE: its bin's density divides out)
        occlusion += wgt * occ;
#ifdef BENT
        // Bent normal, per direction in closed form. In the march's half-plane, theta from the projected
        // normal n_p towards the tangent t on the march's side, the occluded arc is theta > pi/2 - h
        // (sin²h = occ, the falloff-weighted horizon above). Its cosine-weighted mean direction, as a
        // share of the half-plane's (1/2), is 2 ∫ (sin t + cos n_p) cos sin dtheta over that arc:
        // (2/3) ((1 - cos³h) t + sin³h n_p), the direction's part of E[w (1 - V)].
        vec3 np_hat = (n - axis * dot(n, axis)) / pn_len;
        vec3 t_hat = cross(axis, np_hat);
        if (dot(t_hat, dir - dot(dir, v) * v) < 0.0) t_hat = -t_hat;
        float s2 = clamp(occ, 0.0, 1.0);
        float sh = sqrt(s2);
        float ch = sqrt(1.0 - s2);
        deficit += wgt * (2.0 / 3.0) * ((1.0 - ch * ch * ch) * t_hat + s2 * sh * np_hat);
#endif
    }
    f_ao = guided_ao(mean_w > 1e-4 ? clamp(1.0 - occlusion / (float(dirs) * mean_w), 0.0, 1.0) : 1.0, t);
#ifdef BENT
    f_bent = vec4(bent_from_deficit(n, mean_w > 1e-4 ? deficit / (float(dirs) * mean_w) : vec3(0.0)), 0.0);
#endif
}
