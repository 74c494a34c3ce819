#version 330 core
// Classic normal-oriented hemisphere SSAO (Crytek / LearnOpenGL lineage), reading only the packed G-buffer.
// A kernel of points in the hemisphere about n (rotated per pixel by the 4x4 noise, its lengths turned by the
// jitter tile) is tested against the depth buffer: a point behind the visible surface counts as occluded, if
// that surface is near enough (range check). Kernel lengths, bias and range were tuned against the ray-traced
// reference (bench/tune.py).
//
// The range check weighs an occluding surface by its 3-D distance from p, so a wall receding from a crease,
// whose texels in front of a sample lie far towards the eye because the wall itself spans that depth, was
// dropped as "another object in front": the back wall beside the Cornell box's side walls and both faces of
// the crease sample read too open. Where the occluder's surface is seen edge-on and faces p, its depth offset
// now counts EDGE_DEPTH_SHARE of itself, with the square of |n_o.v_o| back to all of it (as gtao's
// thin-occluder guess, shaders/ao_gtao.frag; the NumPy twin service/render/hemisphere.py). Measured against
// the check in full, pooled at 256² (54 views, training / held-out): 23.54 / 23.96 -> 23.58 / 24.47 dB with
// 0.5, 23.40 / 24.50 with 0.25, 23.61 / 24.29 with 0.75; 0.5 was best on every row of docs/stability.md it
// moved (the thin fence 0.0514 -> 0.0476, 0.0489 at 0.75; the corner crease 0.0445 -> 0.0397); 43 views
// better, 5 worse (crease-wide/grazing -0.65 dB, darker); the samples at 512² (docs/samples.md: still-life /
// cornell-box / stairs / crease) 27.7 / 18.7 / 25.5 / 28.1 -> 28.2 / 19.9 / 26.1 / 31.1 dB; the AO pass 1.03x
// at 256², 1.12x on the cornell-box at 512², the frame 1.06x (one interleaved run).
#include "packing.glsl"
const int MAX_SAMPLES = 256;

uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
uniform sampler2D u_noise;     // JITTER_TILE: the 4x4 rotation vectors in RG (unorm, mapped to [-1,1]), jitter in B
uniform vec3 u_kernel[MAX_SAMPLES]; // cosine-distributed unit directions times a length parameter t in (0,1)
uniform int u_samples;
uniform float u_radius;        // world units
uniform float u_bias;          // lift of the kernel origin along n, fraction of the radius
uniform float u_kernel_min;    // shortest sample, fraction of R: length = R * mix(kernel_min, 1, t^power)
uniform float u_kernel_power;  // 2 = the classic crowding of samples towards the centre
uniform float u_range;         // range check: the occluding surface must lie within range*R of the point
uniform vec2 u_ndc_scale;
uniform vec2 u_ndc_offset;
uniform float u_far;
layout(location = 0) out vec4 f_ao;  // guided_ao: AO in .r, what the blur's weights read beside it
#ifdef BENT
layout(location = 1) out vec4 f_bent;
#endif
// Compiled twice (service/render/pipeline.py): with BENT defined it also writes the bent normal to f_bent;
// without it (no bent_normal asked for) the default path pays nothing for them.

#ifndef EDGE_DEPTH_SHARE
#define EDGE_DEPTH_SHARE 0.5  // the range check's depth offset kept for a surface seen edge-on (the header)
#endif
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec2 size = vec2(textureSize(u_gbuffer, 0));
    vec4 t = texelFetch(u_gbuffer, px, 0);
#ifdef BENT
    f_bent = vec4(0.0);
#endif
    if (is_background(t)) { f_ao = guided_ao(1.0, t); return; }
    vec3 p = texel_position(px, t, size, u_ndc_scale, u_ndc_offset, u_far);
    vec3 n = gbuffer_normal(t, px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);

    vec4 noise = texelFetch(u_noise, px % JITTER_TILE, 0);
    mat3 tbn = noise_frame(n, noise.rg * 2.0 - 1.0);
    // The kernel's length parameters t turned per pixel by the tile's jitter (t -> fract(t + jitter)): with
    // the same lengths in every pixel the 4x4 tile's average stepped as the distance to an occluder grew
    // (streaks on the cornell-box sample's side walls; packing.glsl: JITTER_TILE).
    float jitter = noise.b;

    // Lift the sample off the surface along the normal: quantised depth and 8-bit normals otherwise
    // put samples of a flat surface behind itself (acne at grazing angles).
    vec3 origin = p + n * (u_bias * u_radius);
    float occlusion = 0.0;
#ifdef BENT
    vec3 deficit = vec3(0.0);  // sum of occlusion x direction: the bent normal's missing part
#endif
    for (int i = 0; i < u_samples; ++i) {
        vec3 k = u_kernel[i];
        float kt = length(k);
        float len = mix(u_kernel_min, 1.0, pow(max(fract(kt + jitter), 1e-3), u_kernel_power));
        vec3 dir = tbn * (k / kt);  // cosine-distributed about n
        vec3 s = origin + dir * (len * u_radius);
        if (s.z >= 0.0) continue;
        vec2 tc = project_to_texel(s, size, u_ndc_scale, u_ndc_offset);
        if (any(lessThan(tc, vec2(0.0))) || any(greaterThanEqual(tc, size))) continue;
        ivec2 q = ivec2(tc);
        vec4 ts = texelFetch(u_gbuffer, q, 0);
        if (is_background(ts)) continue;
        vec3 occluder = texel_position(q, ts, size, u_ndc_scale, u_ndc_offset, u_far);
        // The depth test "scene in front of the sample", made at the fetched texel's centre rather than at
        // the sample's own sub-pixel position: along one ray, being in front is being higher above p's
        // tangent plane. Comparing heights keeps a flat surface from occluding itself through texel
        // snapping, which at grazing angles spans more depth than any bias (tests/test_ao_sanity.py).
        if (dot(n, occluder - p) <= dot(n, s - p)) continue;
        // Range check on the occluding surface itself (rebuilt at the sample's texel), in 3-D: a surface
        // far from the point (another object in front) hides the sample without occluding the point.
        // ... with the occluder's depth offset halved where its surface is seen edge-on and faces p (a wall
        // receding from a crease spans the depth it is seen over; as gtao's thin-occluder guess: the header).
        vec3 no = gbuffer_normal(ts, q, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
        vec3 dlt = occluder - p;
        float reach = length(vec3(dlt.xy, dlt.z * edge_on_share(no, occluder, dlt, EDGE_DEPTH_SHARE)));
        float occ = smoothstep(0.0, 1.0, u_range * u_radius / max(reach, 1e-12));
        occlusion += occ;
#ifdef BENT
        deficit += occ * dir;
#endif
    }
    f_ao = guided_ao(1.0 - occlusion / float(max(u_samples, 1)), t);
    // Bent normal: the mean unoccluded sample direction, E[w V] = E[w] - E[w (1 - V)], with E[w] exact.
#ifdef BENT
    f_bent = vec4(bent_from_deficit(n, deficit / float(max(u_samples, 1))), 0.0);
#endif
}
