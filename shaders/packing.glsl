// Packed G-buffer: one RGBA8 texel per pixel. NumPy twin: service/render/packing.py.
//   R,G = camera-space normal x,y as n*0.5+0.5 (z rebuilt facing the camera)
//   B,A = linear view depth / far as 16 bits, high byte in B, low byte in A
// Background (cleared) is depth code 65535; surfaces quantise to at most 65534.

const float DEPTH_LEVELS = 65535.0;

// The projection: 0 perspective (rays from the eye), 1 orthographic (parallel rays along -z). Either way
// NDC = u_ndc_scale * xy / w + u_ndc_offset, w = -z or 1. And how the G-buffer holds normals: 0 camera
// space, 1 relative to the view ray (gbuffer_normal). Both compiled in: the pipeline prepends
// #define ORTHOGRAPHIC and VIEW_ENCODING to every program (pipeline.py: variant_defines). As uniforms they
// cost ssrt's pass 27% and the hemisphere's 14% at 512² on llvmpipe, which runs both sides of a branch on
// a uniform; compiled in, the branches fold away.
#ifndef ORTHOGRAPHIC
#define ORTHOGRAPHIC 0
#endif
#ifndef VIEW_ENCODING
#define VIEW_ENCODING 0
#endif

vec4 pack_gbuffer(vec3 n, float depth_over_far) {
    float code = clamp(floor(depth_over_far * DEPTH_LEVELS + 0.5), 0.0, DEPTH_LEVELS - 1.0);
    float hi = floor(code / 256.0);
    float lo = code - hi * 256.0;
    // RG are rounded to 8 bits by the UNORM conversion; BA are exact integers / 255.
    return vec4(n.xy * 0.5 + 0.5, hi / 255.0, lo / 255.0);
}

// Decoded from texelFetch only: a filtered fetch would mix the high and low depth bytes.
float unpack_code(vec4 t) {
    return floor(t.b * 255.0 + 0.5) * 256.0 + floor(t.a * 255.0 + 0.5);
}

bool is_background(vec4 t) {
    return unpack_code(t) >= DEPTH_LEVELS;
}

// depth / far in [0, 1]
float unpack_depth01(vec4 t) {
    return unpack_code(t) / DEPTH_LEVELS;
}

// How far above the tangent plane at p (unit normal n) the 16-bit depth's rounding alone can put a point q
// (both camera space, rebuilt from the G-buffer): each is off by up to half a step along its own view ray.
// A neighbour no higher than this is the plane itself; counted as an occluder, the quantisation reads as AO
// where a step is large against R (docs/stability.md: the depth cluster at 0.1, steps about 5 R).
float depth_step_height(vec3 n, vec3 p, vec3 q, float far) {
    float half_step = 0.5 * far / DEPTH_LEVELS;
    if (ORTHOGRAPHIC == 1) return 2.0 * half_step * abs(n.z);
    return half_step * (abs(dot(n, p)) / max(-p.z, 1e-30) + abs(dot(n, q)) / max(-q.z, 1e-30));
}

// The share of its depth offset a neighbour's distance keeps in the horizon methods' and the hemisphere's
// thin-occluder heuristics: 1 for a surface seen face-on, falling with |ns.v_s|² to `edge` for one seen
// edge-on (a wall receding from a crease spans the depth it is seen over; it is not a slat in front), and 1
// wherever p lies behind the neighbour's plane. ns its unit normal, s its camera-space point, delta = s - p;
// |ns.v_s|² is (ns.s)² / s.s, without a normalize. NumPy twin: packing.py's edge_on_share.
float edge_on_share(vec3 ns, vec3 s, vec3 delta, float edge) {
    if (dot(ns, delta) >= 0.0) return 1.0;
    float ns_s = dot(ns, s);
    float facing2 = ORTHOGRAPHIC == 1 ? ns.z * ns.z : ns_s * ns_s / max(dot(s, s), 1e-30);
    return mix(edge, 1.0, facing2);
}

