"""Shape functions and quadrature of the 4-node and 10-node tetrahedra, in numpy
(docs/method.md). One home for the element math that the hierarchy (quadratic
constraints), the precompute (quadratic sub-problems) and the run time's set-up
(sim.elements.shape) all need; none of them imports Taichi for it.

Nodes: corners 0..3, then the midpoints of edges 01, 02, 03, 12, 13, 23 (Bey's order).
l: barycentric coordinates (..., 4); grad l_1..3 are the rows of Dm^-1, grad l_0 minus
their sum. N_i = l_i (2 l_i - 1) at corners, N_ij = 4 l_i l_j at edge nodes.
"""
import numpy as np

from hierarchy.refine import TET_EDGES

QUADRATIC_NODE_COUNT = 10
# The 4-point rule, exact for quadratics (so for the linear-elastic stiffness of a P2 tet):
# point q sits at barycentric A on corner q and B on the other three; weight V / 4 each.
QUADRATURE_A = (5.0 + 3.0 * 5.0 ** 0.5) / 20.0    # Python floats: the kernels use them as constants
QUADRATURE_B = (5.0 - 5.0 ** 0.5) / 20.0
QUADRATURE_BARY = np.full((4, 4), QUADRATURE_B) + np.eye(4) * (QUADRATURE_A - QUADRATURE_B)
QUADRATURE_WEIGHT = 0.25


def quadratic_shape_values(l):
    """(..., 10) values of the 10-node tet's shape functions at barycentric coordinates l
    (..., 4): l_i (2 l_i - 1) at corners, 4 l_i l_j at the midpoint of edge TET_EDGES[k]."""
    l = np.asarray(l, dtype=np.float64)
    edges = 4.0 * l[..., TET_EDGES[:, 0]] * l[..., TET_EDGES[:, 1]]
    return np.concatenate([l * (2.0 * l - 1.0), edges], axis=-1)


def barycentric_gradients(Dm_inv):
    """(..., 4, 3) gradients of l_0..l_3, 1/m, from Dm^-1 (..., 3, 3)."""
    Dm_inv = np.asarray(Dm_inv, dtype=np.float64)
    return np.concatenate([-Dm_inv.sum(axis=-2, keepdims=True), Dm_inv], axis=-2)


def quadratic_shape_gradients(Dm_inv, l):
    """(..., 10, 3) gradients of the quadratic shape functions at barycentric l (4,), 1/m."""
    g = barycentric_gradients(Dm_inv)
    l = np.asarray(l, dtype=np.float64)
    corners = (4.0 * l - 1.0)[:, None] * g
    i, j = TET_EDGES[:, 0], TET_EDGES[:, 1]
    edges = 4.0 * (l[i][:, None] * g[..., j, :] + l[j][:, None] * g[..., i, :])
    return np.concatenate([corners, edges], axis=-2)


def quadrature(corners, quadratic):
    """Shape gradients at the quadrature points and their weights, for straight-sided tets.

    corners: (E, 4, 3) rest corner positions. Returns G (E, Q, n, 3) and w (E, Q) in m^3
    (sum_q w = V): Q = 1, n = 4 for linear tets (the constant gradients); Q = 4, n = 10 for
    quadratic ones (the 4-point rule). Raises ValueError on a flat or inverted tet.
    """
    corners = np.asarray(corners, dtype=np.float64)
    Dm = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 0]],
                  axis=2)
    volume = np.linalg.det(Dm) / 6.0
    if not np.all(volume > 0):
        raise ValueError(f"{int(np.sum(~(volume > 0)))} tetrahedra are flat or inverted")
    Dm_inv = np.linalg.inv(Dm)
    if not quadratic:
        return barycentric_gradients(Dm_inv)[:, None], volume[:, None]
    G = np.stack([quadratic_shape_gradients(Dm_inv, l) for l in QUADRATURE_BARY], axis=1)
    return G, QUADRATURE_WEIGHT * np.repeat(volume[:, None], len(QUADRATURE_BARY), axis=1)
