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
//     a sizeable part of R, service/render/filters.py's coarse schedule);
//   - with USE_EXTENT, its 3-D distance r, in units of u_extent * R: AO varies over about R, so the
//     filter's world footprint stays a fraction of R whatever R's size in pixels. r keeps u_extent_along of
//     the distance along the centre's view ray, and with EVEN_ALONG u_extent_along_even where every tap of the
//     pass lies on the centre's surface (a surface texel, its normal within EVEN_COS of the centre's) (filters.py:
//     along_shares; rtao's step-1 pass 0, the distance across the ray alone; its step-2 pass 0.5 where even):
//     on a surface seen at a slant, neighbouring pixels lie far apart along the ray, and the 3-D distance kept
//     one axis's neighbours alone (a-trous at 8 rays a pixel: the noise on the cornell-box sample's side walls
//     correlated over 4 rows at 0.76 but over 4 columns at 0.19, vertical streaks).
//     A tap's terms come first (tap_terms), its weight once the pass knows its share (tap_weight): one exp a
//     tap, as before. Cost, against the 3-D distance alone (bunny front, 15 frames each in turn, two runs):
//     rtao's a-trous 0.80-0.87x at 512², 0.99-1.07x at 256²; hbao's blocked blur 1.04x / 0.93x: the host's noise.
// weight = kernel[|k|] * exp(-h^2 - r^2) * similarity; the pass's result their weighted mean or, with
// LOCAL_LINEAR (rtao's a-trous), a weighted straight-line fit's value at the centre (pass_result). With BENT
// defined the bent normals (RGBA16F, not normalised) are averaged with the same weights in the same pass.
//
// Its cost, issue 12's "at most a third of the AO pass" (bench/blur_cost.py: blur / ao, the median of 15
// interleaved frames of stanford-bunny/front; this and the blur before it run in turn, two runs each, on a
// shared 2-core AMD EPYC, llvmpipe). Nearly alone on the machine (load ~1.5), the hemisphere's 0.68-0.71
// at 512² and 0.64-0.66 at 256² when every tap read the AO texture and the G-buffer apart are now 0.32
// and 0.32-0.36 (hbao 0.52-0.74 -> 0.30-0.34 and 0.66-0.70 -> 0.32-0.34, gtao 0.28-0.32 -> 0.11-0.13 and
// 0.40-0.41 -> 0.20-0.22, ssrt 0.28-0.29 -> 0.12-0.13 and 0.31-0.33 -> 0.15); under load (~3) 0.48-0.54
// -> 0.19-0.22 and 0.60-0.61 -> 0.27-0.29; rtao's a-trous (one texel a tap, a pixel a fragment) 0.50-0.52
// -> 0.35-0.37 at 512². The AO pass's own cost is unchanged (0.96-1.05x writing RGBA16 for R8). The
// weights are the same; the output moves by at most one 8-bit code (the rounding between passes, below;
// the NumPy twin changed only there). Two things:
//   - one texel a tap: the AO pass (packing.glsl: guided_ao) and every pass but the last (GUIDE_OUT) write
//     the "guided" texel, AO beside what the weights read: (AO, depth/far, the G-buffer's two normal
//     bytes), RGBA16 UNORM (exact for the 16-bit code and the bytes; AO finer than the R16F it replaces,
//     which llvmpipe also rounded towards zero, -0.05 of an 8-bit code a pass) or RGBA32F for float AO
//     and the float G-buffer; the last pass writes AO alone (R8 / R32F). The second fetch was 30% of the
//     blur (0.70x with one);
//   - blocks (BLOCKS 1, 2: the usual step-1 blur without bent normals, any contiguous run of taps;
//     gl_passes.blocked): the horizontal pass computes two pixels a fragment from 6 texels (the wide kernels
//     from 8 and 10) into half-width targets of the even and odd columns, the vertical one a 2x2 block from 12
//     (3 + 3 texels a pixel, not 5 + 5), written as one texel (gl_passes.read_ao unblocks it): 0.60x the
//     one-texel passes, bit-identical output. The tap loop (blur_run) computes its offset from the index:
//     with a `continue` to skip the centre the 5-tap passes cost twice as much (6.9 -> 17 ms, cornell-box
//     512²), the unrolling lost;
//   - stored pairs (BLOCKS 3: every other pass without bent normals where GL 4.2 is there: the a-trous at
//     any step, any pass at half resolution, whose last keeps the guided texel for the upsample): two
//     pixels a fragment from 6 texels, imageStore'd where they lie. rtao's a-trous (stanford-bunny/front,
//     10 interleaved frames each): 512² at half resolution 10.7 -> 8.9 ms, 512² 59.0 -> 46.7 ms, cornell
//     256² half 4.8 -> 3.7 ms; bit-identical output. Four pixels a fragment (8 texels) was no faster.
// Where the time goes (cornell-box 512², interleaved): the fetches are a third of it, the 5-tap blocked
// passes 6.4 -> 4.4 ms with 4 of their 6 texels not fetched (a timing probe, wrong output), while unpacking
// every neighbour's normal changed nothing measurable, nor did taking the centre's rays from uniforms.
// Measured and left: a 4-tap box (-1 .. 2: also removes the 4x4 noise tile, 8 taps, not 10) cost 0.86x
// (0.90x with one texel a tap) but shifts AO half a pixel a pass: pooled PSNR at 256² (54 views) hemisphere
// -0.015, hbao -0.045, gtao -0.08, ssrt -0.68 dB; the rational 1 / (1 + x + x²/2) for exp(-x) cost 7% more
// (llvmpipe's exp is a polynomial, the divide is not cheap); without the normal term the pass was 5%
// cheaper, without the 3-D extent 3%; the tap's plane and 3-D distances as scalar products taken once a
// pixel (ray0 (d - d0) + ray_step k d expanded) changed nothing measurable in the blocked passes.
//
// The pipeline compiles one program per filter, normal encoding, bent-normal need and pass kind,
// prepending
//   #define TAP_COUNT n, TAP_OFFSETS int[n](...), NORMAL_SQUARINGS n, USE_EXTENT 0|1, LOCAL_LINEAR 0|1,
//   PHASE_BALANCE 0|1 (the tile's phases capped at the median phase's weight: pass_result), SYMMETRIC 0|1
//   (pair_weight), GUIDE_OUT 0|1,
//   BLOCKS 0|1|2|3 (3: OUT_FORMAT and #version 420), ORTHOGRAPHIC 0|1, VIEW_ENCODING 0|1 (and BENT)
// because llvmpipe runs both sides of a branch on a uniform; the tap loops are unrolled over constant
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
#ifndef EVEN_ALONG
#define EVEN_ALONG 0
#endif
const float EVEN_COS = 0.95;  // filters.py: EVEN_COS
#ifndef BLOCKS
#define BLOCKS 0
#endif
#ifndef KERNEL_SIZE
#define KERNEL_SIZE 3
#endif
#ifndef KERNEL_FADE
#define KERNEL_FADE 0
#endif
#ifndef LOCAL_LINEAR
#define LOCAL_LINEAR 0
#endif
#ifndef PHASE_BALANCE
#define PHASE_BALANCE 0
#endif
#ifndef SYMMETRIC
#define SYMMETRIC 0
#endif
const float PHASE_FLOOR = 0.5;  // filters.py: PHASE_FLOOR
// The blocked passes' taps (BLOCKS 1-3): the offsets -HALF_TAPS .. HALF_TAPS, contiguous (gl_passes.blocked),
// and the SPAN texels two neighbouring pixels read between them.
#define HALF_TAPS (TAP_COUNT / 2)
#define SPAN (TAP_COUNT + 2)
const int OFFSETS[TAP_COUNT] = TAP_OFFSETS;  // the taps besides the centre, in steps

