#version 330 core
// Compiled per variant (service/render/pipeline.py: gbuffer_program): VIEW_ENCODING 0 or 1 (how normals are
// encoded) and, for each optional target below the frame asks for, WANT_FACE / WANT_SURFACE / WANT_RASTER
// defined as its output location (1, 2, 3 in that order among those wanted; only they are attached).
// One uber-shader with uniform branches instead cost 1.7x on the dense bunny at 512² on llvmpipe, which runs
// both sides of a branch (53 against 32 ms, best of 6): the G-buffer pass is bound by the fragments of small
// triangles, so every instruction here is paid at every covered texel of every triangle.
#include "packing.glsl"
in vec3 v_pos;
in vec3 v_normal;
uniform float u_far;
uniform vec2 u_size;            // target size in texels, and the projection's NDC scale/offset: the
uniform vec2 u_ndc_scale;       // pixel's ray, for the view encoding
uniform vec2 u_ndc_offset;
uniform int u_object;           // 0 = the mesh, 1 = occluder-only geometry (a ground with "visible": false)
layout(location = 0) out vec4 f_gbuffer;
#ifdef WANT_FACE
// The triangle's own normal (facing the viewer, encoded as the normal in f_gbuffer), for methods that cast
// about it as the reference does.
layout(location = WANT_FACE) out vec4 f_face;
#endif
#ifdef WANT_SURFACE
// The exact float view depth (float depth and position outputs, the points rtao traces from; the packed
// depth has 16 bits) and which geometry the texel shows, so occluder-only pixels can be cleared afterwards.
layout(location = WANT_SURFACE) out vec2 f_surface;
#endif
#ifdef WANT_RASTER
// The surface the CPU's ray tracer starts from (cpu_methods.raster_points), 8 bytes: the float view depth's
// bits, and the triangle's own normal facing the viewer, octahedral in 2 x 16 bits (~0.005 degrees;
// packing.oct_decode16 is its twin). Not the triangle's index (gl_PrimitiveID) and the mesh's vertices:
// reading gl_PrimitiveID took llvmpipe's draw off its shared-vertex path, +7-8 ms on the 69k-triangle
// bunny's 256² G-buffer; half floats for the normal (RGBA16F beside an RG32F depth) cost 1.3 ms more than
// the index at 512² on a light mesh.
layout(location = WANT_RASTER) out uvec2 f_raster;

uint oct_encode16(vec3 n) {
    n /= abs(n.x) + abs(n.y) + abs(n.z);
    vec2 e = n.xy;
    if (n.z < 0.0) e = (1.0 - abs(n.yx)) * vec2(n.x >= 0.0 ? 1.0 : -1.0, n.y >= 0.0 ? 1.0 : -1.0);
    uvec2 q = uvec2(floor(clamp(e * 0.5 + 0.5, 0.0, 1.0) * 65535.0 + 0.5));
    return q.x | (q.y << 16);
}
#endif

vec4 pack(vec3 n, float depth01) {
#if VIEW_ENCODING == 1
    vec3 to_eye = pixel_to_eye(floor(gl_FragCoord.xy), u_size, u_ndc_scale, u_ndc_offset);
    return pack_gbuffer_view(n, depth01, to_eye);
#else
    return pack_gbuffer(n, depth01);
#endif
}

void main() {
    // Direction of the viewing ray through this fragment: from the eye (perspective) or along -z.
    vec3 ray = ORTHOGRAPHIC == 1 ? vec3(0.0, 0.0, -1.0) : v_pos;
    // (Occluder-only geometry is one-sided: the pipeline draws it with back faces culled, so an invisible
    // floor seen from below hides nothing. Not a `discard` here: a shader that may discard loses early depth
    // testing on GPUs for every draw of the mesh, not only the floor's.)
    vec3 nf = cross(dFdx(v_pos), dFdy(v_pos));
    vec3 n = v_normal;
    float len = length(n);
    // Interpolation of opposite normals can cancel; fall back to the face's own normal.
    n = len > 1e-6 ? n / len : normalize(nf);
    // Winding is not trusted (inverted or mixed meshes are common): face the viewer.
    if (dot(n, ray) > 0.0) n = -n;
    float depth01 = -v_pos.z / u_far;
    f_gbuffer = pack(n, depth01);
#if defined(WANT_FACE) || defined(WANT_RASTER)
    nf = dot(nf, nf) > 0.0 ? normalize(nf) : n;
    if (dot(nf, ray) > 0.0) nf = -nf;
#endif
#ifdef WANT_FACE
    f_face = pack(nf, 0.0);
#endif
#ifdef WANT_SURFACE
    f_surface = vec2(-v_pos.z, float(u_object));
#endif
#ifdef WANT_RASTER
    f_raster = uvec2(floatBitsToUint(-v_pos.z), oct_encode16(nf));
#endif
}
