"""The quadratic (10-node) tetrahedron in numpy: the element stiffness and HRZ masses, over
the shape functions and 4-point rule of hierarchy.shape (docs/method.md), and the linear
tetrahedron's stiffness and lumped masses. The set-up (stable time step, embedded surfaces)
uses them, the tests check the Taichi kernels against them; the kernels in sim.elements
mirror them.
"""
import numpy as np

from hierarchy.shape import (QUADRATIC_NODE_COUNT, QUADRATURE_A, QUADRATURE_B, QUADRATURE_BARY,  # noqa: F401
                             QUADRATURE_WEIGHT, barycentric_gradients, quadratic_shape_gradients,
                             quadratic_shape_values)

NODE_COUNT = QUADRATIC_NODE_COUNT
# HRZ lumping: the consistent mass diagonal (rho V / 70 corners, 8 rho V / 105 edges) scaled
# to the element mass. Row sums would give negative corner masses.
CORNER_MASS_FRACTION, EDGE_MASS_FRACTION = 1.0 / 36.0, 4.0 / 27.0
HRZ_MASS_FRACTIONS = np.array([CORNER_MASS_FRACTION] * 4 + [EDGE_MASS_FRACTION] * 6)

shape_values = quadratic_shape_values        # (..., 10) at barycentric coordinates (..., 4)
shape_gradients = quadratic_shape_gradients  # (..., 10, 3) from Dm^-1 and barycentric l (4,)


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


def linear_max_frequency_squared(Dm_inv, volume, C, density):
    """(...,) largest eigenvalue of M_e^-1 K_e of linear (4-node) tets, 1/s^2, with the lumped
    masses rho V / 4: the element eigenvalue inequality's bound, as for the quadratic tet."""
    B = strain_matrix(barycentric_gradients(Dm_inv))   # (..., 6, 12): the strain is constant
    K = np.asarray(volume)[..., None, None] * np.swapaxes(B, -1, -2) @ C @ B
    m = 0.25 * np.asarray(density) * np.asarray(volume)
    return np.linalg.eigvalsh(K)[..., -1] / m
