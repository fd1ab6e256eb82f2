"""The tetrahedral tree: every level of a recursively red-refined mesh in flat arrays.

Layout (all levels in one set of arrays, ready to upload into Taichi fields):
- tetrahedra of level l occupy rows level_tet_start[l] .. + level_tet_count[l];
- the 8 children of tet t are contiguous, rows tet_first_child[t] .. + 8, in Bey's order,
  so the descendants of a tet at any deeper level are contiguous too;
- vertices are numbered level by level: vertices of level l (those that first
  appear at level l) follow those of level l-1, and each such vertex (l > 0) is the
  midpoint of its parent edge, two vertices of coarser levels;
- a quadratic tree holds one more vertex level than tet levels: the midpoints of the
  finest tets' edges, so every tet has its 10 nodes (corners, then the midpoints of
  edges 01, 02, 03, 12, 13, 23) in ``tet_nodes`` (docs/method.md).
"""
from dataclasses import dataclass, field

import numpy as np

from hierarchy.mesh import MeshError, orient_positive
from hierarchy.progress import progress
from hierarchy.quality import dihedral_angles, quality, signed_volumes, similarity_class_count
from hierarchy.refine import TET_EDGES, refine_red
from hierarchy.shape import quadratic_shape_values

# Face i of a tetrahedron is the one opposite its vertex i.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])

# Below this |volume| / l_rms^3 a tetrahedron counts as degenerate (a regular one has 0.118).
MIN_SHAPE_VOLUME = 1e-8


@dataclass
class EmbeddedSurface:
    """An original surface mesh carried along by the tetrahedra that contain it.

    vertices: (M, 3) rest positions, metres; faces: (K, 3) int;
    tet: (L, M) the tet of each level that holds each vertex;
    bary: (L, M, 4) its barycentric coordinates there (may stray slightly
    outside [0, 1] for points just outside the voxel hull);
    samples: (P, 3) m, points covering the surface for contact (sim.contact), the M vertices
    first (tet and bary are their columns of sample_tet and the unclamped coordinates);
    sample_level (P,): the level whose tets they are dense enough for (embed_surface);
    sample_tet (L, P): the tet of each level that holds each; sample_bary (L, P, 4),
    sample_overhang (L, P, 3) m: how they follow it (inside_and_overhang).
    """
    vertices: np.ndarray
    faces: np.ndarray
    tet: np.ndarray
    bary: np.ndarray
    samples: np.ndarray
    sample_level: np.ndarray
    sample_tet: np.ndarray
    sample_bary: np.ndarray
    sample_overhang: np.ndarray