uniform sampler2D u_ao;        // guided texel (AO, depth/far, normal bytes), NEAREST, read with texelFetch
uniform sampler2D u_odd;       // BLOCKS 2: the odd columns' guided texels (u_ao: the even ones)
uniform sampler2D u_bent_in;   // RGBA16F bent normals (xyz), with BENT
uniform ivec2 u_direction;     // (1,0) or (0,1)
uniform int u_step;            // pixels between taps
uniform ivec2 u_size;          // the image's size in pixels (BLOCKS 2 reads half-width textures)
uniform float u_kernel[KERNEL_SIZE];  // weight of tap |k|, k = 0 .. KERNEL_SIZE - 1
#if KERNEL_FADE
uniform float u_kernel_narrow[KERNEL_SIZE];  // where R spans up to u_fade_texels.x texels (filters.py: narrow)
uniform vec2 u_fade_texels;                  // u_kernel from .y texels, a mix between
#endif
#if LOCAL_LINEAR
uniform float u_slope_ridge;   // the local-linear fit's ridge, in taps² (filters.py: slope_ridge)
#endif
uniform float u_radius;        // AO radius R, world units
uniform float u_plane;         // tangent-plane distance scale, fraction of R
uniform float u_depth_steps;   // and in steps of the 16-bit depth, added in quadrature
uniform float u_extent;        // 3-D distance scale, fraction of R (USE_EXTENT)
uniform float u_extent_along;  // the share of the distance along the centre's view ray r keeps
uniform float u_extent_along_even;  // EVEN_ALONG: and where every tap of the pass lies on the centre's surface
uniform float u_normal_floor;  // floor of n0.nq: 1e-4, or 1 (no normal weight)
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
#if BLOCKS == 3
layout(OUT_FORMAT) uniform writeonly image2D u_out;  // the pass's result, stored at its pixels
#elif BLOCKS == 1
layout(location = 0) out vec4 f_ao;   // guided texel of pixel (2x, y)
layout(location = 1) out vec4 f_odd;  // and of (2x + 1, y)
#elif BLOCKS == 2
layout(location = 0) out vec4 f_ao;   // AO of pixels (2x, 2y), (2x + 1, 2y), (2x, 2y + 1), (2x + 1, 2y + 1)
#elif GUIDE_OUT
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

