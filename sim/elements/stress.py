"""Continuum mechanics shared by every element order (docs/method.md): strain, stress, Voigt maps.

Symbols, once: X rest and x deformed positions; Dm = [X1-X0, X2-X0, X3-X0],
Ds likewise from x; F = Ds Dm^-1 (deformation gradient); E = (F^T F - I) / 2
(Green strain); Voigt vectors in the order (xx, yy, zz, yz, xz, xy) with
engineering shears; S = C e(E) + D e(dE/dt) (second Piola-Kirchhoff, StVK plus
Kelvin-Voigt viscosity); P = F S (first Piola-Kirchhoff).

The ``ti.func``s here are straight-line code, so shared functions may inline them
(sim.backend.shared_func); ``jacobi_svd`` and ``stable_pk1`` branch and loop, and are shared
functions themselves.
"""
import numpy as np
import taichi as ti

from sim.backend import shared_func

# Below this singular value the StVK stress is replaced by a stable extrapolation:
# StVK's resistance to compression peaks at sigma = 1/sqrt(3) and falls to zero at 0.
SIGMA_MIN = 0.5773502691896258
# One-sided Jacobi sweeps of jacobi_svd: from V = I each sweep roughly squares the remaining
# non-orthogonality of F V's columns; 8 reach f64 round-off with a margin (tests/test_fem.py).
JACOBI_SWEEPS = 8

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


@ti.func
def viscous_pk2(F, F_dot, D):
    """Kelvin-Voigt stress D : dE/dt with dE/dt = (F_dot^T F + F^T F_dot) / 2."""
    E_dot = 0.5 * (F_dot.transpose() @ F + F.transpose() @ F_dot)
    return stress_tensor(D @ strain_voigt(E_dot))


def takes_svd_path(F):
    """NumPy mirror of stable_pk1's branch test, for (..., 3, 3) arrays of F (tests, tools)."""
    J = np.linalg.det(F)
    half_trace = 0.5 * np.einsum("...ij,...ij->...", F, F)
    return ~((J > 0) & (J * J >= SIGMA_MIN ** 2 * half_trace ** 2))


@ti.func
def _column(M, j: ti.template()):
    return ti.Vector([M[0, j], M[1, j], M[2, j]])


@ti.func
def _orthogonalize_columns(G, V, i: ti.template(), j: ti.template()):
    """The plane rotation of columns i and j of G that makes them orthogonal, applied to V too."""
    a = _column(G, i).norm_sqr()
    b = _column(G, j).norm_sqr()
    g2 = 2.0 * _column(G, i).dot(_column(G, j))
    h = b - a
    t = g2 / ti.max(ti.abs(h) + ti.sqrt(h * h + g2 * g2), 1e-30)   # tan of the angle; 0 when g2 is
    t = ti.select(h < 0.0, -t, t)
    c = 1.0 / ti.sqrt(1.0 + t * t)
    sn = c * t
    for k in ti.static(range(3)):
        gi, gj = G[k, i], G[k, j]
        G[k, i], G[k, j] = c * gi - sn * gj, sn * gi + c * gj
        vi, vj = V[k, i], V[k, j]
        V[k, i], V[k, j] = c * vi - sn * vj, sn * vi + c * vj
    return G, V


@ti.func
def _swap_columns(G, V, swap, i: ti.template(), j: ti.template()):
    """Where ``swap``: columns i and j exchanged and column j negated, so V stays a rotation."""
    for k in ti.static(range(3)):
        gi, gj, vi, vj = G[k, i], G[k, j], V[k, i], V[k, j]
        G[k, i], G[k, j] = ti.select(swap, gj, gi), ti.select(swap, -gi, gj)
        V[k, i], V[k, j] = ti.select(swap, vj, vi), ti.select(swap, -vi, vj)
    return G, V