@dataclass
class Hierarchy:
    vertex_rest: np.ndarray          # (N, 3) float64 rest positions, metres
    vertex_level: np.ndarray         # (N,) int32 level at which each vertex first appears
    vertex_parent_edge: np.ndarray   # (N, 2) int32 endpoints of the parent edge; -1 for level 0
    level_vertex_start: np.ndarray   # (V + 1,) int32: vertices of vertex level l are [start[l], start[l+1]);
                                     # V = L tet levels, or L + 1 in a quadratic tree
    tet_vertices: np.ndarray         # (T, 4) int32, positively oriented
    tet_level: np.ndarray            # (T,) int32
    tet_parent: np.ndarray           # (T,) int32; -1 at level 0
    tet_first_child: np.ndarray      # (T,) int32; -1 at the finest level
    tet_rest_volume: np.ndarray      # (T,) float64, m^3
    tet_Dm_inv: np.ndarray           # (T, 3, 3) float64 inverse rest shape matrix, 1/m
    tet_surface_faces: np.ndarray    # (T, 4) bool: face i (opposite vertex i) lies on the body surface
    level_tet_start: np.ndarray      # (L,) int32
    level_tet_count: np.ndarray      # (L,) int32
    surface: EmbeddedSurface | None = field(default=None)
    tet_nodes: np.ndarray | None = field(default=None)   # (T, 10) int32 in a quadratic tree, else None
    # Quadratic trees (see quadratic_constraints): x_i = sum_j vertex_master_weight[i, j]
    # x[vertex_master[i, j]] is both vertex i's hanging constraint and its value when its
    # grandparent refines; vertex_can_hang is False on levels 0, 1 and inside the grandparent.
    vertex_master: np.ndarray | None = field(default=None)         # (N, 10) int32
    vertex_master_weight: np.ndarray | None = field(default=None)  # (N, 10) float64
    vertex_can_hang: np.ndarray | None = field(default=None)       # (N,) bool

    @property
    def level_count(self):
        """Tet levels."""
        return len(self.level_tet_count)

    @property
    def vertex_level_count(self):
        """Vertex levels: level_count, plus one in a quadratic tree."""
        return len(self.level_vertex_start) - 1

    @property
    def quadratic(self):
        return self.tet_nodes is not None

    def edge_midpoints(self, a, b):
        """The vertex at the midpoint of each edge (a[i], b[i]), or -1 where the tree has none."""
        if not hasattr(self, "_edge_keys"):
            n = self.vertex_count
            edge = self.vertex_parent_edge.astype(np.int64)
            has_parent = edge[:, 0] >= 0
            keys = np.minimum(edge[:, 0], edge[:, 1])[has_parent] * n + np.maximum(edge[:, 0], edge[:, 1])[has_parent]
            order = np.argsort(keys)
            self._edge_keys, self._edge_midpoint = keys[order], np.flatnonzero(has_parent)[order]
        a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
        if len(self._edge_keys) == 0:  # a one-level linear tree refines nothing
            return np.full(a.shape, -1)
        keys = np.minimum(a, b) * self.vertex_count + np.maximum(a, b)
        pos = np.minimum(np.searchsorted(self._edge_keys, keys), len(self._edge_keys) - 1)
        return np.where(self._edge_keys[pos] == keys, self._edge_midpoint[pos], -1)

    @property
    def finest_level(self):
        return self.level_count - 1

    @property
    def tet_count(self):
        return len(self.tet_level)

    @property
    def vertex_count(self):
        return len(self.vertex_level)

    def level_tets(self, level):
        """(count, 4) vertex indices of the tetrahedra of one level."""
        start = self.level_tet_start[level]
        return self.tet_vertices[start:start + self.level_tet_count[level]]

    def fill_edge_midpoints(self, x):
        """A copy of per-vertex values x (N, ...) in which every vertex above level 0 takes the
        mean of its parent edge's ends, coarse to fine: level 0's values interpolated
        affinely over every level (the numpy twin of the run time's hanging resolve)."""
        x = np.array(x, dtype=np.float64)
        for level in range(1, self.level_count):
            ids = np.arange(self.level_vertex_start[level], self.level_vertex_start[level + 1])
            edge = self.vertex_parent_edge[ids]
            x[ids] = 0.5 * (x[edge[:, 0]] + x[edge[:, 1]])
        return x

    def descendants(self, tet, level):
        """Index range [a, b) of the descendants of ``tet`` at ``level`` (>= its own)."""
        own = self.tet_level[tet]
        local = tet - self.level_tet_start[own]
        k = 8 ** (level - own)
        start = self.level_tet_start[level] + local * k
        return start, start + k

    def quality_report(self):
        """One dict per level: counts, similarity classes, dihedral angles, volumes."""
        rows = []
        for level in range(self.level_count):
            tets = self.level_tets(level)
            angles = dihedral_angles(self.vertex_rest, tets)
            volumes = signed_volumes(self.vertex_rest, tets)
            rows.append(dict(
                level=level, tets=len(tets),
                vertices=int(self.level_vertex_start[level + 1]),
                classes=similarity_class_count(self.vertex_rest, tets),
                min_dihedral=float(angles.min()), max_dihedral=float(angles.max()),
                min_quality=float(quality(self.vertex_rest, tets).min()),
                min_volume=float(volumes.min())))
        return rows


def estimate_tet_count(level0_tet_count, levels):
    """Tetrahedra over all levels, without building anything (8x per level)."""
    return int(level0_tet_count) * (8 ** int(levels) - 1) // 7


