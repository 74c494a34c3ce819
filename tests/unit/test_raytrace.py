"""The ray-traced AO reference against analytic values, before anything is measured against it.

AO(p) = 1/pi ∫_hemisphere V_R(p, w) max(0, n·w) dw. Two facts carry every derivation below:

* Malley / projected solid angle: the measure cos(theta) dw / pi on the hemisphere, pushed down onto the
  unit disk by (w_x, w_y), is the uniform measure dA / pi. So AO = (area of the disk's visible set) / pi.
* For walls standing on the floor, occlusion only depends on the horizontal part of w: a ray leaving
  p = (d_x, d_y, 0) hits the plane x = 0 after distance d_x / (-w_x) (when w_x < 0), at height
  d_x w_z / (-w_x) >= 0, i.e. on the (infinitely tall) wall. So V_R = 0 iff -w_x > d_x / R (or likewise
  for y). In spherical angles, w_x = sin(theta) cos(phi): visibility is monotone in theta, visible iff
  sin(theta) < s(phi) = min over walls of a / (-cos phi) (a = d/R, only walls the ray heads towards), and
  ∫_0^{theta0} cos sin dtheta = sin²(theta0) / 2, so AO = 1/(2pi) ∫_0^{2pi} min(1, s(phi))² dphi: a 1-D
  integral of the exact visibility, done with scipy (``_walls_ao_numeric``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from embreex import mesh_construction, rtcore_scene
from scipy import integrate
from scipy.spatial.transform import Rotation

import service.render.raytrace as rt
from service.render import ray_pattern
from service.render.raytrace import Tracer, camera_facing, reference_ao

# ---------------------------------------------------------------------------------------------------------
# geometry and analytic helpers


def _quad(corner, e1, e2) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles spanning corner + [0,1]e1 + [0,1]e2, wound so the normal is e1 x e2."""
    c, e1, e2 = (np.asarray(a, dtype=np.float64) for a in (corner, e1, e2))
    v = np.array([c, c + e1, c + e1 + e2, c + e2])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _merge(*parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def _floor_wall(size: float) -> tuple[np.ndarray, np.ndarray]:
    """Floor z=0 (x in [0, L], y in [-L, L]) and a wall x=0 (y in [-L, L], z in [0, L]), normals inwards."""
    floor = _quad([0, -size, 0], [size, 0, 0], [0, 2 * size, 0])
    wall = _quad([0, -size, 0], [0, 2 * size, 0], [0, 0, size])
    return _merge(floor, wall)


def _corner(size: float) -> tuple[np.ndarray, np.ndarray]:
    """Floor z=0 and walls x=0, y=0 over the quadrant x, y in [0, L], height L."""
    floor = _quad([0, 0, 0], [size, 0, 0], [0, size, 0])
    wall_x = _quad([0, 0, 0], [0, size, 0], [0, 0, size])
    wall_y = _quad([0, 0, 0], [0, 0, size], [size, 0, 0])
    return _merge(floor, wall_x, wall_y)


def _wall_ao_exact(a: float) -> float:
    """Floor + one infinite wall, a = d/R. The occluded set on the disk is the segment x < -a, of area
    acos(a) - a sqrt(1 - a²); AO = 1 - that / pi (1 for a >= 1, -> 1/2 as a -> 0)."""
    if a >= 1.0:
        return 1.0
    return 1.0 - (math.acos(a) - a * math.sqrt(1.0 - a * a)) / math.pi


def _walls_ao_numeric(a_x: float, a_y: float = math.inf) -> float:
    """AO = 1/(2pi) ∫ min(1, s(phi))² dphi for walls x=0 at a_x = d_x/R and y=0 at a_y = d_y/R (see the
    module docstring); a_y = inf means no second wall."""

    def integrand(phi: float) -> float:
        s = 1.0
        c, si = math.cos(phi), math.sin(phi)
        if c < 0:
            s = min(s, a_x / -c)
        if si < 0:
            s = min(s, a_y / -si)
        return s * s

    val, _ = integrate.quad(integrand, 0.0, 2 * math.pi, points=[math.pi / 2, math.pi, 1.5 * math.pi], limit=200)
    return val / (2 * math.pi)


def _floor_points(d_x: float, d_y: float | None, count: int, spread: float) -> tuple[np.ndarray, np.ndarray]:
    """``count`` floor points at distance d_x from the wall x=0 (and d_y from y=0 if given, else spread in y),
    normal +z. Different indices get different per-point patterns."""
    rng = np.random.default_rng(7)
    p = np.zeros((count, 3))
    p[:, 0] = d_x
    p[:, 1] = d_y if d_y is not None else rng.uniform(-spread, spread, count)
    return p, np.tile([0.0, 0.0, 1.0], (count, 1))


def _check_mean(ao: np.ndarray, exact: float, rays: int) -> None:
    """Mean over points within 4 standard errors (CP-shifted estimates are unbiased) plus float slack, and
    no single point further off than 2 plain-MC standard deviations: stratified points stay within ~1
    (measured), a plain-MC-like estimator would exceed 2 on a few of hundreds of points."""
    se = ao.std(ddof=1) / math.sqrt(len(ao))
    assert abs(ao.mean() - exact) <= 4 * se + 2e-4, (ao.mean(), exact, se)
    sigma_mc = math.sqrt(max(exact * (1 - exact), 1e-4) / rays)
    assert np.abs(ao - exact).max() <= 2 * sigma_mc + 1.0 / rays, (np.abs(ao - exact).max(), sigma_mc)


# ---------------------------------------------------------------------------------------------------------
# embreex conventions the module relies on


def test_embreex_conventions() -> None:
    scene = rtcore_scene.EmbreeScene()
    v, f = _quad([-1, -1, 0], [2, 0, 0], [0, 2, 0])
    mesh_construction.TriangleMesh(scene, v.astype(np.float32), f.astype(np.int32))
    o = np.array([[0.5, -0.5, 1], [0.5, -0.5, 1], [0.5, -0.5, 1]], np.float32)
    d = np.array([[0, 0, -2], [0, 0, -2], [0, 0, 1]], np.float32)
    occ = scene.run(o, d, query="OCCLUDED", dists=np.array([0.6, 0.4, 10], np.float32))
    # 0 = hit, -1 = miss; dists are parametric (|d| = 2: the plane is at t = 0.5).
    assert occ.tolist() == [0, -1, -1]
    out = scene.run(o, d, output=True)
    assert out["primID"].tolist()[2] == -1 and out["tfar"][0] == pytest.approx(0.5)
    with pytest.raises(ValueError):
        scene.run(o.astype(np.float64), d.astype(np.float64), query="OCCLUDED")


# ---------------------------------------------------------------------------------------------------------
# 1. flat plane: nothing to occlude, AO == 1 exactly


@pytest.mark.parametrize("radius", [1e-3, 1.0, 1e4])
@pytest.mark.parametrize("rays", [1, 7, 64])
def test_plane_is_open(radius: float, rays: int) -> None:
    rot = Rotation.from_euler("xyz", [0.3, -0.5, 1.1]).as_matrix()  # tilted: hits are not on float grids
    v, f = _quad([-50, -50, 0], [100, 0, 0], [0, 100, 0])
    v = v @ rot.T + [3.0, -2.0, 1.0]
    tracer = Tracer(v, f)
    up = rot[:, 2]
    rng = np.random.default_rng(1)
    target = (rng.uniform(-30, 30, (500, 3)) * [1, 1, 0]) @ rot.T + [3.0, -2.0, 1.0]
    for eye in (target[0] + 40 * up, target[0] - 40 * up):  # seen from above and from below
        out = reference_ao(tracer, np.tile(eye, (500, 1)), target - eye, radius, rays)
        assert out["hit"].all()
        assert np.all(out["ao"] == 1.0)
        # camera-facing geometric normal
        assert np.allclose(out["normal"], np.sign((eye - target[0]) @ up) * up, atol=1e-6)


# ---------------------------------------------------------------------------------------------------------
# 2. floor + one wall


@pytest.mark.parametrize("a", [0.15, 0.5, 0.85])
def test_wall_finite_radius(a: float) -> None:
    assert _walls_ao_numeric(a) == pytest.approx(_wall_ao_exact(a), abs=1e-9)  # the two derivations agree
    d, rays = 1.0, 64
    radius = d / a
    tracer = Tracer(*_floor_wall(10 * radius))
    p, n = _floor_points(d, None, 600, radius)
    _check_mean(tracer.ambient_occlusion(p, n, radius, rays), _wall_ao_exact(a), rays)


def test_wall_tends_to_half() -> None:
    d, rays = 1.0, 128
    errs = []
    for ratio in (3.0, 30.0, 1000.0):
        radius = d * ratio
        tracer = Tracer(*_floor_wall(4 * radius))
        p, n = _floor_points(d, None, 300, 5.0)
        ao = tracer.ambient_occlusion(p, n, radius, rays)
        _check_mean(ao, _wall_ao_exact(1 / ratio), rays)
        errs.append(abs(ao.mean() - 0.5))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 2e-3


# ---------------------------------------------------------------------------------------------------------
# 3. inside corner of three planes


def test_corner_limit_quarter() -> None:
    # R -> inf: every w with w_x < 0 or w_y < 0 hits a wall, the visible set is the quadrant w_x, w_y > 0 of
    # the hemisphere; the cosine measure is invariant under 90° turns about z, so it holds 1/4 of it.
    assert _walls_ao_numeric(1e-9, 1e-9) == pytest.approx(0.25, abs=1e-6)
    d, rays = 1.0, 256
    radius = 2000.0
    tracer = Tracer(*_corner(4 * radius))
    p, n = _floor_points(d, d, 200, 0)
    ao = tracer.ambient_occlusion(p, n, radius, rays)
    _check_mean(ao, _walls_ao_numeric(d / radius, d / radius), rays)
    assert abs(ao.mean() - 0.25) < 2e-3


@pytest.mark.parametrize("a", [0.3, 0.8])
def test_corner_finite_radius(a: float) -> None:
    d, rays = 1.0, 64
    radius = d / a
    exact = _walls_ao_numeric(a, a)
    # cross-check the integral with the disk picture: visible = disk ∩ {x > -a, y > -a}
    disk, _ = integrate.quad(lambda x: math.sqrt(1 - x * x) - max(-a, -math.sqrt(1 - x * x)), -a, 1)
    assert exact == pytest.approx(disk / math.pi, abs=1e-8)
    tracer = Tracer(*_corner(10 * radius))
    # the same (d, d) corner point, many times: each index draws its own randomisation
    p, n = _floor_points(d, d, 500, 0)
    _check_mean(tracer.ambient_occlusion(p, n, radius, rays), exact, rays)


def test_reference_ao_through_camera_rays() -> None:
    # the whole pipeline (primary hit, camera-facing normal, barycentric position, AO) at the corner point
    a, d, rays = 0.5, 1.0, 64
    tracer = Tracer(*_corner(20.0))
    target = np.array([d, d, 0.0])
    eye = np.array([4.0, 3.0, 6.0])
    count = 400
    out = reference_ao(tracer, np.tile(eye, (count, 1)), np.tile(target - eye, (count, 1)), d / a, rays)
    assert out["hit"].all()
    assert np.allclose(out["position"], target, atol=1e-5)
    assert np.allclose(out["normal"], [0, 0, 1])
    assert np.allclose(out["t"], np.linalg.norm(target - eye), rtol=1e-6)
    _check_mean(out["ao"], _walls_ao_numeric(a, a), rays)
    # a pixel's pattern is keyed on its pixel index: turning other pixels into misses does not change it
    dirs = np.tile(target - eye, (count, 1))
    dirs[::2] = eye - target  # away from the scene: misses
    out2 = reference_ao(tracer, np.tile(eye, (count, 1)), dirs, d / a, rays)
    assert not out2["hit"][::2].any() and np.all(out2["ao"][::2] == 1.0)
    assert np.array_equal(out2["ao"][1::2], out["ao"][1::2])


@pytest.mark.parametrize(
    ("floor_under_wall", "eye", "y"),
    [(False, (1, 0.5, 1), 0.5), (False, (2, 0.5, 0.25), 0.0), (True, (0.25, 0.5, 2), 0.25), (True, (1, 0.5, 1), -0.5)],
)
def test_pixel_centre_exactly_on_a_concave_edge(floor_under_wall: bool, eye, y: float) -> None:
    """A primary ray that hits exactly where two surfaces meet (a pixel centre on a concave edge: the
    one-pixel black diagonals of the symmetric cornell-box view) gets the edge's AO as the limit from either
    face, not 0. Floor z=0 and wall x=0 meet along the y axis, either edge to edge (the hit is on a
    triangle's edge) or with the floor running on under the wall (a T-junction: the hit is inside a floor
    triangle, on the wall's plane)."""
    radius, rays, count = 0.5, 64, 200
    floor = _quad([-2.0 if floor_under_wall else 0.0, -2, 0], [4.0 if floor_under_wall else 2.0, 0, 0], [0, 4, 0])
    wall = _quad([0, -2, 0], [0, 4, 0], [0, 0, 2])
    tracer = Tracer(*_merge(floor, wall))
    eye = np.asarray(eye, dtype=np.float64)
    target = np.array([0.0, y, 0.0])
    out = reference_ao(tracer, np.tile(eye, (count, 1)), np.tile(target - eye, (count, 1)), radius, rays)
    assert out["hit"].all()
    # on the edge (these rays were picked for that): exactly on an Intel Xeon, within a float32 step of it on
    # an AMD EPYC (Embree's hit arithmetic differs by CPU)
    assert np.all(np.abs(out["position"][:, [0, 2]]) <= 2e-7)
    # The cause: offset along its own normal only, the origin stays on the other surface's plane, and rays
    # leaving that plane hit it at t ~ 0 as well as rays entering it: occluded in every direction.
    # (Shown where the hit is exactly on the edge; a float32 step off it, the origin is off that plane.)
    lifted = out["position"].astype(np.float64)
    if np.all(out["position"][:, [0, 2]] == 0.0):
        assert tracer.ambient_occlusion(lifted, out["normal"], radius, rays).max() == 0.0
    # Floor and wall at right angles: from either face the limit at the edge is the one-wall value at d = 0.
    _check_mean(out["ao"], _wall_ao_exact(0.0), rays)


# ---------------------------------------------------------------------------------------------------------
# 4. determinism, shapes, scale invariance, back-facing normals, empty input


def _clutter() -> tuple[np.ndarray, np.ndarray]:
    parts = [trimesh.creation.icosphere(subdivisions=3)]
    floor = trimesh.creation.box(extents=[6, 6, 0.2])
    floor.apply_translation([0, 0, -1.1])
    parts.append(floor)
    for i in range(5):
        b = trimesh.creation.box(extents=[0.5, 0.5, 1.5])
        b.apply_translation([1.5 * math.cos(i), 1.5 * math.sin(i), -0.25])
        parts.append(b)
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _clutter_points(count: int) -> tuple[Tracer, np.ndarray, np.ndarray, trimesh.Trimesh]:
    v, f = _clutter()
    mesh = trimesh.Trimesh(v, f, process=False)
    p, fi = trimesh.sample.sample_surface(mesh, count, seed=3)
    return Tracer(v, f), p, mesh.face_normals[fi], mesh


def test_deterministic_and_independent_of_chunking(monkeypatch: pytest.MonkeyPatch) -> None:
    tracer, p, n, _ = _clutter_points(3000)
    a = tracer.ambient_occlusion(p, n, 0.7, 32, seed=5)
    b = tracer.ambient_occlusion(p, n, 0.7, 32, seed=5)
    assert a.tobytes() == b.tobytes()
    assert 0.3 < a.mean() < 0.99  # the scene does occlude
    assert not np.array_equal(a, tracer.ambient_occlusion(p, n, 0.7, 32, seed=6))
    # point i's pattern is keyed on (seed, i): a prefix of the input gives the same values
    assert np.array_equal(tracer.ambient_occlusion(p[:100], n[:100], 0.7, 32, seed=5), a[:100])
    # explicit ids: the pattern follows the id, not the position in the batch
    ids = np.arange(3000)[::-1]
    assert np.array_equal(tracer.ambient_occlusion(p[::-1], n[::-1], 0.7, 32, seed=5, point_ids=ids), a[::-1])
    monkeypatch.setattr(rt, "CHUNK_RAYS", 1000)
    monkeypatch.setattr(rt, "_workers", lambda: 1)
    assert tracer.ambient_occlusion(p, n, 0.7, 32, seed=5).tobytes() == a.tobytes()


@pytest.mark.parametrize("rays", [4, 8, 12, 16, 32, 64])
def test_parts_trace_the_whole_pattern_ray_for_ray(monkeypatch: pytest.MonkeyPatch, rays: int) -> None:
    """ambient_occlusion's parts (the phased trace's, cpu_methods.phased_ao) are of one pattern: the open rays
    of any split add up to one trace's, on the fused native loop and on embreex's buffers; the leading parts
    of the progressive order spread over the disk (the pattern's own order crowds its first part at the
    centre: the first quarter's closest pair is 1.2-2.3x nearer, measured for 8-64 rays)."""
    tracer, p, n, _ = _clutter_points(1500)
    order = ray_pattern.progressive_order(rays)
    assert sorted(order.tolist()) == list(range(rays)) and order[0] == 0
    u, cos_phi, sin_phi = ray_pattern.hammersley_disk(rays)
    xy = np.sqrt(u.astype(np.float64))[:, None] * np.stack([cos_phi, sin_phi], axis=1)

    def closest(k: np.ndarray) -> float:
        d = np.linalg.norm(xy[k][:, None] - xy[k][None], axis=2)
        return float(d[~np.eye(len(k), dtype=bool)].min())

    for k in sorted({max(2, rays // 4), rays // 2}):
        assert closest(order[:k]) > 1.2 * closest(np.arange(k)) or rays == 4, k
    one = tracer.ambient_occlusion(p, n, 0.7, rays, seed=3)
    assert 0.3 < one.mean() < 0.99
    plain = Tracer(tracer.vertices, tracer.faces)
    monkeypatch.setattr(plain, "_scene", rtcore_scene.EmbreeScene())  # embreex, not the fused loop
    mesh_construction.TriangleMesh(plain._scene, tracer.vertices, tracer.faces)
    for t in (tracer, plain):
        for cuts in ((rays // 4,), (1, rays // 2), (rays - 1,)):
            bounds = (0, *cuts, rays)
            opened = sum(
                np.rint(t.ambient_occlusion(p, n, 0.7, rays, seed=3, part=(a, b)) * (b - a))
                for a, b in itertools.pairwise(bounds)
            )
            assert np.array_equal(opened, np.rint(one * rays)), (t, cuts)
    for bad in ((0, 0), (2, 1), (-1, 2), (0, rays + 1)):
        with pytest.raises(ValueError, match="part"):
            tracer.ambient_occlusion(p, n, 0.7, rays, part=bad)
    with pytest.raises(ValueError, match="part"):
        tracer.ambient_occlusion(p, n, 0.7, rays, part=(0, 1), bent=True)


@pytest.mark.parametrize("rays", [1, 2, 3, 5, 16, 17, 100])
def test_shapes_and_quantisation(rays: int) -> None:
    tracer, p, n, _ = _clutter_points(257)
    ao = tracer.ambient_occlusion(p, n, 0.5, rays)
    assert ao.shape == (257,) and ao.dtype == np.float32
    assert np.all((ao >= 0) & (ao <= 1))
    k = ao * rays
    assert np.allclose(k, np.round(k), atol=1e-4)


def test_scale_invariance() -> None:
    v, f = _clutter()
    mesh = trimesh.Trimesh(v, f, process=False)
    p, fi = trimesh.sample.sample_surface(mesh, 2000, seed=4)
    n = mesh.face_normals[fi]
    base = Tracer(v, f).ambient_occlusion(p, n, 0.6, 64)
    for s in (1e-3, 1e3):
        scaled = Tracer(v * s, f).ambient_occlusion(p * s, n, 0.6 * s, 64)
        # identical directions; only rays grazing an edge or ending right at R may flip
        diff = np.abs(scaled - base)
        assert diff.mean() < 1e-4 and diff.max() <= 2 / 64 + 1e-6  # measured: bit-identical


def test_normals_pointing_away() -> None:
    tracer = Tracer(*_corner(50.0))
    p, n = _floor_points(1.0, 1.0, 50, 0)
    assert np.all(tracer.ambient_occlusion(p, -n, 10.0, 64) == 1.0)  # below the floor: nothing there
    # on the back of wall x=0, facing -x: open
    q = np.array([[0.0, 2.0, 2.0]] * 50)
    assert np.all(tracer.ambient_occlusion(q, np.tile([-1.0, 0, 0], (50, 1)), 10.0, 64) == 1.0)
    # same point facing +x sees the floor and the other wall
    assert tracer.ambient_occlusion(q, np.tile([1.0, 0, 0], (50, 1)), 10.0, 64).mean() < 0.9


def test_empty_inputs() -> None:
    tracer, *_ = _clutter_points(1)
    z = np.zeros((0, 3))
    ao = tracer.ambient_occlusion(z, z, 1.0, 16)
    assert ao.shape == (0,) and ao.dtype == np.float32
    t, tri, nrm = tracer.first_hit(z, z)
    assert t.shape == (0,) and tri.shape == (0,) and nrm.shape == (0, 3)
    out = reference_ao(tracer, z, z, 1.0, 16)
    assert out["ao"].shape == (0,) and out["position"].shape == (0, 3) and out["hit"].dtype == bool
    # an empty mesh: everything misses and is open
    empty = Tracer(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    o = np.array([[0.0, 0, 1]])
    assert empty.first_hit(o, -o)[1].tolist() == [-1]
    assert empty.ambient_occlusion(o, o, 1.0, 8).tolist() == [1.0]


def test_bad_inputs() -> None:
    tracer, p, n, _ = _clutter_points(4)
    with pytest.raises(ValueError):
        tracer.ambient_occlusion(p, n * 0, 1.0, 8)
    with pytest.raises(ValueError):
        tracer.ambient_occlusion(p, n, 0.0, 8)
    with pytest.raises(ValueError):
        tracer.ambient_occlusion(p, n, 1.0, 0)


# ---------------------------------------------------------------------------------------------------------
# 5. first_hit against trimesh's intersector and a brute-force Möller-Trumbore


def _brute_force_first_hit(mesh: trimesh.Trimesh, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest hit of every ray against every triangle (float64 Möller-Trumbore): independent of Embree."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    tri = mesh.triangles  # (F, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(d[:, None], e2[None])  # (N, F, 3)
    det = np.einsum("nfk,fk->nf", pv, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o[:, None] - tri[None, :, 0]
        u = np.einsum("nfk,nfk->nf", tv, pv) * inv
        qv = np.cross(tv, e1[None])
        v = np.einsum("nk,nfk->nf", d, qv) * inv
        t = np.einsum("fk,nfk->nf", e2, qv) * inv
    ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf)
    best = np.argmin(t, axis=1)
    t_best = t[np.arange(len(o)), best]
    return t_best, np.where(np.isfinite(t_best), best, -1)


def test_first_hit_matches_reference_intersectors() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    mesh.apply_translation([0.5, -0.3, 0.2])
    tracer = Tracer(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(2)
    count = 1000
    o = rng.normal(size=(count, 3))
    o = 6 * o / np.linalg.norm(o, axis=1, keepdims=True)
    target = mesh.centroid + rng.uniform(-3, 3, (count, 3))  # some rays miss
    d = (target - o) * rng.uniform(0.1, 10, (count, 1))  # arbitrary lengths: t must be a distance
    t, tri, nrm = tracer.first_hit(o, d)
    assert t.dtype == np.float32 and tri.dtype == np.int64 and nrm.dtype == np.float32
    hit = tri >= 0
    assert 0.2 < hit.mean() < 0.9

    # trimesh's intersector (trimesh.ray, Embree-backed here) ...
    loc, ray_idx, tri_ref = mesh.ray.intersects_location(o, d, multiple_hits=False)
    ref_tri = np.full(count, -1)
    ref_tri[ray_idx] = tri_ref
    ref_t = np.full(count, np.inf)
    ref_t[ray_idx] = np.linalg.norm(loc - o[ray_idx], axis=1)
    # ... and plain float64 arithmetic
    bf_t, bf_tri = _brute_force_first_hit(mesh, o, d)
    for other_t, other_tri in ((ref_t, ref_tri), (bf_t, bf_tri)):
        assert np.array_equal(hit, other_tri >= 0)
        assert np.mean(tri[hit] == other_tri[hit]) > 0.995  # ties only on shared edges
        assert np.allclose(t[hit], other_t[hit], rtol=1e-5, atol=1e-5)
    assert np.all(np.isinf(t[~hit])) and np.all(nrm[~hit] == 0)
    assert np.allclose(nrm[hit], mesh.face_normals[tri[hit]], atol=1e-5)  # unflipped winding normal
    # outside looking in: the outward normal faces the ray, camera_facing keeps it; flipped input is fixed
    assert np.all(np.einsum("ij,ij->i", nrm[hit], d[hit]) < 0)
    assert np.allclose(camera_facing(nrm[hit], d[hit]), nrm[hit])
    assert np.allclose(camera_facing(-nrm[hit], d[hit]), nrm[hit])
    # reference_ao's hit position lies on the ray at distance t
    out = reference_ao(tracer, o, d, 0.5, 4)
    unit = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert np.allclose(out["position"][hit], (o + t[:, None] * unit)[hit], atol=1e-4)
    assert np.all(out["ao"][~hit] == 1.0) and np.all(out["ao"][hit] == 1.0)  # convex: open everywhere


# ---------------------------------------------------------------------------------------------------------
# 6. convergence: stratified vs plain Monte Carlo


def _plain_mc(tracer: Tracer, p: np.ndarray, n: np.ndarray, radius: float, rays: int) -> np.ndarray:
    """Independent cosine-weighted samples (Malley with i.i.d. uniforms), through first_hit."""
    rng = np.random.default_rng(11)
    u = rng.random((len(p), rays))
    phi = 2 * math.pi * rng.random((len(p), rays))
    t_axis, b_axis, n_axis = ray_pattern.frames(n / np.linalg.norm(n, axis=1, keepdims=True), np.zeros(len(p)))
    r = np.sqrt(u)
    local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u)], axis=-1)
    dirs = local[..., 0:1] * t_axis[:, None] + local[..., 1:2] * b_axis[:, None] + local[..., 2:3] * n_axis[:, None]
    origins = np.repeat(p + tracer.epsilon * n_axis, rays, axis=0)
    t, _, _ = tracer.first_hit(origins, dirs.reshape(-1, 3))
    return (t >= radius).reshape(len(p), rays).mean(axis=1)


def test_convergence_beats_plain_monte_carlo() -> None:
    tracer, p, n, _ = _clutter_points(1500)
    radius = 0.8
    truth = tracer.ambient_occlusion(p, n, radius, 1024, seed=99)
    sigma = math.sqrt(np.mean(truth * (1 - truth)) / 16)  # plain MC RMSE at 16 rays
    strat = tracer.ambient_occlusion(p, n, radius, 16)
    plain = _plain_mc(tracer, p, n, radius, 16)
    rmse_strat = float(np.sqrt(np.mean((strat - truth) ** 2)))
    rmse_strat64 = float(np.sqrt(np.mean((tracer.ambient_occlusion(p, n, radius, 64) - truth) ** 2)))
    rmse_plain = float(np.sqrt(np.mean((plain - truth) ** 2)))
    assert 0.85 * sigma < rmse_plain < 1.15 * sigma  # the plain estimator behaves as theory says
    assert rmse_strat <= rmse_plain
    assert rmse_strat < 0.9 * sigma
    # 4x the rays: plain MC halves the error; stratified does better (measured ~n^-0.75: /2.85)
    assert rmse_strat64 < rmse_strat / 2.3
    # unbiased: no systematic offset from the (independent) 1024-ray estimate
    assert abs(np.mean(strat - truth)) < 3 * rmse_strat / math.sqrt(len(p)) + 1e-3


def _closest_in_windows(shift: np.ndarray, angle: np.ndarray, width: int, k: int = 4) -> np.ndarray:
    """The closest pair's distance on the unit torus of (shift, rotation in turns) in each k x k window."""
    s = shift.reshape(-1, width).astype(np.float64)
    t = angle.reshape(-1, width).astype(np.float64) / (2 * np.pi)
    out = []
    for y in range(s.shape[0] - k + 1):
        for x in range(width - k + 1):
            a, b = s[y : y + k, x : x + k].ravel(), t[y : y + k, x : x + k].ravel()
            da, db = np.abs(a[:, None] - a[None]), np.abs(b[:, None] - b[None])
            d = np.hypot(np.minimum(da, 1 - da), np.minimum(db, 1 - db))
            out.append(d[~np.eye(k * k, dtype=bool)].min())
    return np.array(out)


def test_the_screen_pattern_spreads_neighbours_and_stays_unbiased() -> None:
    """ray_pattern.screen_randoms (rtao's pixels): every 4x4 window holds 16 (shift, rotation) pairs a fifth
    apart on the unit torus (the lattice's spacing), where the hash's white noise brings the closest pair of a
    window within 0.04 in the median (at most 0.13-0.16 in any window, measured); over seeds a pixel's pair is
    uniform, and the AO of points traced with it as unbiased as the hash's."""
    width = 40
    ids = np.arange(width * 30)
    for seed in (0, 1, 77):
        screen = _closest_in_windows(*ray_pattern.screen_randoms(seed, ids, width), width)
        white = _closest_in_windows(*ray_pattern.point_randoms(seed, ids), width)
        assert screen.min() > 0.199 and np.median(white) < 0.06, (seed, screen.min(), np.median(white))
    pairs = np.array([[v[0] for v in ray_pattern.screen_randoms(s, np.array([12345]), 640)] for s in range(4000)])
    for column, top in ((pairs[:, 0], 1.0), (pairs[:, 1], 2 * np.pi)):
        counts = np.histogram(column, 10, (0, top))[0]
        assert np.all(np.abs(counts - 400) < 80), counts  # 4 sigma of a binomial (400, 0.9)
    tracer, p, n, _ = _clutter_points(1200)
    truth = tracer.ambient_occlusion(p, n, 0.8, 1024, seed=99)
    ids = np.arange(len(p))
    mean = np.mean([tracer.ambient_occlusion(p, n, 0.8, 8, seed=s, point_ids=ids, grid_width=40) for s in range(24)], 0)
    sigma = math.sqrt(np.mean(truth * (1 - truth)) / 8 / 24 / len(p))  # plain MC's, an upper bound
    assert abs(float(np.mean(mean - truth))) < 4 * sigma + 1e-3
    with pytest.raises(ValueError, match="grid_width"):
        tracer.ambient_occlusion(p, n, 0.8, 8, point_ids=ids, grid_width=0)
