#version 330 core
// Compiled per variant (service/render/pipeline.py: gbuffer_program): VIEW_ENCODING 0 or 1 (how normals are
// encoded) and, for each optional target below the frame asks for, WANT_FACE / WANT_TRIANGLES / WANT_SURFACE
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
uniform int u_first_triangle;   // the draw's first triangle in the mesh (gl_PrimitiveID counts per draw)
layout(location = 0) out vec4 f_gbuffer;
#ifdef WANT_FACE
// The triangle's own normal (facing the viewer, encoded as the normal in f_gbuffer), for methods that cast
// about it as the reference does.
layout(location = WANT_FACE) out vec4 f_face;
#endif
#ifdef WANT_TRIANGLES
// The triangle's index in the drawn mesh, for the ray-traced method (its geometric normal and exact
// position).
layout(location = WANT_TRIANGLES) out uint f_triangle;
#endif
#ifdef WANT_SURFACE
// The exact float view depth (float depth and position outputs; the packed depth has 16 bits) and which
// geometry the texel shows, so occluder-only pixels can be cleared afterwards.
layout(location = WANT_SURFACE) out vec2 f_surface;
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
#ifdef WANT_FACE
    nf = dot(nf, nf) > 0.0 ? normalize(nf) : n;
    if (dot(nf, ray) > 0.0) nf = -nf;
    f_face = pack(nf, 0.0);
#endif
#ifdef WANT_TRIANGLES
    f_triangle = uint(gl_PrimitiveID + u_first_triangle);
#endif
#ifdef WANT_SURFACE
    f_surface = vec2(-v_pos.z, float(u_object));
#endif
}