def _jacobi_svd(F: "mat3") -> ("mat3", "vec3", "mat3"):
    """F = U diag(sig) V^T by one-sided Jacobi: G = F V / s (s the largest column norm of F, so
    nothing under- or overflows) has its columns made orthogonal by JACOBI_SWEEPS sweeps of
    plane rotations, applied to V (from I) as well; the smallest column goes last; then
    u0 = g0 / |g0|, u1 = the part of g1 normal to u0, normalised, u2 = u0 x u1, and
    sig_i = s u_i . g_i. U and V are proper rotations, sig_0, sig_1 >= 0, |sig_2| is the
    smallest and carries a reflection's sign. Where F has rank 1 or 0 the missing directions
    are any completing an orthonormal frame."""
    V = ti.Matrix.identity(float, 3)
    scale = ti.max(_column(F, 0).norm(), _column(F, 1).norm(), _column(F, 2).norm())
    G = F / ti.max(scale, 1e-30)
    for _ in range(JACOBI_SWEEPS):
        G, V = _orthogonalize_columns(G, V, 0, 1)
        G, V = _orthogonalize_columns(G, V, 0, 2)
        G, V = _orthogonalize_columns(G, V, 1, 2)
    G, V = _swap_columns(G, V, _column(G, 0).norm_sqr() < _column(G, 2).norm_sqr(), 0, 2)
    G, V = _swap_columns(G, V, _column(G, 1).norm_sqr() < _column(G, 2).norm_sqr(), 1, 2)
    g0, g1, g2 = _column(G, 0), _column(G, 1), _column(G, 2)
    n0 = g0.norm()
    u0 = ti.select(n0 > 1e-30, g0 / ti.max(n0, 1e-30), ti.Vector([1.0, 0.0, 0.0]))
    w = g1 - u0.dot(g1) * u0
    helper = ti.select(ti.abs(u0[0]) < 0.9, ti.Vector([1.0, 0.0, 0.0]), ti.Vector([0.0, 1.0, 0.0]))
    w = ti.select(w.norm() > 1e-30, w, helper - u0.dot(helper) * u0)
    u1 = w / w.norm()
    u2 = u0.cross(u1)
    U = ti.Matrix.cols([u0, u1, u2])
    return U, scale * ti.Vector([u0.dot(g0), u1.dot(g1), u2.dot(g2)]), V


jacobi_svd = shared_func(_jacobi_svd)


def _stable_pk1(F: "mat3", C: "mat6", stiffness: float) -> "mat3":
    """StVK first Piola-Kirchhoff stress that stays restoring under collapse and inversion,
    and torque-free (P F^T symmetric) for any C.

    Plain StVK, F S(E(F)), unless some singular value of F is below SIGMA_MIN. Then, with
    F = U Sigma V^T (jacobi_svd: U, V proper rotations, a reflection's sign in sigma_2):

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

    Where the SVD finds every singular value at or above SIGMA_MIN, P is plain StVK at F.
    """
    F_eval = F
    clamped = 0
    U, s, V = ti.Matrix.identity(float, 3), ti.Vector.zero(float, 3), ti.Matrix.identity(float, 3)
    # Cheap test that no singular value is below SIGMA_MIN: with G = F^T F,
    # sigma_min^2 = det G / (lambda_mid lambda_max) >= det G / (tr G / 2)^2.
    J = F.determinant()
    half_trace = 0.5 * (F.transpose() @ F).trace()
    if not (J > 0.0 and J * J >= SIGMA_MIN * SIGMA_MIN * half_trace * half_trace):
        U, s, V = jacobi_svd(F)
        if s[2] < SIGMA_MIN:   # the smallest, signed
            clamped = 1
            F_eval = U @ ti.Matrix([[ti.max(s[0], SIGMA_MIN), 0.0, 0.0], [0.0, ti.max(s[1], SIGMA_MIN), 0.0],
                                    [0.0, 0.0, ti.max(s[2], SIGMA_MIN)]]) @ V.transpose()
    P = stvk_pk1(F_eval, C)
    if clamped:
        M = U.transpose() @ P @ V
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


stable_pk1 = shared_func(_stable_pk1)
