"""Levels of detail: no more triangles rasterised than a view has pixels for them.

A software rasteriser pays for every triangle (setup, binning) whether it covers a pixel or a hundredth of
one: the 69k-triangle bunny's G-buffer costs the same at 256² as at 512². When the triangles in view are
smaller than a pixel on average, the G-buffer of a quadric-decimated copy (fast-simplification, after
Garland & Heckbert) holds the same pixels: depth differs by the decimation error, a small fraction of a
triangle's size, and normals are rebuilt by the crease-angle rule, split at LEVEL_CREASE_DEG.

Levels halve the triangle count each (1/2, 1/4, ...), are each built from the full mesh on first need (a
view only pays for the level it uses: ~0.1 s for the 69k-triangle bunny) and kept with the mesh in the
worker. A view picks the coarsest
level whose triangles still cover about ``TARGET_PIXELS`` pixels each, estimated before drawing from the
projected area of the faces in the view (:func:`pixels_per_triangle`).

Where it must not be used (request ``"lod": "off"``): thin features one or two triangles wide (a wire, a
blade, the slats of a fence) collapse or thicken; silhouettes move by up to the decimation error, so
anything that compares edges pixel for pixel against the full mesh (masks, a reference image) should
rasterise the full mesh. The reference always does. rtao traces the full mesh, where a point rebuilt on a
decimated surface may lie inside the true one and read as occluded: over a level (from TRACED_MIN_LEVEL on)
it finds its points by primary rays against the full mesh, and the level gives its outputs and the guide
of its denoiser and upsample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from service.scene.camera import Camera

# Pixels a triangle should cover (the median face in view) at the level chosen. Measured (levels' normals
# at LEVEL_CREASE_DEG, 256², hemisphere and gtao against the truth, on 9 views of the bunny and the rocker
# arm, tight framings included): at 4 the worst level costs -0.20 dB (bunny side, gtao), at 5 -0.33 (coarser
# levels on the side and tight views), so 4.
TARGET_PIXELS = 4.0
# rtao (Method.raster_surface) draws a level only from this one on: over a level it finds its points by primary
# rays against the full mesh (cpu_methods.traced_points), which the raster a level saves must repay. The
# default (rtao high at half resolution), its frame with the level against the full mesh, interleaved
# (bench/limits.py, docs/performance.md): level 1, stanford-bunny/back 512², 1.05x; level 2, the rocker arm
# (20k triangles) at 256² 1.13x, the bunny front 0.97x; level 3, the bunny back 0.92x; a 1.1M-triangle bunny
# at levels 4 and 6: 0.57x at 512², 0.27x at 256². So 3: an eighth of the triangles or fewer. At half
# resolution 4, since the upsample kept to the pixel's tangent plane (upsample.py: PLANE_SIGMA 0.002): over a
# level the pixel's point is the level's and the half texels' the traced full mesh's, so the level's frame
# missed what the full mesh's gained there; the bunny back at level 3 cost -0.24 dB (36.99 -> 36.75; at the
# old sigma 0.02 36.77 -> 36.73) for 0.92x of the frame. The 1.1M-triangle bunny's levels 4 and 6 cost -0.11
# and -0.06.
TRACED_MIN_LEVEL = 3
TRACED_MIN_LEVEL_HALF = 4


def traced_min_level(ao_scale: float) -> int:
    """The least level a method that traces its own points draws, for AO at ``ao_scale`` of the frame."""
    return TRACED_MIN_LEVEL_HALF if ao_scale < 1 else TRACED_MIN_LEVEL


# A mesh this large is clustered on a grid (cluster_vertices) to PRECLUSTER_RATIO x a level's triangles before
# the quadric decimation: fast-simplification's cost is its input's, 2.6-3.0 s for the bunny subdivided
# twice (1.1M triangles, the weld included) to any level, paid by the first view that needs one; clustered
# first, 1.2-1.3 s (0.9-1.2 s since the clustering's dedup packs its triples in one key). The AO the level
# costs against the full mesh (bunny front, levels 6 and 4 at 256² and 512², hemisphere / gtao): direct
# -0.05 / -0.13 and -0.04 / -0.05 dB; clustered to 8x -0.11 / -0.17 and -0.06 / -0.06; to 4x -0.09 / -0.21
# and -0.08 / -0.08 (rtao -0.02 / -0.01). Lighter meshes (the 69k bunny) decimate directly, as before.
PRECLUSTER_FROM = 250_000
PRECLUSTER_RATIO = 8
PACKED_TRIPLES_BELOW = 2**21  # clusters whose index triples pack into an int64 key (n^3 < 2^63)
# Levels stop halving here: below a few thousand triangles a G-buffer's cost is its pixels.
MIN_TRIANGLES = 2000
# Meshes below this are never decimated (nothing to win).
MIN_MESH_TRIANGLES = 4 * MIN_TRIANGLES
# A level's normals follow its own facets (split at 10 degrees, not the upload's 30): the AO pass rebuilds
# positions from the level's depth, and a smooth normal across a coarse facet tilts the kernel into the
# facet's neighbours. AO against the full mesh (bench/limits.py's cases, 256², hemisphere / gtao dB) at 30
# degrees: bunny front -0.23 / -0.23, back -0.18 / -0.11, rocker arm -0.19 / +0.11; at 10: +0.04 / -0.05,
# -0.03 / +0.02, -0.02 / +0.16 (at 0: about the same). The normal output pays a little: mean angle to the
# full mesh's normals 2.4 -> 2.9 degrees on the bunny's front view at level 2.
LEVEL_CREASE_DEG = 10.0
# Faces the density estimate projects for a larger mesh: a fixed random sample, whose median stands for the
# mesh's (a level is a factor of two in density). Projecting all of the bunny's 69k faces cost 3.6 ms a
# frame, as much as its decimated level saved in the 256² G-buffer.
ESTIMATE_FACES = 4096
# A view that frames fewer of the sampled faces than this (a close-up of a small part) projects them all.
MIN_SAMPLED_IN_VIEW = 512
# Mean |cos| between a random face and the view direction: a face's projected area is its area times
# |cos| (a closed mesh shows half of its faces; the others cost setup all the same).
_MEAN_COS = 0.5


@dataclass(frozen=True)
class Level:
    vertices: np.ndarray  # (V,3) float32
    normals: np.ndarray  # (V,3) float32
    faces: np.ndarray  # (F,3) uint32

    @property
    def triangles(self) -> int:
        return len(self.faces)


@dataclass
class MeshLods:
    """The decimated levels of one mesh (level 0, the mesh itself, is not stored here) and what the
    density estimate needs: face centroids and areas."""

    vertices: np.ndarray
    faces: np.ndarray
    crease_angle_deg: float = LEVEL_CREASE_DEG
    levels: dict[int, Level] = field(default_factory=dict)
    _welded: tuple[np.ndarray, np.ndarray] | None = None
    _stats: tuple[np.ndarray, np.ndarray] | None = None
    _sample_stats: tuple[np.ndarray, np.ndarray] | None = None
    _sample: np.ndarray | None = None

    @property
    def triangles(self) -> int:
        return len(self.faces)

    def face_stats(self, sampled: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Centroids and areas of every face, or (``sampled``) of face_sample()'s: a view's estimate needs
        only the sample's, and every face's took 0.3 s of a 1.1M-triangle scan's first view."""
        if sampled:
            if self._sample_stats is None:
                self._sample_stats = _face_stats(self.vertices, self.faces[self.face_sample()])
            return self._sample_stats
        if self._stats is None:
            self._stats = _face_stats(self.vertices, self.faces)
        return self._stats

    def face_sample(self) -> np.ndarray:
        """Indices of ESTIMATE_FACES faces drawn at random (the same for every view of the mesh), or of all
        of them when there are no more."""
        if self._sample is None:
            n = self.triangles
            rng = np.random.default_rng(0)
            self._sample = np.arange(n) if n <= ESTIMATE_FACES else np.sort(rng.choice(n, ESTIMATE_FACES, False))
        return self._sample

    def level(self, k: int) -> Level:
        """Level k >= 1: about triangles / 2**k, built on first need."""
        if k not in self.levels:
            self.levels[k] = self._decimate(self.triangles >> k)
        return self.levels[k]

    def max_level(self) -> int:
        """How many halvings stay at or above MIN_TRIANGLES (0: never decimate this mesh)."""
        if self.triangles < MIN_MESH_TRIANGLES:
            return 0
        return max(0, int(np.floor(np.log2(self.triangles / MIN_TRIANGLES))))

    def _decimate(self, target: int) -> Level:
        import fast_simplification

        from service.scene.mesh import geometry_from_arrays
        from service.scene.normals import weld

        if self._welded is None:
            # Crease splitting duplicated vertices along sharp edges: welded, the simplifier sees one
            # connected surface instead of patches whose borders it would pull apart.
            self._welded = weld(self.vertices.astype(np.float64), self.faces.astype(np.int64))
        v, f = self._welded
        if len(f) > PRECLUSTER_FROM and len(f) > PRECLUSTER_RATIO * target:
            v, f = cluster_vertices(v, f, PRECLUSTER_RATIO * target / len(f))
        # Each level from the full mesh, not from the level before: chained, the errors add up (bunny,
        # 1/8 of the triangles at 256²: -0.27 dB against the full mesh, -0.23 direct).
        v, f = fast_simplification.simplify(v, f.astype(np.int32), target_count=max(target, 1))
        g = geometry_from_arrays(v, f, normals="smooth", crease_angle_deg=self.crease_angle_deg, mesh_id="lod")
        return Level(g.vertices, g.normals, g.faces)


