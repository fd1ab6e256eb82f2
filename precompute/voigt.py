"""Voigt algebra shared by ``sim`` and ``precompute`` (NumPy only): tensor <-> Voigt maps, frame
rotations of 6x6 matrices, and the one symmetric positive-(semi-)definite check.

Voigt order (xx, yy, zz, yz, xz, xy) with engineering shear strains (gamma_yz = 2 E_yz), so
stress_voigt = C @ strain_voigt with C symmetric positive definite (docs/method.md).
"""
import numpy as np

# Voigt slot -> tensor index pair (i, j); slots 3..5 are the shears.
VOIGT_PAIRS = np.array([[0, 0], [1, 1], [2, 2], [1, 2], [0, 2], [0, 1]])

# Relative tolerance of every symmetry and definiteness check, as a fraction of the matrix's
# largest entry. About the float32 rounding of one row of C e (6 terms x epsilon 1.2e-7): a
# defect below it cannot be seen by the kernels, which run in float32 by default. Float64
# roundoff stays well below it: the largest measured over all scenes and tests is an asymmetry
# of 5e-10 in a coarse D homogenized from a singular fine D (its solve is regularised by 1e-8 C).
# The smallest eigenvalue of a valid input measured there is 5e-4 of the largest entry.
SPD_TOL = 1e-6


class NotSPDError(ValueError):
    """A matrix that is not symmetric positive (semi-)definite. The message says what failed,
    phrased to follow the matrix's name ("is not symmetric (asymmetry ...)"); index: its place
    in the stack checked (None for a single matrix)."""

    def __init__(self, message, index=None):
        super().__init__(message)
        self.index = index


def check_spd(M, semi=False):
    """M as float64 after checking it: a square (n, n) matrix or a stack (k, n, n) of them, each
    finite, symmetric and positive definite (positive semi-definite when ``semi``) to SPD_TOL
    relative to its largest entry. Raises NotSPDError for the first matrix that is not."""
    M = np.asarray(M, dtype=np.float64)
    if M.ndim not in (2, 3) or M.shape[-1] != M.shape[-2]:
        raise NotSPDError(f"must be a square matrix or a stack of them, got shape {M.shape}")
    stack = M.reshape(-1, *M.shape[-2:])
    finite = np.isfinite(stack).all(axis=(1, 2))
    stack = np.where(finite[:, None, None], stack, 0.0)  # eigvalsh cannot take NaN
    transpose = np.swapaxes(stack, 1, 2)
    scale = np.abs(stack).max(axis=(1, 2))
    asymmetry = np.abs(stack - transpose).max(axis=(1, 2))
    least = np.linalg.eigvalsh(0.5 * (stack + transpose))[:, 0]
    definite = least >= -SPD_TOL * scale if semi else least > SPD_TOL * scale
    bad = np.flatnonzero(~finite | ~(asymmetry <= SPD_TOL * scale) | ~definite)
    if len(bad) == 0:
        return M
    i = int(bad[0])
    index = i if M.ndim == 3 else None
    if not finite[i]:
        raise NotSPDError("contains NaN or infinity", index)
    if not asymmetry[i] <= SPD_TOL * scale[i]:
        raise NotSPDError(f"is not symmetric (asymmetry {asymmetry[i]:.3g} of {scale[i]:.3g})", index)
    kind = "semi-definite" if semi else "definite"
    raise NotSPDError(f"is not positive {kind} (smallest eigenvalue {least[i]:.3g})", index)


def voigt_from_tensor(A, engineering):
    """(..., 6) Voigt vector of symmetric (..., 3, 3) tensors; shears doubled when ``engineering``."""
    v = A[..., VOIGT_PAIRS[:, 0], VOIGT_PAIRS[:, 1]]
    if engineering:
        v = v * np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    return v


def tensor_from_voigt(v):
    """Symmetric (..., 3, 3) tensors from (..., 6) Voigt stress vectors (true components)."""
    A = np.empty(v.shape[:-1] + (3, 3))
    for slot, (i, j) in enumerate(VOIGT_PAIRS):
        A[..., i, j] = v[..., slot]
        A[..., j, i] = v[..., slot]
    return A


def voigt_rotation(R):
    """6x6 matrix T with stress_voigt' = T stress_voigt for a frame rotation R (3x3).

    The matching strain map (engineering shear) is inv(T).T, so C' = T C T^T.
    """
    R = np.asarray(R, dtype=np.float64)
    pairs = VOIGT_PAIRS.tolist()  # Python ints: indexing with them is 3x faster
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
