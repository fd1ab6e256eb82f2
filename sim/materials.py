"""The one conversion point for material constants: everything becomes 6x6 Voigt matrices.

Voigt order (xx, yy, zz, yz, xz, xy) with engineering shear strains
(gamma_yz = 2 E_yz), so stress_voigt = C @ strain_voigt with C symmetric
positive definite. Kernels only ever see C (and the viscosity D, same convention).
The Voigt algebra itself (rotations, the SPD check) lives in precompute/voigt.py.
"""
from dataclasses import dataclass

import numpy as np

# voigt_rotation is re-exported: scene files and tests use the material helpers from here.
from precompute.voigt import NotSPDError, check_spd, rotate_stiffness, voigt_rotation  # noqa: F401


class MaterialError(ValueError):
    """Material constants that are not physical; the message names the field."""


def _numbers(**values):
    """Raise MaterialError unless every value is a finite real number."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise MaterialError(f"{name} must be a number, got {value!r}")
        if not np.isfinite(value):
            raise MaterialError(f"{name} must be finite, got {value}")


# Physical ranges: finite values outside them are typos or unit mistakes, and would make a run
# that never ends (E = 1e300 Pa: a stable time step of 1e-150 s) or a meaningless one.
PHYSICAL_E = (1.0, 1.0e13)          # Pa: softer than any gel (1e3) .. stiffer than diamond (1.2e12)
PHYSICAL_STIFFNESS_MAX = 1.0e16     # Pa, largest eigenvalue of C (diamond-stiff and nearly incompressible)
PHYSICAL_DENSITY = (0.1, 1.0e5)     # kg/m^3: below aerogel (1) .. above osmium (22,590)
PHYSICAL_VISCOSITY_MAX = 1.0e12     # Pa s, largest eigenvalue of D (pitch 1e8, glass near its softening point 1e12)


def isotropic_stiffness(E, nu):
    """6x6 Voigt stiffness of an isotropic material. E: Young's modulus, Pa; nu in (-1, 0.5)."""
    _numbers(E=E, nu=nu)
    if not E > 0:
        raise MaterialError(f"E must be positive (Pa), got {E}")
    if not PHYSICAL_E[0] <= E <= PHYSICAL_E[1]:
        raise MaterialError(f"E = {E:g} Pa lies outside the physical range {PHYSICAL_E[0]:g} .. {PHYSICAL_E[1]:g} Pa "
                            f"(gel 1e3, rubber 1e6, steel 2e11): give E in Pa")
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
    try:
        check_spd(S)
    except NotSPDError:
        raise MaterialError("orthotropic constants are not positive definite (Poisson ratios too large)") from None
    return np.linalg.inv(S)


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
    """C as a float64 array; MaterialError unless it is a symmetric positive-definite 6x6 matrix."""
    C = np.asarray(C, dtype=np.float64)
    if C.shape != (6, 6):
        raise MaterialError(f"{name} must be 6x6, got shape {C.shape}")
    try:
        return check_spd(C)
    except NotSPDError as error:
        raise MaterialError(f"{name} {error}") from None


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
        if not PHYSICAL_DENSITY[0] <= self.density <= PHYSICAL_DENSITY[1]:
            raise MaterialError(f"material {self.name!r} density = {self.density:g} kg/m^3 lies outside the physical "
                                f"range {PHYSICAL_DENSITY[0]:g} .. {PHYSICAL_DENSITY[1]:g} kg/m^3 (water 1000, "
                                f"steel 7850): give it in kg/m^3")
        stiffest = float(np.linalg.eigvalsh(np.asarray(self.C, dtype=np.float64)).max())
        if stiffest > PHYSICAL_STIFFNESS_MAX:
            raise MaterialError(f"material {self.name!r} C: largest stiffness {stiffest:g} Pa is above the physical "
                                f"{PHYSICAL_STIFFNESS_MAX:g} Pa: give C in Pa")
        D = np.asarray(self.D, dtype=np.float64)
        if D.shape != (6, 6):
            raise MaterialError(f"material {self.name!r} D must be a symmetric positive semi-definite 6x6, "
                                f"got shape {D.shape}")
        try:
            check_spd(D, semi=True)
        except NotSPDError as error:
            raise MaterialError(f"material {self.name!r} D {error}") from None
        if not np.all(np.isfinite(D)) or np.linalg.eigvalsh(D).max() > PHYSICAL_VISCOSITY_MAX:
            raise MaterialError(f"material {self.name!r} viscosity: largest {np.abs(D).max():g} Pa s is above the "
                                f"physical {PHYSICAL_VISCOSITY_MAX:g} Pa s (rubber about 1-10): give it in Pa s")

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