// What a centre pixel's taps are weighed against. A neighbour k taps away at depth d is at
// base0 + k base_step + d (ray0 + k ray_step).
struct Centre {
    vec3 n0, base0, ray0, base_step, ray_step, p0, view0;  // view0: the centre's unit view ray
    float inv_plane, inv_extent2, along_cut, fade;
};

Centre centre_of(ivec2 px, vec4 t, vec2 size, ivec2 offset1) {
    Centre c;
    // The normal bytes where the G-buffer holds them (packing.glsl's unpack_normal reads .rg)
    c.n0 = gbuffer_normal(vec4(t.ba, 0.0, 0.0), px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    c.base0 = texel_point(vec2(px), size, 0.0);
    c.ray0 = texel_point(vec2(px), size, 1.0) - c.base0;
    vec2 q1 = vec2(px + offset1);
    c.base_step = texel_point(q1, size, 0.0) - c.base0;
    c.ray_step = texel_point(q1, size, 1.0) - c.base_step - c.base0 - c.ray0;
    c.p0 = c.base0 + c.ray0 * t.g;
    float plane = u_plane * u_radius;
    float quantum = u_depth_steps * u_far / DEPTH_LEVELS;
    c.inv_plane = inversesqrt(max(plane * plane + quantum * quantum, 1e-30));
    float inv_extent = 1.0 / max(u_extent * u_radius, 1e-30);
    c.inv_extent2 = inv_extent * inv_extent;
    c.view0 = normalize(c.ray0);  // (either projection: the texel's ray at depth/far 1 less its origin)
    c.along_cut = 1.0 - u_extent_along * u_extent_along;
#if KERNEL_FADE
    c.fade = radius_share(c.p0, size, u_ndc_scale, u_radius, u_fade_texels);
#else
    c.fade = 0.0;
#endif
    return c;
}

// The kernel's weight of tap i at this centre.
float kernel_weight(Centre c, int i) {
#if KERNEL_FADE
    return mix(u_kernel_narrow[abs(i)], u_kernel[abs(i)], c.fade);
#else
    return u_kernel[abs(i)];
#endif
}

// The normal of the neighbour at pixel q (guided texel tq).
vec3 tap_normal(vec4 tq, ivec2 q, vec2 size) {
#if VIEW_ENCODING
    return unpack_normal_view(vec4(tq.ba, 0.0, 0.0), pixel_to_eye(vec2(q), size, u_ndc_scale, u_ndc_offset));
#else
    vec2 xy = tq.ba * 2.0 - 1.0;  // unpack_normal without its normalize: unit up to rounding
    return vec3(xy, sqrt(max(0.0, 1.0 - dot(xy, xy))));
#endif
}

// How well the neighbour i taps away (guided texel tq, at pixel q; inside: within the image) lies on the centre's
// surface, in terms the weight is made of once the pass knows its share of the along-ray distance (tap_weight):
// weight = kernel * similarity * exp(along_cut * along2 - arg). cosine: n0.nq, -1 off the surface or the image.
struct Tap {
    float arg, along2, similarity, cosine;
};

Tap tap_terms(Centre c, int i, vec4 tq, ivec2 q, vec2 size, bool inside) {
    vec3 d = c.base0 + float(i) * c.base_step + (c.ray0 + float(i) * c.ray_step) * tq.g - c.p0;
    float h = dot(c.n0, d) * c.inv_plane;
    Tap tp;
#if USE_EXTENT
    float dv = dot(d, c.view0);
    tp.arg = h * h + dot(d, d) * c.inv_extent2;
    tp.along2 = dv * dv * c.inv_extent2;
#else
    tp.arg = h * h;
    tp.along2 = 0.0;
#endif
    bool ok = inside && tq.g < 1.0;
    float cosine = dot(c.n0, tap_normal(tq, q, size));
    float s = max(cosine, u_normal_floor);
    for (int k = 0; k < NORMAL_SQUARINGS; ++k) s *= s;
    tp.similarity = ok ? s : 0.0;
    tp.cosine = ok ? cosine : -1.0;
    return tp;
}

// The weight of the neighbour i taps away from its terms.
float tap_weight(Centre c, int i, Tap tp) {
    return kernel_weight(c, i) * tp.similarity * exp(c.along_cut * tp.along2 - tp.arg);
}

// EVEN_ALONG: the pass keeps u_extent_along_even of the along-ray distance where every tap lies on the
// centre's surface as far as the normals tell (a surface texel, its normal within EVEN_COS of the centre's).
void even_share(inout Centre c, Tap tp[TAP_COUNT]) {
#if EVEN_ALONG
    bool even = true;
    for (int j = 0; j < TAP_COUNT; ++j) even = even && tp[j].cosine > EVEN_COS;
    if (even) c.along_cut = 1.0 - u_extent_along_even * u_extent_along_even;
#endif
}

// A pass's result from its weighted sums over the taps x (in taps from the centre) of AO a: sum w, sum w a and,
// with LOCAL_LINEAR, sum w x, sum w x², sum w x a. The plain weighted mean; or the local-linear fit's value at
// the centre, the mean less the fitted slope times the taps' mean offset (0 where they lie evenly about the
// centre): where the surface weights keep one side alone (a concave crease, AO's minimum) the mean was biased
// open by the slope across that side (filters.py: slope_ridge, with what it buys).
struct Sums {
    float w, wa, wx, wxx, wxa;
    vec4 pw, pwa;  // PHASE_BALANCE: sum w and sum w a of the taps in each phase of the 4x4 tile (x mod 4)
};

float pass_result(Sums s) {
    float mean = s.wa / s.w;
#if PHASE_BALANCE
    // Each phase's weight capped at the median of the four (the mean of the middle two), then the phases'
    // means weighed by that: on a plane every phase weighs the same and this is the mean; where the surface
    // weights keep one side alone (a crease) the phase nearest the centre weighed more and the tile showed.
    // Never below half the heaviest phase's: where the surface keeps a few taps of a phase alone (a small
    // object's edge), a median of near-zero weights would give them the centre's say.
    float top = max(max(s.pw.x, s.pw.y), max(s.pw.z, s.pw.w));
    float tau = (s.pw.x + s.pw.y + s.pw.z + s.pw.w - top - min(min(s.pw.x, s.pw.y), min(s.pw.z, s.pw.w))) * 0.5;
    tau = max(tau, PHASE_FLOOR * top);
    vec4 scale = min(vec4(1.0), tau / max(s.pw, vec4(1e-30)));
    float wb = dot(s.pw, scale);
    if (wb > 1e-6 * s.w) mean = dot(s.pwa, scale) / wb;
#endif
#if LOCAL_LINEAR
    float xm = s.wx / s.w;
    float slope = (s.wxa / s.w - xm * mean) / (s.wxx / s.w - xm * xm + u_slope_ridge);
    return clamp(mean - slope * xm, 0.0, 1.0);
#else
    return mean;
#endif
}

void add_tap(inout Sums s, float w, float x, float a) {
    s.w += w;
    s.wa += w * a;
#if PHASE_BALANCE
    vec4 at = vec4(equal(ivec4(int(x) & 3), ivec4(0, 1, 2, 3)));  // the tap's phase (step-1 passes)
    s.pw += w * at;
    s.pwa += w * a * at;
#endif
#if LOCAL_LINEAR
    s.wx += w * x;
    s.wxx += w * x * x;
    s.wxa += w * x * a;
#endif
}

// With SYMMETRIC, taps k and -k both weigh the less of their two weights (the offsets run symmetric, -k
// first): where the surface weights keep one side alone (a crease) the pair goes, and the taps left lie evenly
// about the centre, so their mean is a straight-line fit's value there with nothing extrapolated.
float pair_weight(float wt[TAP_COUNT], int j) {
#if SYMMETRIC
    return min(wt[j], wt[TAP_COUNT - 1 - j]);
#else
    return wt[j];
#endif
}

#if BLOCKS
// The offset of a blocked pass's tap j: -HALF_TAPS .. -1, 1 .. HALF_TAPS.
int run_offset(int j) {
    return j < HALF_TAPS ? j - HALF_TAPS : j - HALF_TAPS + 1;
}

// The blocked blur: AO at pixel px from the guided texels T[first .. first + TAP_COUNT] (T[first + HALF_TAPS]
// its own) along dir, ok[k]: T[k] inside the image. The centre lies on its own plane with its own normal: its
// weight is the kernel's alone. Constant bounds: unrolled, and the texels the pixels of a block share are
// fetched once.
float blur_run(ivec2 px, vec2 size, ivec2 dir, vec4 T[SPAN], bool ok[SPAN], int first) {
    vec4 t = T[first + HALF_TAPS];
    if (t.g >= 1.0) return 1.0;
    Centre c = centre_of(px, t, size, dir);
    float w0 = kernel_weight(c, 0);
    Sums s = Sums(w0, t.r * w0, 0.0, 0.0, 0.0, vec4(w0, 0.0, 0.0, 0.0), vec4(t.r * w0, 0.0, 0.0, 0.0));
    Tap tp[TAP_COUNT];
    for (int j = 0; j < TAP_COUNT; ++j) {
        int i = run_offset(j);
        tp[j] = tap_terms(c, i, T[first + HALF_TAPS + i], px + dir * i, size, ok[first + HALF_TAPS + i]);
    }
    even_share(c, tp);
    float wt[TAP_COUNT];
    for (int j = 0; j < TAP_COUNT; ++j) wt[j] = tap_weight(c, run_offset(j), tp[j]);
    for (int j = 0; j < TAP_COUNT; ++j) {
        int i = run_offset(j);
        add_tap(s, pair_weight(wt, j), float(i), T[first + HALF_TAPS + i].r);
    }
    return pass_result(s);
}
#endif

#if BLOCKS == 3
// Either pass at any step s, two pixels a fragment: x0 and x0 + s along the pass's axis from the SPAN texels
// x0 - HALF_TAPS s .. x0 + (HALF_TAPS + 1) s, each stored where it lies (imageStore, GL 4.2), so the result
// keeps the usual layout for the next pass, the upsample or the readback. Fragment a of the axis:
// x0 = (a / s) 2s + a % s.
void main() {
    ivec2 f = ivec2(gl_FragCoord.xy);
    ivec2 isize = textureSize(u_ao, 0);
    vec2 size = vec2(isize);
    int s = u_step;
    bool along_x = u_direction.x == 1;
    int a = along_x ? f.x : f.y;
    int x0 = (a / s) * 2 * s + a % s;
    ivec2 px = along_x ? ivec2(x0, f.y) : ivec2(f.x, x0);
    ivec2 dir = u_direction * s;
    int n = along_x ? isize.x : isize.y;
    vec4 T[SPAN];
    bool ok[SPAN];
    for (int k = 0; k < SPAN; ++k) {
        int x = x0 + (k - HALF_TAPS) * s;
        ok[k] = x >= 0 && x < n;
        T[k] = texelFetch(u_ao, clamp(px + dir * (k - HALF_TAPS), ivec2(0), isize - 1), 0);
    }
    float a0 = blur_run(px, size, dir, T, ok, 0);
    float a1 = blur_run(px + dir, size, dir, T, ok, 1);
#if GUIDE_OUT
    if (ok[HALF_TAPS]) imageStore(u_out, px, vec4(a0, T[HALF_TAPS].gba));
    if (ok[HALF_TAPS + 1]) imageStore(u_out, px + dir, vec4(a1, T[HALF_TAPS + 1].gba));
#else
    if (ok[HALF_TAPS]) imageStore(u_out, px, vec4(a0));
    if (ok[HALF_TAPS + 1]) imageStore(u_out, px + dir, vec4(a1));
#endif
}
#elif BLOCKS == 1
// The horizontal pass, two pixels a fragment (2x and 2x + 1 of row y): SPAN texels for both, not
// 2 (TAP_COUNT + 1); each written as its guided texel to its half-width target (the even and the odd columns).
void main() {
    ivec2 px = ivec2(2 * int(gl_FragCoord.x), int(gl_FragCoord.y));
    ivec2 isize = textureSize(u_ao, 0);
    vec2 size = vec2(isize);
    vec4 T[SPAN];
    bool ok[SPAN];
    for (int k = 0; k < SPAN; ++k) {
        int x = px.x - HALF_TAPS + k;
        ok[k] = x >= 0 && x < isize.x;
        T[k] = texelFetch(u_ao, ivec2(clamp(x, 0, isize.x - 1), px.y), 0);
    }
    ivec2 dir = ivec2(1, 0);
    f_ao = vec4(blur_run(px, size, dir, T, ok, 0), T[HALF_TAPS].gba);
    f_odd = vec4(blur_run(px + dir, size, dir, T, ok, 1), T[HALF_TAPS + 1].gba);
}
#elif BLOCKS == 2
// The vertical pass, a 2x2 block a fragment: rows 2y - HALF_TAPS .. 2y + HALF_TAPS + 1 of the even and the
// odd columns, 2 SPAN texels for 4 pixels, not 4 (TAP_COUNT + 1); their AO as one texel (gl_passes.read_ao
// unblocks it).
void main() {
    ivec2 b = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(u_size);
    int y0 = 2 * b.y;
    vec4 E[SPAN];
    vec4 O[SPAN];
    bool ok[SPAN];
    for (int k = 0; k < SPAN; ++k) {
        int y = y0 - HALF_TAPS + k;
        ok[k] = y >= 0 && y < u_size.y;
        ivec2 q = ivec2(b.x, clamp(y, 0, u_size.y - 1));
        E[k] = texelFetch(u_ao, q, 0);
        O[k] = texelFetch(u_odd, q, 0);
    }
    ivec2 px = ivec2(2 * b.x, y0);
    ivec2 dir = ivec2(0, 1);
    f_ao = vec4(
        blur_run(px, size, dir, E, ok, 0),
        blur_run(px + ivec2(1, 0), size, dir, O, ok, 0),
        blur_run(px + ivec2(0, 1), size, dir, E, ok, 1),
        blur_run(px + ivec2(1, 1), size, dir, O, ok, 1));
}
#else
void write_ao(float ao, vec4 t) {
#if GUIDE_OUT
    f_ao = vec4(ao, t.gba);
#else
    f_ao = ao;
#endif
}

// One pixel a fragment, any offsets and step (the a-trous, the coarse schedule, bent normals).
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
    Centre c = centre_of(px, t, size, u_direction * u_step);
    // The centre tap lies on its own plane with its own normal: its weight is the kernel's alone.
    float w0 = kernel_weight(c, 0);
    Sums s = Sums(w0, t.r * w0, 0.0, 0.0, 0.0, vec4(w0, 0.0, 0.0, 0.0), vec4(t.r * w0, 0.0, 0.0, 0.0));
#ifdef BENT
    bent = texelFetch(u_bent_in, px, 0).xyz * w0;
#endif
    Tap tp[TAP_COUNT];
    float at[TAP_COUNT];
    ivec2 qs[TAP_COUNT];
    for (int j = 0; j < TAP_COUNT; ++j) {
        int i = OFFSETS[j];
        ivec2 q = px + u_direction * (i * u_step);
        bool inside = all(greaterThanEqual(q, ivec2(0))) && all(lessThan(q, isize));
        q = clamp(q, ivec2(0), isize - 1);
        vec4 tq = texelFetch(u_ao, q, 0);
        tp[j] = tap_terms(c, i, tq, q, size, inside);
        at[j] = tq.r;
        qs[j] = q;
    }
    even_share(c, tp);
    float wt[TAP_COUNT];
    for (int j = 0; j < TAP_COUNT; ++j) wt[j] = tap_weight(c, OFFSETS[j], tp[j]);
    for (int j = 0; j < TAP_COUNT; ++j) {
        float w = pair_weight(wt, j);
        add_tap(s, w, float(OFFSETS[j]), at[j]);
#ifdef BENT
        bent += texelFetch(u_bent_in, qs[j], 0).xyz * w;
#endif
    }
    // kernel[0] > 0, so s.w > 0. (Bent normals take the plain mean.)
    write_ao(pass_result(s), t);
#ifdef BENT
    f_bent = vec4(bent / s.w, 0.0);
#endif
}
#endif