// The solid the horizon methods guess behind a neighbour s = p + h that lies beyond R (the depth buffer holds only
// an occluder's front; shaders/ao_hbao.frag's header says what it buys): the part of s's eye ray past s, from
// where it enters R about p to where it comes nearest p, cut at `thick_r` x R and at `thick_depth` of s's depth
// (a thin pole beside the camera is not a thick one). d the ray's direction away from the eye; t_in, t_out its
// span past s; false where the ray never enters R or the guess ends before it does. NumPy twin: packing.py's
// behind_span.
bool behind_span(vec3 h, vec3 s, float radius, float thick_r, float thick_depth, out vec3 d, out float t_in, out float t_out) {
    d = ORTHOGRAPHIC == 1 ? vec3(0.0, 0.0, -1.0) : normalize(s);
    t_in = 0.0;
    t_out = 0.0;
    float tc = -dot(d, h);
    if (tc <= 0.0) return false;
    vec3 hc = h + tc * d;
    float dc2 = dot(hc, hc);
    if (dc2 >= radius * radius) return false;
    t_in = tc - sqrt(radius * radius - dc2);
    t_out = min(tc, min(thick_r * radius, thick_depth * -s.z));
    return t_in < t_out;
}
// The depth where behind_span's solid would end (its t_out's point's z), cheaper: no square root; 1e30 (no solid,
// nothing to hold) where the ray never comes within R of p. NumPy twin: packing.py's behind_end_z.
float behind_end_z(vec3 h, vec3 s, float radius, float thick_r, float thick_depth) {
    vec3 d = ORTHOGRAPHIC == 1 ? vec3(0.0, 0.0, -1.0) : normalize(s);
    float tc = -dot(d, h);
    vec3 hc = h + tc * d;
    if (tc <= 0.0 || dot(hc, hc) >= radius * radius) return 1e30;
    return s.z + min(tc, min(thick_r * radius, thick_depth * -s.z)) * d.z;
}
const int BEHIND_POINTS = 3;  // the span's points the horizon methods take, evenly from t_in (excluded) to t_out

// What an AO pass writes when the denoiser follows (shaders/blur.frag reads one texel a tap, not the AO and
// the G-buffer apart): AO, depth/far (1 on the background) and the normal bytes of G-buffer texel t, into
// RGBA16 (exact for the 16-bit code and the bytes) or RGBA32F; an R8 / R32F target keeps the AO alone.
// NumPy twin: packing.py's guided.
vec4 guided_ao(float ao, vec4 t) {
    return vec4(ao, is_background(t) ? 1.0 : unpack_depth01(t), t.rg);
}

vec3 unpack_normal(vec4 t) {
    vec2 xy = t.rg * 2.0 - 1.0;
    return normalize(vec3(xy, sqrt(max(0.0, 1.0 - dot(xy, xy)))));
}

// Camera-space ray to the far plane through the centre of texel `px` (z = -far), perspective.
// u_ndc_scale/u_ndc_offset: NDC = scale * xy/(-z) + offset, from the real projection.
vec3 far_ray(vec2 px, vec2 size, vec2 ndc_scale, vec2 ndc_offset, float far) {
    vec2 ndc = (px + 0.5) / size * 2.0 - 1.0;
    return vec3((ndc - ndc_offset) / ndc_scale, -1.0) * far;
}

// Camera space -> texel coordinates (continuous), with the full projection.
vec2 project_to_texel(vec3 p, vec2 size, vec2 ndc_scale, vec2 ndc_offset) {
    vec2 ndc = ndc_scale * p.xy / (ORTHOGRAPHIC == 1 ? 1.0 : -p.z) + ndc_offset;
    return (ndc * 0.5 + 0.5) * size;
}

// Camera-space point at depth/far d on the ray through the centre of texel `q`, either projection:
// orthographic rays are parallel, so x, y are the texel's own at any depth and only z comes from d.
vec3 point_at_depth(ivec2 q, float d, vec2 size, vec2 ndc_scale, vec2 ndc_offset, float far) {
    if (ORTHOGRAPHIC == 1) {
        vec2 ndc = (vec2(q) + 0.5) / size * 2.0 - 1.0;
        return vec3((ndc - ndc_offset) / ndc_scale, -far * d);
    }
    return far_ray(vec2(q), size, ndc_scale, ndc_offset, far) * d;
}