def cluster_vertices(v: np.ndarray, f: np.ndarray, keep: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering (Rossignac & Borrel): vertices merged to their mean on a grid whose cell keeps about
    ``keep`` of the faces (the mean edge over sqrt(keep)); faces that collapse or repeat are dropped."""
    vt, a, b = np.ascontiguousarray(v.T), f[:, 0], f[:, 1]  # by axis: 1-D gathers, ~2x faster than by rows
    d = [vt[k][b] - vt[k][a] for k in range(3)]
    edge = float(np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).mean())
    cell = max(edge / np.sqrt(max(keep, 1e-6)), 1e-30)
    q = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    span = q.max(axis=0) + 1
    key = (q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    pos = np.stack([np.bincount(inverse, weights=v[:, k], minlength=len(counts)) for k in range(3)], 1)
    pos /= counts[:, None]
    g = inverse[f]
    g = g[(g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])]
    rows = np.sort(g, axis=1)
    n = len(counts)
    if n < PACKED_TRIPLES_BELOW:  # a sorted triple as one int64: unique on it 0.05 s, on the rows 0.5-0.9
        rows = (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
        _, first = np.unique(rows, return_index=True)
    else:
        _, first = np.unique(rows, axis=0, return_index=True)
    return pos, g[np.sort(first)]


def _face_stats(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = vertices[faces].astype(np.float64)  # (the same floats as converting first: float32 -> 64 is exact)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return tri.mean(axis=1), 0.5 * np.sqrt((cross * cross).sum(axis=1))


def pixels_per_triangle(lods: MeshLods, camera: Camera) -> tuple[float, int]:
    """(median projected pixels a face in view covers, faces in view): each face's area times fx * fy / z²
    at its centroid, times the mean |cos| of a face to the view; faces whose centroid is behind the camera
    or outside the frustum (with a margin of half the image) are not in view. The median, not the mean: a
    scan on a two-triangle floor has a mean set by the floor. Estimated from lods.face_sample() (the count
    scaled up) unless the view frames too few of those faces."""
    sample = lods.face_sample()
    px, n = _projected_pixels(*lods.face_stats(sampled=True), camera)
    if len(sample) < lods.triangles:
        if n >= MIN_SAMPLED_IN_VIEW:
            return float(np.median(px)), round(n * lods.triangles / len(sample))
        px, n = _projected_pixels(*lods.face_stats(), camera)
    return (float(np.median(px)), n) if n else (float("inf"), 0)


def _projected_pixels(centroids: np.ndarray, areas: np.ndarray, camera: Camera) -> tuple[np.ndarray, int]:
    """The estimated pixels of the faces in view (see pixels_per_triangle), and how many there are."""
    view = camera.view
    rot = np.ascontiguousarray(view[:3, :3])
    c = centroids @ rot.T + view[:3, 3]
    z = -c[:, 2]
    (sx, sy), (ox, oy) = camera.scale, camera.offset
    ok = z > camera.near
    zs = np.where(ok, z, 1.0)
    ndc_x = sx * c[:, 0] / zs + ox
    ndc_y = sy * c[:, 1] / zs + oy
    ok &= (np.abs(ndc_x) <= 1.5) & (np.abs(ndc_y) <= 1.5)
    # pixels per unit NDC^2 is (W/2)(H/2); a camera-space area A at depth z spans sx*sy*A/z² NDC^2
    px = areas[ok] * (sx * sy * camera.width * camera.height / 4) / (zs[ok] ** 2) * _MEAN_COS
    return px, int(ok.sum())


def choose_level(lods: MeshLods, camera: Camera, target_pixels: float | None = None) -> tuple[int, float]:
    """(level, pixels per triangle at level 0): the coarsest level whose faces cover about
    ``target_pixels`` (default TARGET_PIXELS) each (each level doubles a face's pixels), 0 when the
    mesh's own faces already do."""
    target_pixels = TARGET_PIXELS if target_pixels is None else target_pixels
    top = lods.max_level()
    if top == 0:
        return 0, float("nan")
    density, _ = pixels_per_triangle(lods, camera)
    if not np.isfinite(density) or density >= target_pixels:
        return 0, density
    return min(top, int(np.floor(np.log2(target_pixels / density)))), density
