#version 330 core
// Half-resolution AO reads the full-resolution G-buffer (and back layer, face normals) at every other
// texel: half texel q is full texel 2q, at that texel's own centre ray (upsample.half_camera), so the values
// are exact and the mesh is rasterised once. Rasterising a half-resolution G-buffer of its own cost a second
// geometry pass (and a second back layer for ssrt): 20-30 ms of a 256² frame of a 70k-triangle mesh on
// llvmpipe. Compiled for float and for integer (rtao's traced surface) targets.
#ifdef INTEGER
uniform usampler2D u_src;
out uvec4 f_out;
#else
uniform sampler2D u_src;
out vec4 f_out;
#endif
void main() {
    // (clamped: an image 1 or 2 texels wide still has a 2x2 half image)
    f_out = texelFetch(u_src, min(2 * ivec2(gl_FragCoord.xy), textureSize(u_src, 0) - 1), 0);
}