// Camera-space position of the surface stored in texel `q` (its centre), t = texelFetch(.., q, 0).
vec3 texel_position(ivec2 q, vec4 t, vec2 size, vec2 ndc_scale, vec2 ndc_offset, float far) {
    return point_at_depth(q, unpack_depth01(t), size, ndc_scale, ndc_offset, far);
}

// Texels per camera-space unit, per axis, at camera-space point p (the screen size of a world length).
vec2 texels_per_unit(vec3 p, vec2 size, vec2 ndc_scale) {
    return ndc_scale * size * 0.5 / (ORTHOGRAPHIC == 1 ? 1.0 : -p.z);
}

// Unit vector from camera-space point p towards the eye along its ray.
vec3 view_vector(vec3 p) {
    return ORTHOGRAPHIC == 1 ? vec3(0.0, 0.0, 1.0) : normalize(-p);
}

// u_noise's tile (service/render/methods.py: JITTER_TILE, noise_tile): RG the 4x4 rotations repeated, B
// hbao's and gtao's step jitter, which does not repeat every 4x4 (methods.py: step_jitter says why).
const int JITTER_TILE = 64;

// 4x4 ordered-dither (Bayer) value in (0, 1) for pixel q: a second per-pixel noise, independent of the
// rotation texture, used to jitter ssrt's marching steps (tile_jitter).
float bayer4(ivec2 q) {
    ivec2 m = q % 4;
    int i = ((m.x & 1) ^ (m.y & 1)) * 2 + (m.y & 1);      // 2x2 level
    int j = (((m.x >> 1) & 1) ^ ((m.y >> 1) & 1)) * 2 + ((m.y >> 1) & 1);
    return (float(i * 4 + j) + 0.5) / 16.0;
}

// The super-tile: 2x2 of the 4x4 noise tiles, phase 0..3 (tiles (0,0), (1,1), (1,0), (0,1) in
// tile_phase's order). A 4x4 tile gives each of its 16 rotations one step jitter, so a march direction that
// meets an occluder crosses it with one fixed ladder of steps per tile, and the tile's average changes in a
// staircase with the distance to the occluder: bands along a room's edges, streaks on a grazing wall (the
// cornell-box sample at 512², R 61-97 texels, 8 steps). ssrt shifts its jitter by a quarter and its
// rotation by a quarter of the noise's spacing per phase (64 rotations, each with 4 ladders, per 8x8), and
// its denoiser's super-tile pass (4 diagonal taps, since replaced by its wide iteration, which weighs the
// four phases alike on a plane: service/render/filters.py, TILED) averaged the four phases: pooled
// PSNR at 256² (54 views; train / held-out) 33.87 / 34.37 -> 34.34 / 34.63 dB, the cornell-box sample at
// 512² 32.1 -> 33.2 dB, its bands gone. The same on hbao, gtao and the hemisphere took their bands and
// striations away too at no accuracy cost (within 0.05 dB), but the pass is a full-screen pass of 4 taps:
// 9-12 ms at 512² on llvmpipe, which doubles their blur (the hemisphere's 14.8 -> 26.8 ms against its AO
// pass's 54, bunny front) past issue 12's third; for ssrt, whose AO pass costs more, blur / ao goes 0.13 ->
// 0.23 at 512² and 0.14 -> 0.26 at 256². hbao and gtao take their step jitter, and the hemisphere the turn
// of its kernel lengths, from a 64x64 tile instead (JITTER_TILE: a fine grain in place of the staircase, no
// extra pass); for ssrt that jitter without the super-tile cost -0.57 / -0.19 dB.
// Only where R spans many texels: a quarter of a step moves a sample by about R / (4 x steps) texels, and
// where that is under a texel the phases fetch much the same texels and averaging them only blurs (hbao and
// gtao with the share 1 everywhere: -0.21 and -0.23 dB held-out, the tight views, R 11-20 texels, down to
// -1.9 dB). The share rises from 0 at SUPER_TILE_FROM texels to 1 at SUPER_TILE_FULL (R projected at the
// pixel's depth; NumPy twin: packing.py's super_tile_share).
const float SUPER_TILE_FROM = 32.0;  // a quarter step of 8 moves a sample 1 texel
const float SUPER_TILE_FULL = 64.0;  // and 2
// Where R projected at camera-space point p lies between texels.x and texels.y texels: 0 up to the first, 1
// from the second (NumPy twin: packing.py's radius_share).
float radius_share(vec3 p, vec2 size, vec2 ndc_scale, float radius, vec2 texels) {
    vec2 ppu = texels_per_unit(p, size, ndc_scale);
    return clamp((radius * 0.5 * (ppu.x + ppu.y) - texels.x) / (texels.y - texels.x), 0.0, 1.0);
}

