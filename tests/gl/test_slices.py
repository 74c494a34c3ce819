"""packing.glsl's slice_bins and slice_angle (hbao's direction pairs, gtao's slices drawn from the density of
|n_p|) run on the GL against their NumPy twin (service/render/horizon_weights.py), on random normals and view
vectors: the bins, their sum, the drawn angle and its bin's weight."""

from __future__ import annotations

import numpy as np

from service.render.horizon_weights import SLICE_BINS, slice_angle, slice_bins
from service.render.shaders import read_shader

PROBE = """#version 330 core
#include "packing.glsl"
uniform sampler2D u_nq;  // n.xyz, the quantile q
uniform sampler2D u_v;   // v.xyz
layout(location = 0) out vec4 f_out;  // (phi, its bin's |n_p|, the bins' sum, bin 3)
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec4 nq = texelFetch(u_nq, px, 0);
    vec3 v = texelFetch(u_v, px, 0).xyz;
    float w[SLICE_BINS];
    float w_sum;
    slice_bins(nq.xyz, v, w, w_sum);
    float bin_w;
    float phi = slice_angle(w, w_sum, nq.w, bin_w);
    f_out = vec4(phi, bin_w, w_sum, w[3]);
}
"""


def test_the_glsl_slices_match_the_numpy_twin(pipeline) -> None:
    rng = np.random.default_rng(3)
    count = 512
    v = rng.normal(size=(count, 3)) * [0.4, 0.4, 0.0] + [0.0, 0.0, 1.0]  # towards the eye, up to ~45 degrees off
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[np.sum(n * v, axis=1) < 0] *= -1  # facing the eye, as a visible surface's
    n[:8] = v[:8]  # seen face-on: every bin alike
    q = rng.uniform(0.0, 1.0, count)
    q[8:12] = (0.0, 0.25, 0.5, 0.999)
    ctx = pipeline.ctx
    with ctx:
        prog = ctx.program(vertex_shader=read_shader("fullscreen.vert"), fragment_shader=PROBE)
        quad = ctx.vertex_array(prog, [(pipeline._quad, "2f", "in_ndc")])
        nq = ctx.texture((count, 1), 4, np.hstack([n, q[:, None]]).astype("f4").tobytes(), dtype="f4")
        vt = ctx.texture((count, 1), 4, np.hstack([v, np.zeros((count, 1))]).astype("f4").tobytes(), dtype="f4")
        out = ctx.texture((count, 1), 4, dtype="f4")
        fbo = ctx.framebuffer([out])
        try:
            for t in (nq, vt):
                t.filter = (0x2600, 0x2600)  # NEAREST (read with texelFetch anyway)
            fbo.use()
            ctx.viewport = (0, 0, count, 1)
            nq.use(0)
            vt.use(1)
            prog["u_nq"] = 0
            prog["u_v"] = 1
            quad.render(mode=0x0005)  # TRIANGLE_STRIP
            got = np.frombuffer(out.read(), dtype="f4").reshape(count, 4).astype(np.float64)
        finally:
            for obj in (fbo, out, vt, nq, quad, prog):
                obj.release()
    for i in range(count):
        w = slice_bins(n[i], v[i])
        phi, bin_w = slice_angle(w, np.array([q[i]]))
        assert abs(got[i, 2] - w.sum()) < 1e-4 * SLICE_BINS, i
        assert abs(got[i, 3] - w[3]) < 1e-4 and abs(got[i, 1] - bin_w[0]) < 1e-4, i
        assert abs(got[i, 0] - phi[0]) < 1e-4, (i, got[i, 0], phi[0])
    assert np.allclose(got[:8, 0], q[:8] * np.pi, atol=1e-4)  # face-on: the angle is the quantile's
    assert abs(got[8, 0]) < 1e-6 and abs(got[11, 0] - 0.999 * np.pi) < 0.05
