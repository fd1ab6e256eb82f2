"""The stable explicit time step of each level (DESIGN.md 3, 3.1), computed once at set-up."""
import numpy as np

from sim.body import characteristic_lengths
from sim.elements import shape


def _viscous_factor(omega_tau_half):
    """sqrt(1 + z^2) - z: how much Kelvin-Voigt damping (ratio z on the highest mode)
    shortens the stable step of symplectic Euler."""
    z = np.maximum(omega_tau_half, 0.0)
    return np.sqrt(1.0 + z * z) - z


def _relaxation_time(C, D):
    """(T,) tau = lambda_max(D) / lambda_max(C), s."""
    stiffness = np.linalg.eigvalsh(C).max(axis=1)
    return np.linalg.eigvalsh(0.5 * (D + np.swapaxes(D, 1, 2))).max(axis=1) / stiffness, stiffness


def _per_level(tree, values):
    return np.array([values[tree.tet_level == level].min() for level in range(tree.level_count)])


def stable_dt_per_level(tree, C, D, density):
    """(L,) limits with viscosity and (L,) without, s, for the tree's element order.

    C, D: (T, 6, 6) per tet; density: (T,) kg/m^3."""
    if tree.quadratic:
        return quadratic_dt_per_level(tree, C, D, density)
    return linear_dt_per_level(tree, C, D, density)


def linear_dt_per_level(tree, C, D, density):
    """CFL estimate per level: min over its tets of (h / c)(sqrt(1 + z^2) - z), h the smallest
    altitude, c = sqrt(lambda_max(C) / rho), z = c tau / h the viscous damping ratio of the
    highest mode with tau = lambda_max(D) / lambda_max(C)."""
    h = characteristic_lengths(tree)
    tau, stiffness = _relaxation_time(C, D)
    c = np.sqrt(stiffness / density)
    dt = h / c * _viscous_factor(c * tau / h)
    return _per_level(tree, dt), _per_level(tree, h / c)


def quadratic_dt_per_level(tree, C, D, density):
    """Rigorous bound per level: omega_max^2 <= max over tets of lambda_max(M_e^-1 K_e) (the
    element eigenvalue inequality, HRZ masses), dt = (2 / omega)(sqrt(1 + z^2) - z) with
    z = omega tau / 2. The 30x30 eigenproblem is solved once per distinct tet class (shape
    up to scale and translation, constants, density): a box body has a handful."""
    scale = np.cbrt(tree.tet_rest_volume)[:, None, None]
    key = np.concatenate([np.round(tree.tet_Dm_inv * scale, 10).reshape(len(scale), -1),
                          np.round(C.reshape(len(C), -1) / np.abs(C).max(), 12),
                          np.round(density / density.max(), 12)[:, None],
                          tree.tet_level[:, None]], axis=1)   # level: the volume scale
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    omega2 = shape.max_frequency_squared(tree.tet_Dm_inv[first], tree.tet_rest_volume[first], C[first],
                                         density[first])
    omega = np.sqrt(omega2)[inverse.reshape(-1)]
    tau, _ = _relaxation_time(C, D)
    elastic = 2.0 / omega
    return _per_level(tree, elastic * _viscous_factor(0.5 * omega * tau)), _per_level(tree, elastic)