float super_tile_share(vec3 p, vec2 size, vec2 ndc_scale, float radius) {
    return radius_share(p, size, ndc_scale, radius, vec2(SUPER_TILE_FROM, SUPER_TILE_FULL));
}

float tile_phase(ivec2 q) {
    ivec2 t = (q / 4) % 2;
    return float(t.x * 2 + (t.x ^ t.y));
}

// The step jitter of the super-tile: bayer4 shifted by share x a quarter per phase.
float tile_jitter(ivec2 q, float share) {
    return fract(bayer4(q) + share * tile_phase(q) * 0.25);
}

// -- View-ray-relative normal encoding (request option normal_encoding "view"; NumPy twin: packing.py's
// view_frame / pack_view / unpack_normal_view). The camera encoding above rebuilds z >= 0, but perspective
// makes visible normals with n.z < 0 (a surface near the screen edge, turned away from the optical axis
// yet towards the eye): those come back mirrored. A normal always faces the eye along its own pixel's ray,
// so expressed in a frame whose z axis is that ray (towards the eye) its z is >= 0: the same 4 bytes hold
// it, rebuilt exactly as above, and rotated back after unpacking. In the frame of the image centre's ray
// this is the camera encoding.

// Unit vector from the surface to the eye along the ray through the centre of texel `px` (camera space);
// +z for every texel of an orthographic camera (so there the view encoding is the camera encoding).
vec3 pixel_to_eye(vec2 px, vec2 size, vec2 ndc_scale, vec2 ndc_offset) {
    if (ORTHOGRAPHIC == 1) return vec3(0.0, 0.0, 1.0);
    return -normalize(far_ray(px, size, ndc_scale, ndc_offset, 1.0));
}

// Orthonormal frame (columns t, b, r) with third axis r = to_eye: the rotation taking camera z to r about
// z x r (Duff et al. 2017, "Building an Orthonormal Basis, Revisited"; r.z > 0 for every pixel ray, the
// sign branch only keeps it total).
mat3 view_frame(vec3 r) {
    float s = r.z >= 0.0 ? 1.0 : -1.0;
    float a = -1.0 / (s + r.z);
    float b = r.x * r.y * a;
    return mat3(vec3(1.0 + s * r.x * r.x * a, s * b, -s * r.x), vec3(b, s + r.y * r.y * a, -r.y), r);
}

// The per-pixel kernel frame of the methods that rotate a kernel about n (hemisphere, ssrt): columns tangent,
// bitangent, n, the tangent at the noise angle of r (a unit 2-vector) in a fixed frame about n (NumPy twin:
// packing.py's noise_frame). Projecting the camera-space vector (r, 0) onto the tangent plane instead
// collapsed the 16 rotations of the 4x4 noise to two (+-x, or +-y) on every surface whose normal is
// perpendicular to the view axis (floors, walls and ceilings seen at a slant): the kernel then kept one
// orientation along the surface, and its errors lined up into streaks (the cornell-box sample's side walls).
mat3 noise_frame(vec3 n, vec2 r) {
    mat3 f = view_frame(n);
    vec3 tangent = normalize(r.x * f[0] + r.y * f[1]);
    return mat3(tangent, cross(n, tangent), n);
}

