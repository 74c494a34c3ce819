#version 330 core
// Screen-space ray-traced AO against two depth layers: the packed G-buffer (front) and the back layer
// (gbuffer_back.frag: where the ray through a texel leaves the solid it entered). Estimates the project's
// quantity AO = 1/pi ∫ V_R(w) max(0, n·w) dw as the reference does, by rays: `rays` cosine-distributed
// directions about n (a Hammersley set, rotated per pixel by the 4x4 noise), each marched in `steps` points
// out to R; a ray is blocked when one of its points lies inside a solid, i.e. between the front and back
// layers of the texel it projects to. Thin slats are thin (the space behind them is free), and solids are
// solid (the contact shadow under a sphere comes from the points inside it), where a single depth layer has
// to guess (a height field, or a thickness heuristic).
//
// "Between", tested at the texel's centre ray as ao_hemisphere.frag does: along one camera ray, in front
// is higher above the pixel's tangent plane, so the point is inside when the front surface is higher and
// the back surface lower than the point. Comparing heights keeps a flat surface from occluding itself
// through texel snapping; comparing depths instead cost 9 dB on the sphere-on-a-plane view (NumPy
// prototype, 32 rays x 16 steps, filtered: 29.7 against 42.2 dB).
// Open shells (one-sided walls, a car body) have no back face of their own: the back layer holds some
// other surface or nothing; the solid behind a front surface is taken at most u_max_thickness * R deep.
//
// Split of u_samples (= points a pixel; each reads the front layer, the back one when the front passes):
// steps = min(samples, 8), rays = samples / steps: the presets 16, 32, 48, 64 -> 2, 4, 6, 8 rays of 8 steps
// (denoised, steps buy more than rays: NumPy prototype, 4x8 against 8x4 on five bench views, +3 to +7 dB).
#include "packing.glsl"
const int MAX_RAYS = 64;
const int MAX_STEPS = 8;
const float PLANE_MIN_COS = 0.1;  // cos 84 deg: a surface seen more edge-on is not intersected
const float PLANE_MAX_SLOPE = 9.5;  // tan 84 deg: the steepest depth slope a texel's plane is trusted with

in vec3 v_far_ray;
uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
uniform sampler2D u_back;      // back layer: 16-bit depth code in RG, 65535 = nothing behind
uniform sampler2D u_back2;     // SECOND_PEEL: where the next solid behind the back layer begins, the same code
uniform sampler2D u_noise;     // 4x4 rotation vectors in RG
uniform sampler2D u_face;      // the rasterised triangle's own normal, encoded as the G-buffer's in RG
uniform vec3 u_kernel[256];    // cosine-distributed directions (times a length, unused here)
uniform int u_samples;
uniform float u_radius;        // world units
uniform float u_bias;          // lift of the ray origins along n, fraction of R
uniform float u_max_thickness; // the deepest solid behind a front surface (along the view axis), fraction of R
uniform float u_min_thickness; // the thinnest solid, in step lengths (R / steps)
uniform float u_power;         // step distribution: t ~ ((k + jitter) / steps)^power, the last at R
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
layout(location = 0) out vec4 f_ao;  // guided_ao: AO in .r, what the blur's weights read beside it
#ifdef BENT
layout(location = 1) out vec4 f_bent;
#endif
// Compiled twice (service/render/pipeline.py): with BENT defined it also writes the bent normal to f_bent.

