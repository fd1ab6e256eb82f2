"""Continuum mechanics shared by every element order (DESIGN.md 3): strain, stress, Voigt maps.

Symbols, once: X rest and x deformed positions; Dm = [X1-X0, X2-X0, X3-X0],
Ds likewise from x; F = Ds Dm^-1 (deformation gradient); E = (F^T F - I) / 2
(Green strain); Voigt vectors in the order (xx, yy, zz, yz, xz, xy) with
engineering shears; S = C e(E) + D e(dE/dt) (second Piola-Kirchhoff, StVK plus
Kelvin-Voigt viscosity); P = F S (first Piola-Kirchhoff); vertex forces
H = -V P Dm^-T on vertices 1..3, vertex 0 gets minus their sum.
"""
import numpy as np
import taichi as ti

# Below this singular value the StVK stress is replaced by a stable extrapolation:
# StVK's resistance to compression peaks at sigma = 1/sqrt(3) and falls to zero at 0.
SIGMA_MIN = 0.5773502691896258


@ti.func
def deformation_gradient(x0, x1, x2, x3, Dm_inv):
    Ds = ti.Matrix.cols([x1 - x0, x2 - x0, x3 - x0])
    return Ds @ Dm_inv


@ti.func
def strain_voigt(E):
    """Symmetric 3x3 tensor -> Voigt vector with engineering shears."""
    return ti.Vector([E[0, 0], E[1, 1], E[2, 2], 2.0 * E[1, 2], 2.0 * E[0, 2], 2.0 * E[0, 1]])


@ti.func
def stress_tensor(s):
    """Voigt stress vector -> symmetric 3x3 tensor."""
    return ti.Matrix([[s[0], s[5], s[4]], [s[5], s[1], s[3]], [s[4], s[3], s[2]]])


@ti.func
def green_strain(F):
    return 0.5 * (F.transpose() @ F - ti.Matrix.identity(float, 3))


@ti.func
def stvk_pk1(F, C):
    return F @ stress_tensor(C @ strain_voigt(green_strain(F)))


def takes_svd_path(F):
    """NumPy mirror of stable_pk1's branch test, for (..., 3, 3) arrays of F (tests, tools)."""
    J = np.linalg.det(F)
    half_trace = 0.5 * np.einsum("...ij,...ij->...", F, F)
    return ~((J > 0) & (J * J >= SIGMA_MIN ** 2 * half_trace ** 2))


@ti.func
def stable_pk1(F, C, stiffness):
    """StVK first Piola-Kirchhoff stress that stays restoring under collapse and inversion.

    Singular values below SIGMA_MIN are clamped before the StVK formula, and the
    missing part is added as a linear spring of modulus ``stiffness`` (Pa) on each
    clamped principal stretch, so the force keeps pushing an element back open
    (invertible-FEM style; a reflected F gets a negative last singular value).
    """
    P = ti.Matrix.zero(float, 3, 3)
    # Cheap test that no singular value is below SIGMA_MIN: with G = F^T F,
    # sigma_min^2 = det G / (lambda_mid lambda_max) >= det G / (tr G / 2)^2. When the bound
    # already clears SIGMA_MIN^2 the plain formula is exact; otherwise the SVD decides.
    J = F.determinant()
    half_trace = 0.5 * (F.transpose() @ F).trace()
    if J > 0.0 and J * J >= SIGMA_MIN * SIGMA_MIN * half_trace * half_trace:
        P = stvk_pk1(F, C)
    else:
        U, sig, V = ti.svd(F)
        # Taichi's svd returns proper rotations with the sign folded into sig[2].
        clamped = ti.Matrix.zero(float, 3, 3)
        extra = ti.Matrix.zero(float, 3, 3)
        for i in ti.static(range(3)):
            clamped[i, i] = ti.max(sig[i, i], SIGMA_MIN)
            extra[i, i] = stiffness * ti.min(sig[i, i] - SIGMA_MIN, 0.0)
        F_hat = U @ clamped @ V.transpose()
        P = stvk_pk1(F_hat, C) + U @ extra @ V.transpose()
    return P


@ti.func
def viscous_pk2(F, F_dot, D):
    """Kelvin-Voigt stress D : dE/dt with dE/dt = (F_dot^T F + F^T F_dot) / 2."""
    E_dot = 0.5 * (F_dot.transpose() @ F + F.transpose() @ F_dot)
    return stress_tensor(D @ strain_voigt(E_dot))
