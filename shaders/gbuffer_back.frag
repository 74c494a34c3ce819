#version 330 core
// The back layer: per pixel, the depth of the nearest surface behind the one the G-buffer holds (depth
// peeling, one layer). For a closed mesh that is where the ray leaves the solid it entered, so the pixel's
// first solid occupies [front, back] along its ray; thin slats come out thin, spheres and boxes thick.
// Peeling, not only culling front faces, because winding is not trusted (inverted or mixed meshes are
// common); where a mesh is known to close solids (scene/solid.py) the pass culls as well (gl_passes.py).
// Written as the same 16-bit code as the G-buffer's depth, in RG; cleared to 65535 (nothing behind).
// With SECOND defined, the second peel: the nearest surface behind the back layer u_behind, where the next
// solid along the ray begins (the Cornell box's back wall behind a box, which one peel cannot see).
#include "packing.glsl"
in vec3 v_pos;
uniform sampler2D u_gbuffer;   // the front layer, NEAREST
uniform float u_far;
#ifdef SECOND
uniform sampler2D u_behind;    // the first back layer, NEAREST
#endif
out vec4 f_back;

// Fragments within this many depth steps of the front code are the front surface itself (the code rounds
// to half a step; a duplicated face is the same surface too).
const float PEEL_STEPS = 2.0;

void main() {
    vec4 front = texelFetch(u_gbuffer, ivec2(gl_FragCoord.xy), 0);
    float d = -v_pos.z / u_far;
    if (is_background(front) || d * DEPTH_LEVELS <= unpack_code(front) + PEEL_STEPS) discard;
#ifdef SECOND
    vec4 b = texelFetch(u_behind, ivec2(gl_FragCoord.xy), 0);
    float behind = floor(b.r * 255.0 + 0.5) * 256.0 + floor(b.g * 255.0 + 0.5);
    if (behind >= DEPTH_LEVELS || d * DEPTH_LEVELS <= behind + PEEL_STEPS) discard;
#endif
    float code = clamp(floor(d * DEPTH_LEVELS + 0.5), 0.0, DEPTH_LEVELS - 1.0);
    float hi = floor(code / 256.0);
    f_back = vec4(hi / 255.0, (code - hi * 256.0) / 255.0, 0.0, 0.0);
}
