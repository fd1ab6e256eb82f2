"""St. Venant-Kirchhoff element math over many tetrahedra at once, float64 NumPy.

Symbols (DESIGN.md 3), per element e:
  G (E, 4, 3)  gradients of the 4 linear shape functions, so F = sum_a x_a (x) G_a,
               i.e. F = Ds Dm^-1 (G_1..G_3 are the rows of Dm^-1, G_0 = -their sum);
  F (E, 3, 3)  deformation gradient;  E = (F^T F - I) / 2 Green strain;
  Ev (E, 6)    E in Voigt order (xx, yy, zz, yz, xz, xy), engineering shears (2 E_yz ...);
  Sv (E, 6)    second Piola-Kirchhoff stress S = C : E in Voigt order (true components);
  P (E, 3, 3)  first Piola-Kirchhoff stress F S;  V (E,) rest volume.
Energy density psi = Ev . C Ev / 2; its gradient with respect to vertex a is V P G_a.
"""
import numpy as np

# The Voigt maps are used as fem.* by the solver and the tests.
from precompute.voigt import VOIGT_PAIRS, tensor_from_voigt, voigt_from_tensor  # noqa: F401


def shape_gradients(rest):
    """G (E, 4, 3) and rest volumes V (E,) of tets with rest corners ``rest`` (E, 4, 3)."""
    Dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0], rest[:, 3] - rest[:, 0]], axis=2)
    volume = np.linalg.det(Dm) / 6.0
    if not np.all(volume > 0):
        raise ValueError(f"precompute: {int(np.sum(~(volume > 0)))} sub-problem tetrahedra are flat or inverted")
    Dm_inv = np.linalg.inv(Dm)
    G = np.concatenate([-Dm_inv.sum(axis=1, keepdims=True), Dm_inv], axis=1)
    return G, volume


def deformation_gradient(x, G):
    """F (E, 3, 3) from deformed corners x (E, 4, 3)."""
    return np.swapaxes(x, 1, 2) @ G


def determinant(F):
    """det F (E,) of (E, 3, 3) matrices, written out (much faster than a batched LU for 3x3)."""
    return (F[:, 0, 0] * (F[:, 1, 1] * F[:, 2, 2] - F[:, 1, 2] * F[:, 2, 1])
            - F[:, 0, 1] * (F[:, 1, 0] * F[:, 2, 2] - F[:, 1, 2] * F[:, 2, 0])
            + F[:, 0, 2] * (F[:, 1, 0] * F[:, 2, 1] - F[:, 1, 1] * F[:, 2, 0]))


def green_strain_voigt(F):
    """Ev (E, 6): Green strain of F in Voigt order with engineering shears."""
    E = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(3))
    return voigt_from_tensor(E, engineering=True)


def strain_matrix(F, G):
    """B (E, 6, 12) with dEv = B dx, dx ordered (vertex, component): the linearised Green strain."""
    J, N = VOIGT_PAIRS[:, 0], VOIGT_PAIRS[:, 1]
    # B[e, I, b, k] = F[e, k, J[I]] G[e, b, N[I]] (+ the same with J and N swapped for a shear)
    FJ = np.swapaxes(F[:, :, J], 1, 2)[:, :, None, :]  # (E, 6, 1, 3)
    GN = np.swapaxes(G[:, :, N], 1, 2)[:, :, :, None]  # (E, 6, 4, 1)
    B = FJ * GN
    FN = np.swapaxes(F[:, :, N[3:]], 1, 2)[:, :, None, :]
    GJ = np.swapaxes(G[:, :, J[3:]], 1, 2)[:, :, :, None]
    B[:, 3:] += FN * GJ  # engineering shear: both (j, n) and (n, j) contribute
    return B.reshape(len(F), 6, 12)


def element_energy(x, G, volume, C):
    """Energy (E,), F and Sv for deformed corners x (E, 4, 3); C: (E, 6, 6) Voigt stiffness."""
    F = deformation_gradient(x, G)
    Ev = green_strain_voigt(F)
    Sv = (C @ Ev[:, :, None])[:, :, 0]
    return 0.5 * volume * np.einsum("ei,ei->e", Ev, Sv), F, Sv


def element_state(x, G, volume, C):
    """Energy (E,), gradient (E, 12) ordered (vertex, component), F, P and Sv for corners x (E, 4, 3)."""
    energy, F, Sv = element_energy(x, G, volume, C)
    P = F @ tensor_from_voigt(Sv)
    gradient = volume[:, None, None] * (G @ np.swapaxes(P, 1, 2))  # dW/dx_a = V P G_a
    return energy, gradient.reshape(len(F), 12), F, P, Sv


def element_hessian(F, G, volume, C, Sv):
    """(E, 12, 12) tangent stiffness V (B^T C B + (G S G^T) (x) I3) of StVK elements."""
    B = strain_matrix(F, G)
    hessian = np.swapaxes(B, 1, 2) @ (C @ B)
    GSG = G @ tensor_from_voigt(Sv) @ np.swapaxes(G, 1, 2)  # (E, 4, 4)
    view = hessian.reshape(len(G), 4, 3, 4, 3)
    for i in range(3):
        view[:, :, i, :, i] += GSG
    return volume[:, None, None] * hessian
