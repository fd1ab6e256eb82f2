"""The one conversion point for material constants: everything becomes 6x6 Voigt matrices.

Voigt order (xx, yy, zz, yz, xz, xy) with engineering shear strains
(gamma_yz = 2 E_yz), so stress_voigt = C @ strain_voigt with C symmetric
positive definite. Kernels only ever see C (and the viscosity D, same convention).
"""
from dataclasses import dataclass

import numpy as np


class MaterialError(ValueError):
    """Material constants that are not physical; the message names the field."""


def _numbers(**values):
    """Raise MaterialError unless every value is a finite real number."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise MaterialError(f"{name} must be a number, got {value!r}")
        if not np.isfinite(value):
            raise MaterialError(f"{name} must be finite, got {value}")


def isotropic_stiffness(E, nu):
    """6x6 Voigt stiffness of an isotropic material. E: Young's modulus, Pa; nu in (-1, 0.5)."""
    _numbers(E=E, nu=nu)
    if not E > 0:
        raise MaterialError(f"E must be positive (Pa), got {E}")
    if not -1.0 < nu < 0.5:
        raise MaterialError(f"nu must lie in (-1, 0.5), got {nu}")
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    C = np.zeros((6, 6))
    C[:3, :3] = lam
    C[[0, 1, 2], [0, 1, 2]] = lam + 2 * mu
    C[[3, 4, 5], [3, 4, 5]] = mu
    return C


def orthotropic_stiffness(Ex, Ey, Ez, nu_xy, nu_yz, nu_xz, G_yz, G_xz, G_xy):
    """6x6 Voigt stiffness from engineering constants in the material frame.

    Moduli in Pa; nu_ij is the contraction along j under a pull along i
    (so nu_yx = nu_xy Ey / Ex). Raises MaterialError when not positive definite.
    """
    _numbers(Ex=Ex, Ey=Ey, Ez=Ez, nu_xy=nu_xy, nu_yz=nu_yz, nu_xz=nu_xz, G_yz=G_yz, G_xz=G_xz, G_xy=G_xy)
    for name, value in dict(Ex=Ex, Ey=Ey, Ez=Ez, G_yz=G_yz, G_xz=G_xz, G_xy=G_xy).items():
        if not value > 0:
            raise MaterialError(f"{name} must be positive (Pa), got {value}")
    S = np.zeros((6, 6))  # compliance
    S[0, 0], S[1, 1], S[2, 2] = 1 / Ex, 1 / Ey, 1 / Ez
    S[0, 1] = S[1, 0] = -nu_xy / Ex
    S[1, 2] = S[2, 1] = -nu_yz / Ey
    S[0, 2] = S[2, 0] = -nu_xz / Ex
    S[3, 3], S[4, 4], S[5, 5] = 1 / G_yz, 1 / G_xz, 1 / G_xy
    if np.linalg.eigvalsh(S).min() <= 0:
        raise MaterialError("orthotropic constants are not positive definite (Poisson ratios too large)")
    return np.linalg.inv(S)


def voigt_rotation(R):
    """6x6 matrix T with stress_voigt' = T stress_voigt for a frame rotation R (3x3).

    The matching strain map (engineering shear) is inv(T).T, so C' = T C T^T.
    """
    R = np.asarray(R, dtype=np.float64)
    pairs = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    T = np.zeros((6, 6))
    for I, (i, j) in enumerate(pairs):
        for J, (k, l) in enumerate(pairs):
            if k == l:
                T[I, J] = R[i, k] * R[j, l]
            else:  # symmetric stress: sigma_kl and sigma_lk share one Voigt slot
                T[I, J] = R[i, k] * R[j, l] + R[i, l] * R[j, k]
    return T


def rotate_stiffness(C, R):
    """Stiffness of the material whose frame is rotated by R: C'_ijkl = R_ia R_jb R_kc R_ld C_abcd."""
    T = voigt_rotation(R)
    return T @ np.asarray(C, dtype=np.float64) @ T.T


def rotation_matrix(axis, angle_degrees):
    """3x3 rotation about ``axis`` ('x', 'y', 'z' or a 3-vector) by an angle in degrees."""
    if isinstance(axis, str):
        if axis not in ("x", "y", "z"):
            raise MaterialError(f"axis must be 'x', 'y', 'z' or a 3-vector, got {axis!r}")
        axis = np.eye(3)["xyz".index(axis)]
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    a = np.radians(angle_degrees)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def isotropic_viscosity(shear_viscosity, bulk_viscosity=0.0):
    """6x6 Voigt viscosity D (Pa s) with S_v = D dE/dt, same form as an isotropic C."""
    _numbers(shear_viscosity=shear_viscosity, bulk_viscosity=bulk_viscosity)
    if shear_viscosity < 0 or bulk_viscosity < 0:
        raise MaterialError("viscosities must be non-negative (Pa s)")
    D = np.zeros((6, 6))
    D[:3, :3] = bulk_viscosity - 2.0 * shear_viscosity / 3.0
    D[[0, 1, 2], [0, 1, 2]] += 2.0 * shear_viscosity
    D[[3, 4, 5], [3, 4, 5]] = shear_viscosity
    return D


