#version 330 core
// The caps that close an open solid's holes (service/scene/solid.py), drawn in an occlusion query after a
// culled layer: only whether a fragment passes the depth test matters (GpuMesh.caps_seen); nothing is
// written (the query's framebuffer has no colour and a read-only depth). For a peel (PEEL 1: the back
// layer, 2: the second), a pixel whose peel is empty either way does not count: the first peel has nothing
// where the G-buffer holds background, the second where the first found nothing (gbuffer_back.frag). Else
// every view through the bunny's base would redraw the second peel (its depth is mostly cleared).
#include "packing.glsl"
#if PEEL
uniform sampler2D u_gbuffer;
#endif
#if PEEL == 2
uniform sampler2D u_behind;
#endif

void main() {
#if PEEL == 1
    if (is_background(texelFetch(u_gbuffer, ivec2(gl_FragCoord.xy), 0))) discard;
#elif PEEL == 2
    vec4 b = texelFetch(u_behind, ivec2(gl_FragCoord.xy), 0);
    if (floor(b.r * 255.0 + 0.5) * 256.0 + floor(b.g * 255.0 + 0.5) >= DEPTH_LEVELS) discard;
#endif
}
