"""Bey's 1:8 red refinement of a conforming tetrahedral mesh, vectorised.

Vertices are shared across the whole mesh: each edge of level l gets one
midpoint vertex at level l+1, found by deduplicating all edges at once.
"""
import numpy as np

# The six edges of a tetrahedron as local vertex pairs; midpoint k of the
# refined tetrahedron sits on TET_EDGES[k].
TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])

# Bey's child order (docs/method.md) written with local labels:
# 0..3 are the parent's vertices, 4 + k is the midpoint of TET_EDGES[k]
# (x01=4, x02=5, x03=6, x12=7, x13=8, x23=9).
_X01, _X02, _X03, _X12, _X13, _X23 = 4, 5, 6, 7, 8, 9
BEY_CHILDREN = np.array([
    [0, _X01, _X02, _X03],
    [_X01, 1, _X12, _X13],
    [_X02, _X12, 2, _X23],
    [_X03, _X13, _X23, 3],
    [_X01, _X02, _X03, _X13],
    [_X01, _X02, _X12, _X13],
    [_X02, _X03, _X13, _X23],
    [_X02, _X12, _X13, _X23],
])


def unique_edges(tets):
    """Deduplicate the edges of ``tets`` (T, 4).

    Returns ``edges`` (E, 2) with ``edges[:, 0] < edges[:, 1]`` and
    ``tet_edge`` (T, 6): the index into ``edges`` of each local edge.
    """
    pairs = np.sort(tets[:, TET_EDGES], axis=2).reshape(-1, 2).astype(np.int64)
    key = pairs[:, 0] * (int(tets.max()) + 1) + pairs[:, 1]
    unique_key, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return pairs[first], inverse.reshape(-1, 6)


def refine_red(vertices, tets):
    """One level of red refinement.

    vertices: (N, 3) float64 positions; tets: (T, 4) int vertex indices.
    Returns (new_vertices (N + E, 3), children (8T, 4), parent_edges (E, 2)):
    the new vertex N + e is the midpoint of ``parent_edges[e]``, and the
    children of tet t are rows 8t .. 8t+7, in Bey's order.
    """
    edges, tet_edge = unique_edges(tets)
    midpoints = 0.5 * (vertices[edges[:, 0]] + vertices[edges[:, 1]])
    local_to_global = np.concatenate([tets, len(vertices) + tet_edge], axis=1)  # (T, 10)
    children = local_to_global[:, BEY_CHILDREN].reshape(-1, 4)
    return np.concatenate([vertices, midpoints]), children, edges
