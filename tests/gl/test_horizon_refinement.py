"""The horizon methods' refinement (shaders/ao_hbao.frag, ao_gtao.frag: REFINE): where a surface above the
tangent plane first leaves the radius between two steps, the interval is bisected after the march. It is
what corrects the horizon where an occluder recedes in depth (a concave crease seen at an angle): measured
at 128x128 against a 256-ray reference, compiled without it (REFINE 0) and as shipped."""

from __future__ import annotations

import dataclasses

import pytest

from bench import reference_cache
from bench.harness import ao_of, eval_mask, job_for, metrics
from bench.scenes import bench_views
from service.render import methods

SIZE = 128
# (method, view): measured RMSE without / with the refinement, and the bias (> 0: too open)
#   gtao crease 0.0281 / 0.0222 (+0.0095 / +0.0059), cornell 0.1124 / 0.1011 (+0.0612 / +0.0487); since its
#   guess of the solid behind an occluder beyond R (shaders/ao_gtao.frag), which finds some of what the
#   refinement found: crease 0.0172 / 0.0156 (+0.0042 / +0.0022), cornell 0.0907 / 0.0895 (+0.0309 / +0.0269)
#   hbao crease 0.0369 / 0.0357 (+0.0135 / +0.0130), cornell 0.1210 / 0.1166 (+0.0734 / +0.0698)
# The bound on the RMSE ratio sits half-way between the measured one and 1; the bias must fall by half of
# what it fell.
CASES = {
    ("gtao", "crease/front"): (0.95, 0.001),
    ("gtao", "cornell/front"): (0.994, 0.002),
    ("hbao", "crease/front"): (0.985, 0.0002),
    ("hbao", "cornell/front"): (0.985, 0.0018),
}


def _scored(pipeline, method: str, view: str) -> dict[str, float]:
    (bv,) = bench_views(names=[view])
    job = job_for(bv, SIZE, method)
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, 256)
    res = pipeline.render(job)
    return metrics(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))


@pytest.mark.parametrize(("method", "view"), sorted(CASES), ids=[f"{m}-{v}" for m, v in sorted(CASES)])
def test_the_refinement_brings_the_horizon_closer_to_the_truth(pipeline, monkeypatch, method: str, view: str) -> None:
    shipped = _scored(pipeline, method, view)
    monkeypatch.setitem(methods.METHODS, method, dataclasses.replace(methods.METHODS[method], defines=(("REFINE", 0),)))
    plain = _scored(pipeline, method, view)
    ratio, bias_gain = CASES[(method, view)]
    assert shipped["rmse"] < ratio * plain["rmse"], (shipped, plain)
    assert shipped["bias"] < plain["bias"] - bias_gain, (shipped, plain)
