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


# One-sided Jacobi sweeps that polish ti.svd in stable_pk1's clamped branch. Taichi's f64
# SVD leaves U^T F V off-diagonal by up to ~1e-8 |F|, and by up to ~1e-3 |F| when F is
# near rank 1 (measured); each sweep squares the remaining relative error (measured:
# two sweeps reach round-off from a 0.1 rad error, a third is margin).
POLISH_SWEEPS = 3


@ti.func
def _polished_svd(F, U0, V0):
    """F = U diag(sig) V^T to round-off, from ti.svd's (U0, V0): the columns of G = F V0 / s
    (s = |F V0 e0| ~ sigma_0, so nothing under- or overflows) are made orthogonal by
    POLISH_SWEEPS sweeps of plane rotations applied to V as well (one-sided Jacobi); then
    u0 = g0 / |g0|, u1 = the part of g1 normal to u0, normalised, u2 = u0 x u1,
    sig_i = s u_i . g_i (U0's columns stand in for a zero g0 or g1: F = 0, or of rank 1).
    U, V are proper rotations, sig_0, sig_1 >= 0 and a reflection's sign is in sig_2, as
    ti.svd's; the off-diagonal u_i . g_j are round-off of |g_j|."""
    V = V0
    G = F @ V
    scale = ti.sqrt(G[0, 0] * G[0, 0] + G[1, 0] * G[1, 0] + G[2, 0] * G[2, 0])
    G /= ti.max(scale, 1e-30)
    for _ in ti.static(range(POLISH_SWEEPS)):
        for i, j in ti.static([(0, 1), (0, 2), (1, 2)]):
            a = G[0, i] * G[0, i] + G[1, i] * G[1, i] + G[2, i] * G[2, i]
            b = G[0, j] * G[0, j] + G[1, j] * G[1, j] + G[2, j] * G[2, j]
            g2 = 2.0 * (G[0, i] * G[0, j] + G[1, i] * G[1, j] + G[2, i] * G[2, j])
            if g2 != 0.0:
                h = b - a
                t = g2 / (ti.abs(h) + ti.sqrt(h * h + g2 * g2))  # tan of the angle that zeroes g_i . g_j
                if h < 0.0:
                    t = -t
                c = 1.0 / ti.sqrt(1.0 + t * t)
                sn = c * t
                for k in ti.static(range(3)):
                    gi, gj = G[k, i], G[k, j]
                    G[k, i], G[k, j] = c * gi - sn * gj, sn * gi + c * gj
                    vi, vj = V[k, i], V[k, j]
                    V[k, i], V[k, j] = c * vi - sn * vj, sn * vi + c * vj
    g0 = ti.Vector([G[0, 0], G[1, 0], G[2, 0]])
    g1 = ti.Vector([G[0, 1], G[1, 1], G[2, 1]])
    g2v = ti.Vector([G[0, 2], G[1, 2], G[2, 2]])
    u0 = ti.Vector([U0[0, 0], U0[1, 0], U0[2, 0]])
    if g0.norm() > 1e-30:
        u0 = g0 / g0.norm()
    w = g1 - u0.dot(g1) * u0
    if w.norm() <= 1e-30:
        w1 = ti.Vector([U0[0, 1], U0[1, 1], U0[2, 1]])
        w = w1 - u0.dot(w1) * u0
    u1 = w / w.norm()
    u2 = u0.cross(u1)
    U = ti.Matrix.cols([u0, u1, u2])
    sig = ti.Vector([scale * u0.dot(g0), scale * u1.dot(g1), scale * u2.dot(g2v)])
    return U, sig, V