def validate_tet_mesh(vertices, tets, name="mesh"):
    """Check user arrays; raise MeshError naming what is wrong."""
    try:  # ragged lists and strings make numpy raise before any shape can be checked
        vertices = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise MeshError(f"{name}: vertices must be an (N, 3) array of numbers ({error})") from None
    try:
        tets = np.asarray(tets)
    except (TypeError, ValueError) as error:
        raise MeshError(f"{name}: tets must be a (T, 4) integer array ({error})") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 4:
        raise MeshError(f"{name}: vertices must be an (N >= 4, 3) array, got shape {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise MeshError(f"{name}: vertices contain NaN or infinity")
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) < 1:
        raise MeshError(f"{name}: tets must be a (T >= 1, 4) integer array, got shape {tets.shape}")
    if not np.issubdtype(tets.dtype, np.integer):
        raise MeshError(f"{name}: tets must hold integer vertex indices, got {tets.dtype}")
    if tets.min() < 0 or tets.max() >= len(vertices):
        raise MeshError(f"{name}: tets index vertices outside 0..{len(vertices) - 1}")
    if np.any(np.sort(tets, axis=1)[:, 1:] == np.sort(tets, axis=1)[:, :-1]):
        raise MeshError(f"{name}: a tetrahedron repeats a vertex")
    used = np.unique(tets)
    if len(np.unique(vertices[used], axis=0)) < len(used):
        raise MeshError(f"{name}: two vertices used by tetrahedra share one position")
    x = vertices[tets]
    edges = np.linalg.norm(x[:, [1, 2, 3, 2, 3, 3]] - x[:, [0, 0, 0, 1, 1, 2]], axis=2)
    l_rms = np.sqrt(np.mean(edges ** 2, axis=1))
    shape_volume = np.abs(signed_volumes(vertices, tets)) / l_rms ** 3
    bad = np.flatnonzero(~(shape_volume > MIN_SHAPE_VOLUME))
    if len(bad):
        raise MeshError(f"{name}: tetrahedron {bad[0]} is flat (zero volume); {len(bad)} such in all")
    _, counts = np.unique(face_keys(tets), return_counts=True)
    if counts.max() > 2:
        raise MeshError(f"{name}: a face is shared by {counts.max()} tetrahedra (overlapping or non-manifold mesh)")
    folded = folded_face_pairs(vertices, tets)
    if len(folded):
        raise MeshError(f"{name}: tetrahedra {folded[0, 0]} and {folded[0, 1]} lie on the same side of their "
                        f"shared face (an inverted or folded element); {len(folded)} such faces in all")
    return vertices, tets.astype(np.int32)


