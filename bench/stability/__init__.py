"""Stability where methods fail: the hard cases of bench/stability/scenes.py, every method measured against
the ray-traced reference, and the mitigations with what each costs and gains. Writes docs/stability.md
and the picture strips under docs/stability/.

    python -m bench.stability            # the full run: under 2 minutes on 2 cores, cold reference cache
    python -m bench.stability --quick    # smaller images and references: a smoke run, writes into /tmp

Scores are over the pixels bench/harness::eval_mask keeps (GL and the primary ray agree on the depth,
one pixel off silhouettes): RMSE and bias (mean signed error, > 0 = too open) per case, shot and method at
the method's default preset with the blur on. The numbers in the doc are the numbers this command prints.
tests/gl/test_stability.py renders the same cases smaller and holds the implementation to bounds.

One module per case (creases, with the joints case beside it, thin, discontinuity, grazing, screen_edge,
depth, scale, normals, bad_geometry, cameras, temporal), the Runner that renders and scores shots (runner),
the report's pieces (sections, pictures) and the run itself (report). The names below are what
tests/gl/test_stability.py holds to bounds.
"""

from bench.stability.grazing import grazing_regions
from bench.stability.normals import _angles
from bench.stability.runner import (
    EDGE_STRIP,
    GL_METHODS,
    METHOD_ORDER,
    NEAR_FOR_DEPTH,
    Runner,
    decoded_outputs_finite,
    flicker,
    score,
)
from bench.stability.sections import run_methods

__all__ = [
    "EDGE_STRIP",
    "GL_METHODS",
    "METHOD_ORDER",
    "NEAR_FOR_DEPTH",
    "Runner",
    "_angles",
    "decoded_outputs_finite",
    "flicker",
    "grazing_regions",
    "run_methods",
    "score",
]