// Camera-space point of texel q's centre at depth/far d, either projection (linear in q for a given d).
vec3 texel_point(vec2 q, vec2 size, float d) {
    if (ORTHOGRAPHIC == 1) {
        vec2 ndc = (q + 0.5) / size * 2.0 - 1.0;
        return vec3((ndc - u_ndc_offset) / u_ndc_scale, -u_far * d);
    }
    return far_ray(q, size, u_ndc_scale, u_ndc_offset, u_far) * d;
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    vec4 t = texelFetch(u_gbuffer, px, 0);
#ifdef BENT
    f_bent = vec4(0.0);
#endif
    if (is_background(t)) { f_ao = guided_ao(1.0, t); return; }
    vec3 p = texel_position(px, t, size, u_ndc_scale, u_ndc_offset, u_far);
    // The rays leave about the triangle's own (geometric) normal, as the reference's do: about the smooth
    // shading normal instead, low-poly meshes lose (suzanne: 24.5 dB, see the commit).
    vec3 n = gbuffer_normal(vec4(texelFetch(u_face, px, 0).rg, t.ba), px, size, u_ndc_scale, u_ndc_offset,
                            VIEW_ENCODING);

    vec2 r = texelFetch(u_noise, px % 4, 0).rg * 2.0 - 1.0;
    // The rotation and the step jitter follow the 8x8 super-tile where R spans many texels (packing.glsl:
    // tile_phase; the denoiser's wide iteration weighs its phases alike: service/render/filters.py, TILED)
    float share = super_tile_share(p, size, u_ndc_scale, u_radius);
    float turn = share * tile_phase(px) * (2.0 * 3.14159265358979 / 64.0);
    r = vec2(cos(turn) * r.x - sin(turn) * r.y, sin(turn) * r.x + cos(turn) * r.y);
    mat3 tbn = noise_frame(n, r);

    int steps = min(u_samples, MAX_STEPS);
    int rays = clamp(u_samples / steps, 1, MAX_RAYS);
    // Per pixel, once: the step lengths (one jitter for all rays: their directions differ already) and
    // the height above the tangent plane of texel q's point at depth d, dot(n, texel_point(q, d) - p),
    // linear in q for either part: h(q, d) = dot(na, q) + na0 + d (dot(nq, q) + nc) - np.
    // Written so for llvmpipe: a pow, a far_ray and a length a step cost 30% of the pass.
    float jitter = tile_jitter(px, share);
    // Stretched so that the last point lies on R: at ((steps - 1 + jitter) / steps)^power R (0.905-1 R at 8
    // steps) the rest of the ray was never tested and every occluder there missed, a bias towards open
    // (pooled at 256², training / held-out, 24 samples: +0.0024 / +0.0038 -> +0.0003 / +0.0010, 34.34 /
    // 34.63 -> 34.46 / 35.16 dB before retuning; every preset gained at full and half resolution). One
    // factor for all the points (at most 1.105) keeps their stratification.
    float reach = u_radius / pow(max((float(steps) - 1.0 + jitter) / float(steps), 1e-3), u_power);
    float lens[MAX_STEPS];
    for (int k = 0; k < steps; ++k) lens[k] = pow((float(k) + jitter) / float(steps), u_power) * reach;
    vec3 origin = p + n * (u_bias * u_radius);
    float np = dot(n, p);
    vec3 base00 = texel_point(vec2(0.0), size, 0.0);
    vec3 ray00 = texel_point(vec2(0.0), size, 1.0) - base00;
    vec3 base10 = texel_point(vec2(1.0, 0.0), size, 0.0), base01 = texel_point(vec2(0.0, 1.0), size, 0.0);
    vec2 na = vec2(dot(n, base10 - base00), dot(n, base01 - base00));
    float na0 = dot(n, base00);
    vec2 nq = vec2(dot(n, texel_point(vec2(1.0, 0.0), size, 1.0) - base10 - ray00),
                   dot(n, texel_point(vec2(0.0, 1.0), size, 1.0) - base01 - ray00));
    float nc = dot(n, ray00);
    float h0 = u_bias * u_radius;
    // The solid behind a front surface is at most max_thickness * R deep along the view axis.
    float thick01 = u_max_thickness * u_radius / u_far;
    // and at least u_min_thickness step lengths (R / steps) deep along the view axis: a solid seen head-on
    // thinner than a step is otherwise stepped over by most rays (tuned: 1 step, +0.7 dB pooled over the
    // training views against none). Walls crossed obliquely can still be stepped over: testing the segment
    // between steps (docs/accuracy_notes.md) cost the pass 1.6-1.8x on llvmpipe, so it is not done. Slabs that
    // meet only along a room's inner edge leave a sliver of solid there, shorter than any step: the
    // cornell-box sample's three-wall corners read +0.07 too open until its walls were joined (+0.025).
    float thin01 = u_min_thickness * u_radius / (float(steps) * u_far);
    // Half a texel's footprint (per unit depth, perspective) times the steepest trusted slope.
    float slack = PLANE_MAX_SLOPE / min(size.x * u_ndc_scale.x, size.y * u_ndc_scale.y);
    float open = 0.0;
#ifdef BENT
    vec3 deficit = vec3(0.0);  // sum of the blocked rays' directions: the bent normal's missing part
#endif
    for (int i = 0; i < rays; ++i) {
        vec3 w = tbn * normalize(u_kernel[i]);
        float nw = dot(n, w);
        bool blocked = false;
        for (int k = 0; k < steps && !blocked; ++k) {
            vec3 s = origin + w * lens[k];
            if (s.z >= 0.0) break;  // behind the eye: nothing there is on screen
            vec2 tc = project_to_texel(s, size, u_ndc_scale, u_ndc_offset);
            // Off screen, a point is tested against the nearest edge texel: what continues beyond the edge
            // is most often the surface at the edge (a floor, a wall). Measured against stopping the ray
            // there (open): +0.3 dB pooled over the 16 bench views, +3.9 dB on crease/front.
            ivec2 q = clamp(ivec2(floor(tc)), ivec2(0), ivec2(size) - 1);
            vec4 ts = texelFetch(u_gbuffer, q, 0);
            if (is_background(ts)) continue;
            float front01 = unpack_depth01(ts);
            // In front of the texel's surface or behind it, along the point's own view ray. Compared at the
            // texel's centre ray (heights above this pixel's tangent plane, as before), the answer was lost in
            // texel snapping wherever another surface is seen at a slant to this one: the Cornell box's side
            // walls read 0.2 too open (cornell-wide/front, 64 rays x 8 steps: 20.5 -> 25.7 dB). Far from the
            // texel's depth (more than a slope-bounded half texel) the depths decide; near it, the texel's
            // surface is taken as the plane through its point with its G-buffer normal, met by the point's
            // own ray (the plane test on every step doubled the pass: 16 -> 27 ms at 256²).
            float fd = front01 * u_far, sd = -s.z;
            // Off screen, the edge texel's plane is extended (a better guess than its depth): no shortcut.
            float margin = q == ivec2(floor(tc)) ? (ORTHOGRAPHIC == 1 ? slack : slack * fd) : 1e30;
            if (sd < fd - margin) continue;  // clearly in front
            float behind = sd - fd;          // how deep s lies behind the surface along the view axis
            if (sd <= fd + margin) {
                vec3 nt = VIEW_ENCODING == 1
                    ? gbuffer_normal(ts, q, size, u_ndc_scale, u_ndc_offset, 1)
                    : vec3(ts.rg * 2.0 - 1.0, 0.0);
                if (VIEW_ENCODING != 1) nt.z = sqrt(max(0.0, 1.0 - dot(nt.xy, nt.xy)));
                vec3 f = texel_point(vec2(q), size, front01);
                float nv = ORTHOGRAPHIC == 1 ? nt.z : -dot(nt, s);  // nt . (towards the eye) x |s|
                if (nv > PLANE_MIN_COS * (ORTHOGRAPHIC == 1 ? 1.0 : length(s))) {
                    behind = ORTHOGRAPHIC == 1 ? dot(nt, f - s) / nt.z : -(dot(nt, f) / nv + 1.0) * s.z;
                } else {  // seen edge-on, the plane is ill-conditioned: heights at the centre ray
                    float nr = dot(nq, vec2(q)) + nc;       // dot(n, ray part of texel_point(q, .))
                    float nb = dot(na, vec2(q)) + na0 - np;  // and of its base, less dot(n, p)
                    if (front01 * nr + nb <= h0 + lens[k] * nw) continue;  // vs dot(n, s - p)
                    behind = 0.0;
                }
            }
            if (behind <= 0.0) continue;  // the point is in front of the surface
#if BACK_LAYER
            vec4 tb = texelFetch(u_back, q, 0);
            float back01 = (floor(tb.r * 255.0 + 0.5) * 256.0 + floor(tb.g * 255.0 + 0.5)) / DEPTH_LEVELS;
#else
            float back01 = 1.0;  // one depth layer: every front surface is max_thickness deep
#endif
            // Inside while the point is less deep behind the front surface than the solid's thickness there
            // (along the view axis, at the texel's centre), between thin01 and thick01.
            float depth01 = clamp(back01 - front01, thin01, thick01);
            blocked = behind < depth01 * u_far;
#if SECOND_PEEL
            // Beyond the texel's first solid: inside the next one along its ray, taken as deep as the first
            // (its own back is not measured). Sees what the first solid hides: the Cornell box's back wall
            // behind the boxes (held-out, 64 samples: cornell-wide/front 24.4 -> 26.6 dB, pooled 32.8 ->
            // 34.2). Taken max_thickness deep instead, a ray passing behind two parts of a mesh (the bunny's
            // ear, then its head) was blocked: pooled 31.2.
            if (!blocked && back01 < 1.0) {
                vec4 t2 = texelFetch(u_back2, q, 0);
                float next01 = (floor(t2.r * 255.0 + 0.5) * 256.0 + floor(t2.g * 255.0 + 0.5)) / DEPTH_LEVELS;
                blocked = next01 < 1.0 && sd > next01 * u_far && sd < (next01 + depth01) * u_far;
            }
#endif
        }
        open += blocked ? 0.0 : 1.0;
#ifdef BENT
        if (blocked) deficit += w;
#endif
    }
    f_ao = guided_ao(open / float(rays), t);
#ifdef BENT
    f_bent = vec4(bent_from_deficit(n, deficit / float(rays)), 0.0);  // E[w V] = E[w] - E[w (1 - V)]
#endif
}