def folded_face_pairs(vertices, tets):
    """(K, 2) tets that share a face but lie on the same side of it: where a mesh folds over
    itself, as an inverted element does (vertex order, the orientation, is not looked at)."""
    faces = np.sort(tets[:, TET_FACES].reshape(-1, 3), axis=1)
    keys = face_keys(tets).reshape(-1)
    order = np.argsort(keys, kind="stable")
    shared = np.flatnonzero(keys[order][1:] == keys[order][:-1])
    first, second = order[shared], order[shared + 1]
    a, b, c = (vertices[faces[first, k]] for k in range(3))
    normal = np.cross(b - a, c - a)
    opposite = tets.reshape(-1)   # face i of a tet is opposite its vertex i
    side_first = np.einsum("ij,ij->i", normal, vertices[opposite[first]] - a)
    side_second = np.einsum("ij,ij->i", normal, vertices[opposite[second]] - a)
    same_side = np.sign(side_first) == np.sign(side_second)
    return np.stack([first[same_side] // 4, second[same_side] // 4], axis=1)


def face_keys(tets):
    """(T, 4) int64 keys of the tets' faces, equal for the same vertex triple."""
    faces = np.sort(tets[:, TET_FACES].reshape(-1, 3), axis=1).astype(np.int64)
    n = int(faces.max()) + 1
    if n < 2 ** 21:  # three indices fit in one int64: a 1-D unique is much faster than axis=0
        keys = (faces[:, 0] * n + faces[:, 1]) * n + faces[:, 2]
    else:
        keys = np.unique(faces, axis=0, return_inverse=True)[1].astype(np.int64)
    return keys.reshape(-1, 4)


def _surface_faces(tets):
    """(T, 4) bool: which faces of a conforming mesh appear only once."""
    _, inverse, counts = np.unique(face_keys(tets), return_inverse=True, return_counts=True)
    return (counts[inverse] == 1).reshape(-1, 4)


def build_hierarchy(vertices, tets, levels, surface_mesh=None, name="mesh", quadratic=False):
    """Refine a level-0 mesh ``levels - 1`` times into the tree.

    vertices (N, 3), tets (T, 4): the level-0 mesh (validated here);
    levels: number of tet levels, >= 1 (level 0 is the coarsest);
    surface_mesh: optional (vertices, faces) to embed for rendering;
    quadratic: add the finest tets' edge midpoints as one more vertex level, and tet_nodes.
    """
    if int(levels) < 1:
        raise MeshError(f"{name}: levels must be at least 1, got {levels}")
    vertices, tets = validate_tet_mesh(vertices, tets, name)
    # Bey's ordering rule acts on the vertex order; orient level 0 in a way
    # that keeps Kuhn tets Kuhn-ordered, refine in Bey order, and only then
    # re-orient every level for the FEM (which wants positive volumes).
    bey_tets = [orient_positive(vertices, tets)]
    parent_edges = [np.full((len(vertices), 2), -1, dtype=np.int64)]
    level_vertex_start = [0, len(vertices)]
    for _ in progress(range(int(levels) - 1), f"{name}: refining"):
        vertices, children, edges = refine_red(vertices, bey_tets[-1])
        bey_tets.append(children.astype(np.int32))
        parent_edges.append(edges)
        level_vertex_start.append(len(vertices))
    if quadratic:  # the nodes of the finest elements' edges; no tets are made there
        vertices, _, edges = refine_red(vertices, bey_tets[-1])
        parent_edges.append(edges)
        level_vertex_start.append(len(vertices))

    counts = np.array([len(t) for t in bey_tets], dtype=np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    tet_vertices = np.concatenate([orient_positive(vertices, t) for t in bey_tets])
    tet_level = np.repeat(np.arange(len(counts), dtype=np.int32), counts)
    local = np.arange(len(tet_level)) - starts[tet_level]
    tet_parent = np.where(tet_level > 0, starts[np.maximum(tet_level - 1, 0)] + local // 8, -1)
    is_finest = tet_level == len(counts) - 1
    next_start = np.append(starts[1:], 0)[tet_level]
    tet_first_child = np.where(is_finest, -1, next_start + 8 * local)

    x = vertices[tet_vertices]
    Dm = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]], axis=2)
    vertex_level = np.repeat(np.arange(len(level_vertex_start) - 1, dtype=np.int32), np.diff(level_vertex_start))

    tree = Hierarchy(
        vertex_rest=vertices,
        vertex_level=vertex_level,
        vertex_parent_edge=np.concatenate(parent_edges).astype(np.int32),
        level_vertex_start=np.array(level_vertex_start, dtype=np.int32),
        tet_vertices=tet_vertices.astype(np.int32),
        tet_level=tet_level,
        tet_parent=tet_parent.astype(np.int32),
        tet_first_child=tet_first_child.astype(np.int32),
        tet_rest_volume=np.linalg.det(Dm) / 6.0,
        tet_Dm_inv=np.linalg.inv(Dm),
        tet_surface_faces=np.concatenate([_surface_faces(t) for t in bey_tets]),
        level_tet_start=starts,
        level_tet_count=counts,
    )
    # The surface flags were computed on Bey-ordered rows; map them to the re-oriented order.
    tree.tet_surface_faces = _reorder_face_flags(np.concatenate(bey_tets), tet_vertices, tree.tet_surface_faces)
    if quadratic:
        corners = tree.tet_vertices
        midpoints = tree.edge_midpoints(corners[:, TET_EDGES[:, 0]], corners[:, TET_EDGES[:, 1]])
        tree.tet_nodes = np.concatenate([corners, midpoints], axis=1).astype(np.int32)
        tree.vertex_master, tree.vertex_master_weight, tree.vertex_can_hang = quadratic_constraints(tree)
    if surface_mesh is not None:
        tree.surface = embed_surface(tree, *surface_mesh)
    return tree


def quadratic_constraints(tree):
    """Each vertex's quadratic interpolation from its grandparent, and whether it can hang
    (docs/method.md).

    A vertex of level k >= 2 is the midpoint of a level-(k-1) edge, which lies on an edge,
    on a face or inside its level-(k-2) grandparent G. Its masters are G's 10 nodes and its
    weights G's shape functions there (exact: the barycentric coordinates are multiples of
    1/4); off the edge or face the vertex lies on they vanish exactly, so the same weights are
    the hanging constraint (the coarse element's quadratic trace: any tet sharing that edge or
    face gives the same) and the refinement interpolant. Inside G the vertex never hangs.
    Returns masters (N, 10) int32 (a vertex's own index where it has none), weights (N, 10)
    and can_hang (N,) bool.
    """
    N = tree.vertex_count
    master = np.repeat(np.arange(N, dtype=np.int32)[:, None], 10, axis=1)
    weight = np.zeros((N, 10))
    can_hang = np.zeros(N, dtype=bool)
    # every edge of a tet of level >= 1 -> one tet that has it (sorted keys for a lookup)
    tets = np.arange(tree.level_tet_start[1], tree.tet_count) if tree.level_count > 1 else np.zeros(0, int)
    pairs = np.sort(tree.tet_vertices[tets].astype(np.int64)[:, TET_EDGES], axis=2)   # (n, 6, 2)
    keys, first = np.unique((pairs[..., 0] * N + pairs[..., 1]).reshape(-1), return_index=True)
    edge_owner = np.repeat(tets, 6)[first]
    for k in range(2, tree.vertex_level_count):
        ids = np.arange(tree.level_vertex_start[k], tree.level_vertex_start[k + 1])
        edge = np.sort(tree.vertex_parent_edge[ids].astype(np.int64), axis=1)
        G = tree.tet_parent[edge_owner[np.searchsorted(keys, edge[:, 0] * N + edge[:, 1])]]
        l = np.rint(4.0 * barycentric(tree.vertex_rest[ids], tree.vertex_rest[tree.tet_vertices[G]])) / 4.0
        master[ids] = tree.tet_nodes[G]
        weight[ids] = quadratic_shape_values(l)
        can_hang[ids] = np.any(l == 0.0, axis=1)
    return master, weight, can_hang


def _reorder_face_flags(bey_tets, oriented_tets, flags):
    """Face i is 'opposite vertex i', so flags follow their vertex through the re-orientation."""
    swapped = np.any(bey_tets != oriented_tets, axis=1)
    out = flags.copy()
    out[swapped] = flags[swapped][:, [0, 3, 2, 1]]
    return out


def barycentric(points, corners):
    """Barycentric coordinates (..., 4) of points (..., 3) in tets with corners (..., 4, 3)."""
    Dm = np.stack([corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 0, :],
                   corners[..., 3, :] - corners[..., 0, :]], axis=-1)
    w = np.linalg.solve(Dm, (points - corners[..., 0, :])[..., None])[..., 0]
    return np.concatenate([1.0 - w.sum(axis=-1, keepdims=True), w], axis=-1)