def check_stiffness(C, name="C"):
    """Raise MaterialError unless C is a symmetric positive-definite 6x6 matrix."""
    C = np.asarray(C, dtype=np.float64)
    if C.shape != (6, 6):
        raise MaterialError(f"{name} must be 6x6, got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise MaterialError(f"{name} contains NaN or infinity")
    scale = np.abs(C).max()
    if not np.allclose(C, C.T, rtol=0, atol=1e-9 * scale):
        raise MaterialError(f"{name} is not symmetric")
    if np.linalg.eigvalsh(C).min() <= 1e-12 * scale:
        raise MaterialError(f"{name} is not positive definite (smallest eigenvalue {np.linalg.eigvalsh(C).min():.3g})")
    return C


@dataclass(frozen=True)
class Material:
    """A linear-elastic (StVK) material with Kelvin-Voigt viscosity.

    C: (6, 6) Voigt stiffness, Pa; density: kg/m^3; D: (6, 6) Voigt viscosity, Pa s;
    name: shown when colouring by material.
    """
    C: np.ndarray
    density: float
    D: np.ndarray
    name: str = "material"

    def __post_init__(self):
        check_stiffness(self.C, f"material {self.name!r} C")
        if not self.density > 0:
            raise MaterialError(f"material {self.name!r} density must be positive (kg/m^3), got {self.density}")
        D = np.asarray(self.D, dtype=np.float64)
        if D.shape != (6, 6) or np.linalg.eigvalsh(0.5 * (D + D.T)).min() < -1e-12 * max(np.abs(D).max(), 1):
            raise MaterialError(f"material {self.name!r} D must be a symmetric positive semi-definite 6x6")

    def max_wave_speed(self):
        """Largest elastic wave speed sqrt(lambda_max(C) / rho), m/s (bounds the P-wave speed)."""
        return float(np.sqrt(np.linalg.eigvalsh(self.C).max() / self.density))


def _default_viscosity(C, damping_time):
    """Stiffness-proportional damping D = damping_time * C (s * Pa = Pa s)."""
    _numbers(damping_time=damping_time)
    if damping_time < 0:
        raise MaterialError(f"damping_time must be non-negative (s), got {damping_time}")
    return damping_time * np.asarray(C)


def isotropic(E, nu, density, shear_viscosity=0.0, bulk_viscosity=0.0, name="isotropic"):
    """Isotropic material. E: Pa; nu in (-1, 0.5); density: kg/m^3;
    shear_viscosity, bulk_viscosity: Pa s, the isotropic viscous stress (0 = purely elastic)."""
    _numbers(density=density)
    return Material(isotropic_stiffness(E, nu), float(density),
                    isotropic_viscosity(shear_viscosity, bulk_viscosity), name)


def orthotropic(Ex, Ey, Ez, nu_xy, nu_yz, nu_xz, G_yz, G_xz, G_xy, density, damping_time=0.0,
                name="orthotropic"):
    """Orthotropic material in its own frame (see orthotropic_stiffness)."""
    C = orthotropic_stiffness(Ex, Ey, Ez, nu_xy, nu_yz, nu_xz, G_yz, G_xz, G_xy)
    _numbers(density=density)
    return Material(C, float(density), _default_viscosity(C, damping_time), name)


def anisotropic(C, density, damping_time=0.0, name="anisotropic"):
    """Any symmetric positive-definite 6x6 Voigt stiffness (Pa)."""
    C = check_stiffness(C, f"material {name!r} C")
    _numbers(density=density)
    return Material(C, float(density), _default_viscosity(C, damping_time), name)


def rotated(material, axis, angle_degrees):
    """The same material with its frame rotated about ``axis`` by ``angle_degrees``."""
    _numbers(angle_degrees=angle_degrees)
    R = rotation_matrix(axis, angle_degrees)
    return Material(rotate_stiffness(material.C, R), material.density, rotate_stiffness(material.D, R),
                    f"{material.name} rotated {angle_degrees:g} deg about {axis}")
