#version 330 core
// One pass of the surface-aware denoiser (NumPy twin: service/render/denoise.py): 5 taps along one axis,
// u_step pixels apart (1 for the blur, 1 and 2 in its coarse schedule; 1, 2, 4 for the a-trous), each
// weighed by the kernel and by how well the neighbour lies on the centre pixel's surface:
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
// weight = kernel[|k|] * exp(-h^2 - r^2) * similarity. Positions and normals come from the packed G-buffer
// the AO pass read. With BENT defined the bent normals (RGBA16F, not normalised) are averaged with the same
// weights in the same pass.
//
// The pipeline compiles one program per filter, normal encoding and bent-normal need, prepending
//   #define NORMAL_SQUARINGS n, USE_EXTENT 0|1, ORTHOGRAPHIC 0|1, VIEW_ENCODING 0|1 (and BENT)
// because llvmpipe runs both sides of a branch on a uniform. Written for its cost model (a fixed 5-tap
// loop, the neighbour's position as its depth times the centre's ray plus k ray steps, the power as
// squarings, the choices made at compile time), the two blur passes cost about 0.4x the hemisphere's AO
// pass at 256², where the same weights written plainly cost 0.75x and the 9-tap relative-depth blur it
// replaces 0.7x (medians of 20-30 interleaved runs on cornell/front, loaded 2-core machine). Of what is
// left, the second texel fetch a tap and the normal term are about a third each.
#include "packing.glsl"

uniform sampler2D u_ao;        // R8 / R16F / R32F, NEAREST
uniform sampler2D u_bent_in;   // RGBA16F bent normals (xyz), with BENT
uniform sampler2D u_gbuffer;   // NEAREST, read with texelFetch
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
layout(location = 0) out float f_ao;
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

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    ivec2 isize = textureSize(u_gbuffer, 0);
    vec2 size = vec2(isize);
    vec4 t = texelFetch(u_gbuffer, px, 0);
#ifdef BENT
    f_bent = vec4(0.0);
    vec3 bent = vec3(0.0);
#endif
    if (is_background(t)) { f_ao = 1.0; return; }
    vec3 n0 = gbuffer_normal(t, px, size, u_ndc_scale, u_ndc_offset, VIEW_ENCODING);
    // A neighbour k taps away at depth d is at base0 + k base_step + d (ray0 + k ray_step)
    vec3 base0 = texel_point(vec2(px), size, 0.0);
    vec3 ray0 = texel_point(vec2(px), size, 1.0) - base0;
    vec2 q1 = vec2(px + u_direction * u_step);
    vec3 base_step = texel_point(q1, size, 0.0) - base0;
    vec3 ray_step = texel_point(q1, size, 1.0) - base_step - base0 - ray0;
    vec3 p0 = base0 + ray0 * unpack_depth01(t);
    float plane = u_plane * u_radius;
    float quantum = u_depth_steps * u_far / DEPTH_LEVELS;
    float inv_plane = inversesqrt(max(plane * plane + quantum * quantum, 1e-30));
#if USE_EXTENT
    float inv_extent = 1.0 / max(u_extent * u_radius, 1e-30);
#endif
    // The centre tap lies on its own plane with its own normal: its weight is the kernel's alone (a fifth
    // of the pass's work saved).
    float wsum = u_kernel[0];
    float sum = texelFetch(u_ao, px, 0).r * wsum;
#ifdef BENT
    bent = texelFetch(u_bent_in, px, 0).xyz * wsum;
#endif
    for (int j = 0; j < 4; ++j) {
        int i = j < 2 ? j - 2 : j - 1;  // -2, -1, 1, 2
        ivec2 q = px + u_direction * (i * u_step);
        bool inside = all(greaterThanEqual(q, ivec2(0))) && all(lessThan(q, isize));
        q = clamp(q, ivec2(0), isize - 1);
        vec4 tq = texelFetch(u_gbuffer, q, 0);
        float code = unpack_code(tq);
        vec3 d = base0 + float(i) * base_step + (ray0 + float(i) * ray_step) * (code / DEPTH_LEVELS) - p0;
#if VIEW_ENCODING
        vec3 nq = unpack_normal_view(tq, pixel_to_eye(vec2(q), size, u_ndc_scale, u_ndc_offset));
#else
        vec2 xy = tq.rg * 2.0 - 1.0;  // unpack_normal without its normalize: unit up to rounding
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
        float w = (inside && code < DEPTH_LEVELS) ? u_kernel[abs(i)] * exp(-h * h - r2) * c : 0.0;
        sum += texelFetch(u_ao, q, 0).r * w;
#ifdef BENT
        bent += texelFetch(u_bent_in, q, 0).xyz * w;
#endif
        wsum += w;
    }
    // kernel[0] > 0, so wsum > 0.
    f_ao = sum / max(wsum, 1e-30);
#ifdef BENT
    f_bent = vec4(bent / max(wsum, 1e-30), 0.0);
#endif
}