def embed_surface(tree, surface_vertices, surface_faces, candidates=16):
    """The surface mesh's vertices and its contact samples, each located in one tet per level.
    The samples of level l are surface_samples at level l's mean edge length (and at level 0 the
    vertices): where the active tets are of level l, contact uses the samples of levels <= l.
    The vertices are the first samples, so they are located once."""
    vertices = np.asarray(surface_vertices, dtype=np.float64)
    faces = np.asarray(surface_faces, dtype=np.int32)
    level0 = tree.vertex_rest[tree.level_tets(0)]
    edge = np.linalg.norm(level0[:, TET_EDGES[:, 0]] - level0[:, TET_EDGES[:, 1]], axis=2).mean()
    per_level = [surface_samples(vertices, faces, edge / 2 ** level) for level in range(tree.level_count)]
    per_level[0] = np.concatenate([vertices, per_level[0]])
    samples = np.concatenate(per_level)
    sample_level = np.repeat(np.arange(tree.level_count), [len(p) for p in per_level]).astype(np.int32)
    sample_tet, sample_bary = locate_points(tree, samples, candidates)
    m = len(vertices)
    return EmbeddedSurface(vertices, faces, sample_tet[:, :m], sample_bary[:, :m], samples, sample_level,
                           sample_tet, *inside_and_overhang(tree, samples, sample_tet, sample_bary))


