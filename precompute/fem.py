"""St. Venant-Kirchhoff element math over many tetrahedra at once, float64 NumPy, for both
element orders (docs/method.md).

Symbols, per element e and quadrature point q (linear tets: n = 4 nodes, Q = 1 point;
quadratic tets: n = 10, Q = 4, see hierarchy.shape.quadrature):
  G (E, Q, n, 3)  shape-function gradients at the points, so F_q = sum_a x_a (x) G_qa;
  w (E, Q)        quadrature weights, m^3 (sum_q w = the rest volume);
  F (E, Q, 3, 3)  deformation gradient;  E = (F^T F - I) / 2 Green strain;
  Ev (E, Q, 6)    E in Voigt order (xx, yy, zz, yz, xz, xy), engineering shears (2 E_yz ...);
  Sv (E, Q, 6)    second Piola-Kirchhoff stress S = C : E in Voigt order (true components);
  P (E, Q, 3, 3)  first Piola-Kirchhoff stress F S.
Energy sum_q w_q Ev.C Ev / 2; its gradient with respect to node a is sum_q w_q P_q G_qa.
"""
import numpy as np

# The Voigt maps are used as fem.* by the solver and the tests.
from precompute.voigt import VOIGT_PAIRS, tensor_from_voigt, voigt_from_tensor  # noqa: F401


def deformation_gradient(x, G):
    """F (E, Q, 3, 3) from deformed nodes x (E, n, 3)."""
    return np.swapaxes(x, 1, 2)[:, None] @ G  # matmul: einsum is 10x slower here


def determinant(F):
    """det F (...) of (..., 3, 3) matrices, written out (much faster than a batched LU for 3x3)."""
    return (F[..., 0, 0] * (F[..., 1, 1] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 1])
            - F[..., 0, 1] * (F[..., 1, 0] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 0])
            + F[..., 0, 2] * (F[..., 1, 0] * F[..., 2, 1] - F[..., 1, 1] * F[..., 2, 0]))


def green_strain_voigt(F):
    """Ev (..., 6): Green strain of F (..., 3, 3) in Voigt order with engineering shears."""
    E = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
    return voigt_from_tensor(E, engineering=True)


def strain_matrix(F, G):
    """B (..., 6, 3n) with dEv = B dx, dx ordered (node, component): the linearised Green
    strain at F (..., 3, 3) for shape gradients G (..., n, 3)."""
    J, N = VOIGT_PAIRS[:, 0], VOIGT_PAIRS[:, 1]
    # B[I, b, k] = F[k, J[I]] G[b, N[I]] (+ the same with J and N swapped for a shear)
    FJ = np.swapaxes(F[..., :, J], -1, -2)[..., :, None, :]   # (..., 6, 1, 3)
    GN = np.swapaxes(G[..., :, N], -1, -2)[..., :, :, None]   # (..., 6, n, 1)
    B = FJ * GN
    FN = np.swapaxes(F[..., :, N[3:]], -1, -2)[..., :, None, :]
    GJ = np.swapaxes(G[..., :, J[3:]], -1, -2)[..., :, :, None]
    B[..., 3:, :, :] += FN * GJ  # engineering shear: both (j, n) and (n, j) contribute
    return B.reshape(*B.shape[:-2], -1)


def element_energy(x, G, w, C):
    """Energy (E,), F and Sv (E, Q, 6) for deformed nodes x (E, n, 3); C: (E, 6, 6) Voigt stiffness."""
    F = deformation_gradient(x, G)
    Ev = green_strain_voigt(F)
    Sv = (C[:, None] @ Ev[..., None])[..., 0]
    return 0.5 * np.sum(w * np.sum(Ev * Sv, axis=-1), axis=1), F, Sv


def element_state(x, G, w, C):
    """Energy (E,), gradient (E, 3n) ordered (node, component), F, P and Sv for nodes x (E, n, 3)."""
    energy, F, Sv = element_energy(x, G, w, C)
    P = F @ tensor_from_voigt(Sv)
    gradient = _quadrature_product(w[..., None, None] * G, np.swapaxes(P, -1, -2))  # sum_q w_q P_q G_qa
    return energy, gradient.reshape(len(x), -1), F, P, Sv


def element_hessian(F, G, w, C, Sv):
    """(E, 3n, 3n) tangent stiffness sum_q w_q (B^T C B + (G S G^T) (x) I3) of StVK elements."""
    E, Q, n = G.shape[:3]
    B = strain_matrix(F, G)                                   # (E, Q, 6, 3n)
    hessian = _quadrature_product(np.swapaxes(B, -1, -2), w[..., None, None] * (C[:, None] @ B))
    GS = G @ (w[..., None, None] * tensor_from_voigt(Sv))
    GSG = _quadrature_product(GS, np.swapaxes(G, -1, -2))  # (E, n, n)
    view = hessian.reshape(E, n, 3, n, 3)
    for i in range(3):
        view[:, :, i, :, i] += GSG
    return hessian



def _quadrature_product(A, B):
    """sum_q A[e, q] @ B[e, q] for A (E, Q, a, k), B (E, Q, k, b): one matmul over (q, k)."""
    E, Q, a, k = A.shape
    return np.swapaxes(A, 1, 2).reshape(E, a, Q * k) @ B.reshape(E, Q * k, B.shape[-1])
