"""The visible surface of the active set, once per frame, in numpy.

Body-surface faces of active tets are split along edges whose midpoint is a
vertex in use (green/red closure), so a coarse face next to finer neighbours
shares their vertices: the triangle mesh is closed, without T-junctions.
"""
import numpy as np

from hierarchy.tree import TET_FACES
from sim.elements.shape import shape_values


class SurfaceBuilder:
    """The surface of one tree's active set; the tree knows which vertex is the midpoint of which edge."""

    def __init__(self, tree):
        self.tree = tree

    def midpoints(self, a, b):
        """Midpoint vertex of each edge (a, b), or -1 where the edge is never refined."""
        return self.tree.edge_midpoints(a, b)

    def triangles(self, active, needed):
        """Closed surface of the active set.

        active: (T,) bool; needed: (N,) bool vertices whose positions are maintained.
        Returns (triangles (K, 3) int64 outward-facing, source tet (K,) int64).
        """
        tree = self.tree
        tets = np.flatnonzero(active)
        flags = tree.tet_surface_faces[tets]
        tet_index, face = np.nonzero(flags)
        tris = tree.tet_vertices[tets[tet_index]][np.arange(len(tet_index))[:, None], TET_FACES[face]]
        source = tets[tet_index]
        done_tris, done_source = [], []
        while len(tris):
            # midpoint of edge k is opposite corner k: edges (1,2), (2,0), (0,1)
            m = np.stack([self.midpoints(tris[:, 1], tris[:, 2]), self.midpoints(tris[:, 2], tris[:, 0]),
                          self.midpoints(tris[:, 0], tris[:, 1])], axis=1)
            split = (m >= 0) & needed[np.maximum(m, 0)]
            count = split.sum(axis=1)
            keep = count == 0
            done_tris.append(tris[keep])
            done_source.append(source[keep])
            new_tris, new_source = [], []
            for pattern in range(1, 8):  # bit k set: edge opposite corner k splits
                bits = np.array([(pattern >> k) & 1 for k in range(3)], dtype=bool)
                rows = np.flatnonzero(np.all(split == bits, axis=1))
                if len(rows) == 0:
                    continue
                for child in _split_pattern(tris[rows], m[rows], bits):
                    new_tris.append(child)
                    new_source.append(source[rows])
            tris = np.concatenate(new_tris) if new_tris else np.zeros((0, 3), np.int64)
            source = np.concatenate(new_source) if new_source else np.zeros(0, np.int64)
        return np.concatenate(done_tris), np.concatenate(done_source)


    def edge_segments(self, active, needed):
        """(S, 2) vertex pairs drawing the element edges on the active set's surface: the distinct
        corner pairs of the active tets' body-surface faces, each drawn through its midpoint
        vertex where that is in use (a quadratic element's edge node, or a finer neighbour's corner).

        active: (T,) bool; needed: (N,) bool, as for ``triangles``.
        """
        tets = np.flatnonzero(active)
        tet_index, face = np.nonzero(self.tree.tet_surface_faces[tets])
        tris = self.tree.tet_vertices[tets[tet_index]][np.arange(len(tet_index))[:, None], TET_FACES[face]]
        pairs = np.unique(np.sort(tris[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
        a, b = pairs[:, 0], pairs[:, 1]
        m = self.midpoints(a, b)
        through = (m >= 0) & needed[np.maximum(m, 0)]
        return np.concatenate([pairs[~through], np.stack([a[through], m[through]], 1),
                               np.stack([m[through], b[through]], 1)])


def _split_pattern(tris, m, bits):
    """Children of triangles (v0, v1, v2) whose edges marked in ``bits`` are split at m."""
    v0, v1, v2 = tris[:, 0], tris[:, 1], tris[:, 2]
    m0, m1, m2 = m[:, 0], m[:, 1], m[:, 2]
    n = int(bits.sum())
    if n == 3:
        return [np.stack(t, axis=1) for t in ((v0, m2, m1), (m2, v1, m0), (m1, m0, v2), (m0, m1, m2))]
    # rotate so the pattern is canonical: one split edge opposite corner 0, or
    # two split edges opposite corners 1 and 2 (the unsplit edge opposite corner 0)
    k = int(np.flatnonzero(bits)[0]) if n == 1 else int(np.flatnonzero(~bits)[0])
    v = [tris[:, (k + j) % 3] for j in range(3)]
    mm = [m[:, (k + j) % 3] for j in range(3)]
    if n == 1:  # split edge (v1, v2) at mm0
        return [np.stack(t, axis=1) for t in ((v[0], v[1], mm[0]), (v[0], mm[0], v[2]))]
    # edges (v2, v0) at mm1 and (v0, v1) at mm2 split; (v1, v2) whole
    return [np.stack(t, axis=1) for t in ((v[0], mm[2], mm[1]), (mm[2], v[1], v[2]), (mm[1], mm[2], v[2]))]


def embedded_positions(tree, active, x):
    """Positions (M, 3) of the tree's embedded surface: each vertex follows the active tet that
    holds it, as q + F0 d (hierarchy.tree.inside_and_overhang): q by the tet's shape functions
    (affine for linear, quadratic for quadratic tets) at the vertex's clamped coordinates, d its
    rest overhang past the tet, F0 the deformation gradient of its level-0 tet.

    active: (T,) bool; x: (N, 3) vertex positions. Returns the positions and the active tet
    of each surface vertex.
    """
    surface = tree.surface
    rows = np.arange(len(surface.vertices))   # the vertices are the first samples
    level_used = np.argmax(active[surface.tet], axis=0)  # exactly one level is active on each path
    tet = surface.tet[level_used, rows]
    inside, overhang = surface.sample_bary[level_used, rows], surface.sample_overhang[level_used, rows]
    if tree.quadratic:
        q = np.einsum("mk,mkd->md", shape_values(inside), x[tree.tet_nodes[tet]])
    else:
        q = np.einsum("mk,mkd->md", inside, x[tree.tet_vertices[tet]])
    root = surface.tet[0]
    corners = x[tree.tet_vertices[root]]                                  # (M, 4, 3)
    F0 = np.einsum("mdk,mkj->mdj", (corners[:, 1:] - corners[:, :1]).transpose(0, 2, 1), tree.tet_Dm_inv[root])
    return q + np.einsum("mij,mj->mi", F0, overhang), tet