def inside_and_overhang(tree, points, tet, bary):
    """How a point (P, 3) m that may lie a little outside its tet (..., P) with barycentric
    coordinates bary (..., P, 4) is followed (sim.surface, sim.contact): as q + F d, q the point
    of the tet whose coordinates are the clamped ones, >= 0 and summing to 1 (returned, (..., P, 4)),
    d the point's rest offset from q (returned, (..., P, 3); 0 inside the tet), F a deformation
    gradient. An interpolation with the coordinates themselves would extrapolate outside the
    tet, which turns the small deformations of a fine tet into large moves of the point."""
    inside = np.clip(bary, 0.0, None)
    inside /= inside.sum(axis=-1, keepdims=True)
    rest = tree.vertex_rest[tree.tet_vertices[tet]]                     # (..., P, 4, 3)
    return inside, points - np.einsum("...k,...kd->...d", inside, rest)


def locate_points(tree, points, candidates=16):
    """(tet (L, P), bary (L, P, 4)): the tet of each level that holds each point (P, 3) m, the
    one it is most inside (coarse to fine: level l + 1 only among the children of level l's),
    and the point's barycentric coordinates there."""
    from scipy.spatial import cKDTree

    level0 = tree.level_tets(0)
    centroids = tree.vertex_rest[level0].mean(axis=1)
    k = min(candidates, len(level0))
    _, near = cKDTree(centroids).query(points, k=k)
    near = near.reshape(len(points), k)
    bary = barycentric(points[:, None, :], tree.vertex_rest[level0[near]])
    best = np.argmax(bary.min(axis=2), axis=1)  # the candidate the point is most inside
    tet = near[np.arange(len(points)), best].astype(np.int64)
    tets_per_level, bary_per_level = [], []
    for level in range(tree.level_count):
        if level > 0:  # descend into the child that contains the point best
            children = tree.tet_first_child[tet][:, None] + np.arange(8)
            b = barycentric(points[:, None, :], tree.vertex_rest[tree.tet_vertices[children]])
            tet = children[np.arange(len(points)), np.argmax(b.min(axis=2), axis=1)]
        tets_per_level.append(tet.astype(np.int32))
        bary_per_level.append(barycentric(points, tree.vertex_rest[tree.tet_vertices[tet]]))
    return np.stack(tets_per_level), np.stack(bary_per_level)


def surface_samples(vertices, faces, spacing):
    """Points (P, 3) on a triangle mesh's triangles, no further than about ``spacing`` (m)
    apart, its vertices left out: on each triangle whose longest edge is n > 1 spacings, the
    points of the n-fold subdivision of its barycentric grid other than its corners (points on
    an edge shared by two triangles come twice, and a finer level's grid repeats a coarser
    one's where n doubled; the contact does not mind)."""
    triangles = vertices[faces]                                                   # (F, 3, 3)
    longest = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    divisions = np.maximum(np.ceil(longest / spacing).astype(int), 1)
    points = [np.zeros((0, 3))]
    for n in np.unique(divisions[divisions > 1]):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        corner = ((i == 0) & (j == 0)) | ((i == n) & (j == 0)) | ((i == 0) & (j == n))
        keep = (i + j <= n) & ~corner
        a, b = i[keep] / n, j[keep] / n
        grid = np.stack([1.0 - a - b, a, b], axis=1)                              # (G, 3) barycentric
        points.append(np.einsum("gk,fkd->fgd", grid, triangles[divisions == n]).reshape(-1, 3))
    return np.concatenate(points)
