"""The quadratic (10-node) tetrahedron in numpy: shape functions, the 4-point rule, the
element stiffness and HRZ masses (DESIGN.md 3.1). The set-up (stable time step, embedded
surfaces) uses it, the tests check the Taichi kernels against it; the kernels in
sim.elements.quadratic mirror it.

Nodes: corners 0..3, then the midpoints of edges 01, 02, 03, 12, 13, 23 (Bey's order).
l: barycentric coordinates (..., 4); grad l_1..3 are the rows of Dm^-1, grad l_0 minus
their sum. N_i = l_i (2 l_i - 1) at corners, N_ij = 4 l_i l_j at edge nodes.
"""
import numpy as np

from hierarchy.refine import TET_EDGES, quadratic_shape_values

NODE_COUNT = 10
# The 4-point rule, exact for quadratics (so for the linear-elastic stiffness of a P2 tet):
# point q sits at barycentric A on corner q and B on the other three; weight V / 4 each.
QUADRATURE_A = (5.0 + 3.0 * 5.0 ** 0.5) / 20.0    # Python floats: the kernels use them as constants
QUADRATURE_B = (5.0 - 5.0 ** 0.5) / 20.0
QUADRATURE_BARY = np.full((4, 4), QUADRATURE_B) + np.eye(4) * (QUADRATURE_A - QUADRATURE_B)
QUADRATURE_WEIGHT = 0.25
# HRZ lumping: the consistent mass diagonal (rho V / 70 corners, 8 rho V / 105 edges) scaled
# to the element mass. Row sums would give negative corner masses.
CORNER_MASS_FRACTION, EDGE_MASS_FRACTION = 1.0 / 36.0, 4.0 / 27.0
HRZ_MASS_FRACTIONS = np.array([CORNER_MASS_FRACTION] * 4 + [EDGE_MASS_FRACTION] * 6)


shape_values = quadratic_shape_values   # (..., 10) at barycentric coordinates (..., 4); hierarchy needs it too


def barycentric_gradients(Dm_inv):
    """(..., 4, 3) gradients of l_0..l_3, 1/m, from Dm^-1 (..., 3, 3)."""
    Dm_inv = np.asarray(Dm_inv, dtype=np.float64)
    return np.concatenate([-Dm_inv.sum(axis=-2, keepdims=True), Dm_inv], axis=-2)


def shape_gradients(Dm_inv, l):
    """(..., 10, 3) gradients of the shape functions at barycentric l (4,), 1/m."""
    g = barycentric_gradients(Dm_inv)
    l = np.asarray(l, dtype=np.float64)
    corners = (4.0 * l - 1.0)[:, None] * g
    i, j = TET_EDGES[:, 0], TET_EDGES[:, 1]
    edges = 4.0 * (l[i][:, None] * g[..., j, :] + l[j][:, None] * g[..., i, :])
    return np.concatenate([corners, edges], axis=-2)


def strain_matrix(G):
    """(..., 6, 30) engineering-strain matrix B of small displacements (node-major, xyz) from
    shape gradients G (..., 10, 3): e = B u, Voigt order (xx, yy, zz, yz, xz, xy)."""
    B = np.zeros(G.shape[:-2] + (6, 3 * G.shape[-2]))
    for a in range(G.shape[-2]):
        gx, gy, gz = G[..., a, 0], G[..., a, 1], G[..., a, 2]
        c = 3 * a
        B[..., 0, c], B[..., 1, c + 1], B[..., 2, c + 2] = gx, gy, gz
        B[..., 3, c + 1], B[..., 3, c + 2] = gz, gy
        B[..., 4, c], B[..., 4, c + 2] = gz, gx
        B[..., 5, c], B[..., 5, c + 1] = gy, gx
    return B


def stiffness_matrix(Dm_inv, volume, C):
    """(..., 30, 30) linear-elastic stiffness of quadratic tets, N/m (the 4-point rule is exact)."""
    K = 0.0
    for l in QUADRATURE_BARY:
        B = strain_matrix(shape_gradients(Dm_inv, l))
        K = K + QUADRATURE_WEIGHT * np.asarray(volume)[..., None, None] * np.swapaxes(B, -1, -2) @ C @ B
    return K


def max_frequency_squared(Dm_inv, volume, C, density):
    """(...,) largest eigenvalue of M_e^-1 K_e, 1/s^2, with HRZ masses: by the element
    eigenvalue inequality (Irons) a bound on the assembled mesh's highest omega^2."""
    m = np.repeat(HRZ_MASS_FRACTIONS, 3) * (np.asarray(density) * np.asarray(volume))[..., None]
    scale = 1.0 / np.sqrt(m)
    K = stiffness_matrix(Dm_inv, volume, C)
    return np.linalg.eigvalsh(scale[..., :, None] * K * scale[..., None, :])[..., -1]