@ti.func
def stable_pk1(F, C, stiffness):
    """StVK first Piola-Kirchhoff stress that stays restoring under collapse and inversion,
    and torque-free (P F^T symmetric) for any C.

    Plain StVK, F S(E(F)), unless some singular value of F is below SIGMA_MIN. Then, with
    F = U Sigma V^T (U, V proper rotations, a reflection's sign in sigma_2; ti.svd polished
    to round-off by _polished_svd):

    1. Clamp (invertible-FEM style): F_hat = U Sigma_hat V^T, sigma_hat_i = max(sigma_i,
       SIGMA_MIN); in the singular frames M = U^T stvk_pk1(F_hat) V + diag(k min(sigma_i -
       SIGMA_MIN, 0)), k = ``stiffness`` (Pa): StVK at the clamped stretches plus a linear
       spring on each clamped principal stretch, which keeps pushing the element open.
    2. Remove the torque. The element forces' net torque is the skew part of
       P F^T = U (M Sigma) U^T, so M Sigma must be symmetric: M_ij sigma_j = M_ji sigma_i
       for i < j. The spring is diagonal, so torque-free; StVK at F_hat gives
       M = Sigma_hat V^T S V, and M Sigma is symmetric when V^T S V is diagonal (isotropic
       C) or nothing is clamped, not otherwise. Each off-diagonal pair is replaced by its
       orthogonal projection onto the line through (sigma_i, sigma_j):
           (M'_ij, M'_ji) = c (sigma_i, sigma_j),  c = (M_ij sigma_i + M_ji sigma_j) / (sigma_i^2 + sigma_j^2),
       evaluated with both sigmas divided by max(|sigma_i|, |sigma_j|), so no small singular
       value is a divisor alone and |(M'_ij, M'_ji)| <= |(M_ij, M_ji)|; a pair of zero
       singular values is torque-free as it is. P = U M' V^T is the Frobenius-nearest
       stress to the clamped one with P F^T symmetric, so this step does not depend on the
       choice of U, V where singular values repeat (the clamp itself does where a
       reflected pair sigma_1 = -sigma_2 is clamped), is continuous in F where rank F >= 2,
       and changes nothing where the clamped stress is already torque-free (the clamp's
       onset, isotropic C). The diagonal M_ii, the work along each principal stretch, is
       untouched: the restoring force is unchanged.

    SVD branch with nothing clamped (by ti.svd's sigma): P = stvk_pk1(U Sigma V^T) from
    ti.svd unpolished, bit for bit as before; it differs from stvk_pk1(F) by ti.svd's error.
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
        # Taichi's svd returns proper rotations with the sign folded into sig[2], and
        # sorts |sig| descending, so sig[2, 2] is the smallest signed singular value.
        if sig[2, 2] >= SIGMA_MIN:
            clamped = ti.Matrix.zero(float, 3, 3)
            extra = ti.Matrix.zero(float, 3, 3)
            for i in ti.static(range(3)):
                clamped[i, i] = ti.max(sig[i, i], SIGMA_MIN)
                extra[i, i] = stiffness * ti.min(sig[i, i] - SIGMA_MIN, 0.0)
            P = stvk_pk1(U @ clamped @ V.transpose(), C) + U @ extra @ V.transpose()
        else:
            U, s, V = _polished_svd(F, U, V)
            clamped = ti.Matrix.zero(float, 3, 3)
            for i in ti.static(range(3)):
                clamped[i, i] = ti.max(s[i], SIGMA_MIN)
            M = U.transpose() @ stvk_pk1(U @ clamped @ V.transpose(), C) @ V
            for i in ti.static(range(3)):
                M[i, i] += stiffness * ti.min(s[i] - SIGMA_MIN, 0.0)
            for i, j in ti.static([(0, 1), (0, 2), (1, 2)]):
                r = ti.max(ti.abs(s[i]), ti.abs(s[j]))
                if r > 0.0:
                    a, b = s[i] / r, s[j] / r
                    c = (M[i, j] * a + M[j, i] * b) / (a * a + b * b)
                    M[i, j], M[j, i] = c * a, c * b
            P = U @ M @ V.transpose()
    return P


@ti.func
def viscous_pk2(F, F_dot, D):
    """Kelvin-Voigt stress D : dE/dt with dE/dt = (F_dot^T F + F^T F_dot) / 2."""
    E_dot = 0.5 * (F_dot.transpose() @ F + F.transpose() @ F_dot)
    return stress_tensor(D @ strain_voigt(E_dot))