vec4 pack_gbuffer_view(vec3 n, float depth_over_far, vec3 to_eye) {
    return pack_gbuffer(transpose(view_frame(to_eye)) * n, depth_over_far);
}

vec3 unpack_normal_view(vec4 t, vec3 to_eye) {
    return normalize(view_frame(to_eye) * unpack_normal(t));
}

// The camera-space normal of texel `px` under either encoding (0 = camera, 1 = view).
vec3 gbuffer_normal(vec4 t, ivec2 px, vec2 size, vec2 ndc_scale, vec2 ndc_offset, int encoding) {
    if (encoding == 1) return unpack_normal_view(t, pixel_to_eye(vec2(px), size, ndc_scale, ndc_offset));
    return unpack_normal(t);
}

// -- Bent normals (the mean unoccluded direction; NumPy twin: packing.py's bent_from_deficit). Every method
// estimates E[w V], the cosine-weighted mean of the unoccluded directions w, as E[w] - E[w (1 - V)] with the
// first term exact, 2/3 n (the mean of the cosine lobe), and only the occluded part estimated: so where
// nothing occludes the bent normal is the normal exactly, whatever the sample pattern. Not normalised here
// (the blur averages the vectors; images.py normalises).
vec3 bent_from_deficit(vec3 n, vec3 deficit) {
    return (2.0 / 3.0) * n - deficit;
}

// -- Slices drawn by their weight (hbao's direction pairs, gtao's slices; NumPy twin: horizon_weights.py's
// slice_bins and slice_angle). Both weigh a slice of screen angle phi by |n_p|, the length of n projected into
// the plane through v and phi, which on a surface seen at a slant runs from near 0 to 1 over the half turn: a
// slice drawn evenly then carried a weight that changed with the pixel's rotation, and the 4x4 tile's 16
// rotations a large spread (blotches on the cornell-box sample's side walls). Drawn from the density of
// SLICE_BINS bins of |n_p| instead (each bin's |n_p| at its centre, piecewise constant), a slice weighs
// |n_p| / its bin's, about 1: the same expectation (the bins' density divides out), less spread.
const int SLICE_BINS = 8;

// |n_p| at the bins' centres, (k + 0.5) / SLICE_BINS x pi, and their sum. The plane's normal is
// cross(dir, v) = cos(a) A + sin(a) B with A = cross(x, v), B = cross(y, v), so each bin is a few products.
void slice_bins(vec3 n, vec3 v, out float w[SLICE_BINS], out float w_sum) {
    vec3 a = vec3(0.0, -v.z, v.y);
    vec3 b = vec3(v.z, 0.0, -v.x);
    float an = dot(a, n), bn = dot(b, n), aa = dot(a, a), bb = dot(b, b), ab = dot(a, b), nn = dot(n, n);
    w_sum = 0.0;
    for (int k = 0; k < SLICE_BINS; ++k) {
        float ang = (float(k) + 0.5) / float(SLICE_BINS) * 3.14159265358979;
        float c = cos(ang), s = sin(ang);
        float num = c * an + s * bn;
        float den = c * c * aa + s * s * bb + 2.0 * c * s * ab;
        w[k] = sqrt(max(nn - num * num / max(den, 1e-12), 1e-8));  // (floored: every bin can be drawn)
        w_sum += w[k];
    }
}

// The slice angle in [0, pi) at quantile q in [0, 1) of the bins' density, and its bin's |n_p| (bin_w).
// Branch-free: each bin below the target adds its share of a bin's width.
float slice_angle(float w[SLICE_BINS], float w_sum, float q, out float bin_w) {
    float target = q * w_sum;
    float cum = 0.0;
    float bins = 0.0;
    bin_w = w[0];
    for (int k = 0; k < SLICE_BINS; ++k) {
        bins += clamp((target - cum) / w[k], 0.0, 1.0);
        if (target >= cum) bin_w = w[k];
        cum += w[k];
    }
    return bins / float(SLICE_BINS) * 3.14159265358979;
}
