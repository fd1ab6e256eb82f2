"""Coarse elastic and viscous constants and level selection conditions (paper 4, docs/method.md).

For every tet T of every level but the finest, its sub-problem (T's finest
descendants, their fine C, every fine vertex on T's boundary held on an affine
map, the interior relaxed) gives:
- C_T: column j = volume-averaged fine stress / (alpha * engineering strain of basis j),
  from a linear solve (paper 4.1; exact in the linear regime); D_T the same with D;
- the level selection condition (paper 4.1's "linear range"): per Voigt slot k and sign,
  the Green-strain interval inside which the relaxed fine body responds as the coarse
  element predicts: its homogenized second Piola-Kirchhoff stress F^-1 <P> stays within
  ``linear_tol`` of what the coarse StVK element computes at the same deformation,
  C_T : E(F), F = I + alpha H_k. Like is compared with like: StVK's own geometric
  nonlinearity is in both, so a homogeneous tet (which its coarse element reproduces
  exactly) has an unbounded range, and only micro-structural nonlinearity bounds it.
The sub-problems are made of elements of the tree's order (4-node or 10-node tets).
Every distinct sub-problem is solved once (see classes.py); the rest are rotated copies.
"""
import time
from dataclasses import dataclass

import numpy as np

from hierarchy.progress import progress
from precompute import cache, fem
from precompute.classes import classify_level, material_table
from precompute.solve import BASES, MIN_DET_F, Batch, extract_subproblem, linear_homogenize, relax
from precompute.voigt import NotSPDError, check_spd, voigt_rotation

# Sampled |alpha| run geometrically from here to 1: small enough to resolve a range of a
# few tenths of a percent. Samples where the imposed map I + alpha H itself collapses
# (compression and shear towards alpha = -1, +-1) are not taken: the coarse element
# collapses there too, so they say nothing about the fine structure.
ALPHA_MIN = 1e-3
# A curve is sampled this many points past its first failure (enough for Fig. 1, where the
# deviation grows clearly), then no further: the range is settled and large strains cost the most.
CURVE_TAIL = 6
# Load cases (12 per sub-problem) x fine tets stacked into one sparse system at most.
BATCH_ELEMENTS = 48_000
# The semi-definite-D solve is made unique with this multiple of C (relative to the D/C scale).
D_REGULARISER = 1e-8


@dataclass
class TetCurves:
    """Fig. 1 data of one tet, in its own frame. Axis 0: Voigt slot of the basis
    (xx, yy, zz, yz, xz, xy = paper m 1, 2, 3, 6, 5, 4); axis 1: sign (0: alpha > 0, 1: alpha < 0).

    alpha (6, 2, S) signed; stress (6, 2, S): |S_hom| = |F^-1 <P>|, the homogenized second
    Piola-Kirchhoff stress (Pa, Frobenius; NaN where not sampled: past a collapse, or more
    than CURVE_TAIL samples past the first failure); coarse (6, 2, S): |C_T : E(F)|, the
    coarse element's own stress (Pa); error (6, 2, S): |S_hom - C_T : E(F)| (Pa), the
    criterion being error <= linear_tol * coarse; alpha_lower, alpha_upper (6,): limiting
    alphas (+-inf: no sample failed); strain_lower, strain_upper (6,): the admissible Green
    strain range they give.
    """
    alpha: np.ndarray
    stress: np.ndarray
    coarse: np.ndarray
    error: np.ndarray
    alpha_lower: np.ndarray
    alpha_upper: np.ndarray
    strain_lower: np.ndarray
    strain_upper: np.ndarray


@dataclass
class CurveSet:
    """Sampled stress-strain curves of every distinct sub-problem (in its representative's frame).

    alpha: (S,) sampled |alpha|; stress, coarse, error: (P, 6, 2, S) as in TetCurves;
    alpha_limit: (P, 6, 2) largest admissible |alpha| per basis and sign (inf: unbounded).
    """
    alpha: np.ndarray
    stress: np.ndarray
    coarse: np.ndarray
    error: np.ndarray
    alpha_limit: np.ndarray


@dataclass
class PrecomputeResult:
    """Per-tet constants and conditions for ALL tets of all levels (T rows, the tree's order).

    tet_C, tet_D: (T, 6, 6) Voigt stiffness (Pa) and viscosity (Pa s); finest rows are the inputs.
    strain_lower, strain_upper: (T, 6) admissible Green strain per Voigt component (engineering
        shears), lower <= 0 <= upper; -inf / +inf where unbounded, and on the finest rows
        (no condition there).
    alpha_lower, alpha_upper: (T, 6) the limiting basis amplitudes behind them.
    tet_problem: (T,) distinct sub-problem of each tet, -1 at the finest level;
    tet_rotation: (T, 3, 3) signed permutation R: the tet's sub-problem is R applied to its
        problem's representative, so tet_C = rotate_stiffness(C_rep, R).
    problem_tet: (P,) the representative tet of each distinct sub-problem.
    curves: CurveSet; seconds: wall time of this call; cache_hit: loaded from disk.
    """
    tet_C: np.ndarray
    tet_D: np.ndarray
    strain_lower: np.ndarray
    strain_upper: np.ndarray
    alpha_lower: np.ndarray
    alpha_upper: np.ndarray
    tet_problem: np.ndarray
    tet_rotation: np.ndarray
    problem_tet: np.ndarray
    curves: CurveSet
    linear_tol: float
    samples: int
    seconds: float = 0.0
    cache_hit: bool = False

    @property
    def distinct_problems(self):
        return len(self.problem_tet)

    def curve_for(self, tet):
        """TetCurves of one coarse tet (ValueError at the finest level, which has no condition)."""
        tet = int(tet)
        problem = int(self.tet_problem[tet])
        if problem < 0:
            raise ValueError(f"tet {tet} is on the finest level: it has no sub-problem and no curves")
        source, flip = basis_map(self.tet_rotation[tet])
        signs = np.where(flip[:, None], [[1, 0]], [[0, 1]])  # sign index in the representative's frame
        stress = self.curves.stress[problem][source[:, None], signs]
        coarse = self.curves.coarse[problem][source[:, None], signs]
        error = self.curves.error[problem][source[:, None], signs]
        alpha = np.array([1.0, -1.0])[None, :, None] * self.curves.alpha[None, None, :]
        return TetCurves(alpha=np.broadcast_to(alpha, stress.shape).copy(), stress=stress, coarse=coarse,
                         error=error,
                         alpha_lower=self.alpha_lower[tet], alpha_upper=self.alpha_upper[tet],
                         strain_lower=self.strain_lower[tet], strain_upper=self.strain_upper[tet])

    def arrays(self):
        """Everything but the timing as plain arrays: the cache payload. Per-tet arrays keep only
        the coarse rows (a prefix of the tree's order); the finest rows follow from the inputs."""
        coarse = int(np.count_nonzero(self.tet_problem >= 0))
        out = {name: getattr(self, name)[:coarse] for name in _PER_TET}
        out.update(problem_tet=self.problem_tet, curve_alpha=self.curves.alpha, curve_stress=self.curves.stress,
                   curve_coarse=self.curves.coarse, curve_error=self.curves.error,
                   curve_alpha_limit=self.curves.alpha_limit, linear_tol=np.array(self.linear_tol),
                   samples=np.array(self.samples))
        return out

    @classmethod
    def from_arrays(cls, a, fine_C, fine_D):
        """Inverse of arrays(); fine_C, fine_D: the inputs, which are the finest rows."""
        n = len(fine_C)
        finest = dict(tet_C=fine_C, tet_D=fine_D, strain_lower=np.full((n, 6), -np.inf),
                      strain_upper=np.full((n, 6), np.inf), alpha_lower=np.full((n, 6), -np.inf),
                      alpha_upper=np.full((n, 6), np.inf), tet_problem=np.full(n, -1, dtype=np.int64),
                      tet_rotation=np.broadcast_to(np.eye(3), (n, 3, 3)))
        per_tet = {name: np.concatenate([a[name], finest[name].astype(a[name].dtype)]) for name in _PER_TET}
        curves = CurveSet(a["curve_alpha"], a["curve_stress"], a["curve_coarse"], a["curve_error"],
                          a["curve_alpha_limit"])
        return cls(**per_tet, problem_tet=a["problem_tet"], curves=curves, linear_tol=float(a["linear_tol"]),
                   samples=int(a["samples"]))


_PER_TET = ("tet_C", "tet_D", "strain_lower", "strain_upper", "alpha_lower", "alpha_upper", "tet_problem",
            "tet_rotation")


def basis_map(R):
    """Which basis of the representative each basis of a rotated copy is.

    For x_tet = R x_rep: R^T H_k R = sign_k H_source[k]. Returns source (6,) and flip (6,) bool (sign < 0).
    """
    images = fem.voigt_from_tensor(np.einsum("ji,kjl,lm->kim", R, BASES, R), engineering=False)
    source = np.argmax(np.abs(images), axis=1)
    return source, images[np.arange(6), source] < 0


def green_strain_of_basis(slot, alpha):
    """Voigt component ``slot`` (engineering for shears) of the Green strain of F = I + alpha H_slot
    (+-inf for an unbounded alpha)."""
    slot = np.asarray(slot)
    alpha = np.asarray(alpha, dtype=np.float64)
    finite = np.where(np.isfinite(alpha), alpha, 0.0)
    return np.where(np.isfinite(alpha), np.where(slot < 3, finite + 0.5 * finite ** 2, 2.0 * finite), alpha)


def describe_range(alpha_limit):
    """'unbounded', or the narrowest admissible |Green strain| over the slots and signs of
    (..., 6, 2) limiting |alpha|s (the number to read in a log line)."""
    slot = np.broadcast_to(np.arange(6)[:, None], alpha_limit.shape)
    strain = np.abs(green_strain_of_basis(slot, np.asarray(alpha_limit) * np.array([1.0, -1.0])))
    return "unbounded" if np.all(np.isinf(strain)) else f"within +-{strain.min():.3g} at the narrowest"


def _check_inputs(tree, fine_C, fine_D, linear_tol, samples):
    """Float64 copies of the inputs after the cheap checks (shapes, finite values, parameters)."""
    count = int(tree.level_tet_count[tree.finest_level])
    fine_C = np.asarray(fine_C, dtype=np.float64)
    fine_D = np.asarray(fine_D, dtype=np.float64)
    for name, M in (("fine_C", fine_C), ("fine_D", fine_D)):
        if M.shape != (count, 6, 6):
            raise ValueError(f"precompute: {name} must have shape ({count}, 6, 6) (one per finest tet), got {M.shape}")
        if not np.all(np.isfinite(M)):
            raise ValueError(f"precompute: {name} contains NaN or infinity")
    if not (np.isfinite(linear_tol) and linear_tol > 0):
        raise ValueError(f"precompute: linear_tol must be a positive number, got {linear_tol}")
    if int(samples) != samples or samples < 2:
        raise ValueError(f"precompute: samples must be an integer >= 2, got {samples}")
    return fine_C, fine_D


def _check_materials(tree, ids, materials):
    """ValueError naming a finest tet whose C is not SPD or whose D is not symmetric PSD."""
    first_tet = tree.level_tet_start[tree.finest_level] + np.unique(ids, return_index=True)[1]
    for index, name in ((0, "fine_C"), (1, "fine_D")):
        try:
            check_spd(materials[:, index], semi=index == 1)
        except NotSPDError as error:
            raise ValueError(f"precompute: {name} of finest tet {first_tet[error.index]} {error}") from None


def _batches(problems, copies):
    """Consecutive slices of ``problems`` with at most BATCH_ELEMENTS stacked elements each."""
    start, size = 0, 0
    for i, problem in enumerate(problems):
        if size and size + copies * len(problem.tets) > BATCH_ELEMENTS:
            yield slice(start, i)
            start, size = i, 0
        size += copies * len(problem.tets)
    if start < len(problems):
        yield slice(start, len(problems))


def _coarse_matrix(problems, stiffness, regulariser, what, definite):
    """Symmetrised coarse 6x6 per sub-problem; ValueError naming the tet when it is not (semi-)definite."""
    batches = list(_batches(problems, 1))
    out = np.concatenate([linear_homogenize(problems[s], stiffness, regulariser)
                          for s in progress(batches, f"precompute: coarse {what}")])
    try:
        check_spd(out, semi=not definite)
    except NotSPDError as error:
        raise ValueError(f"precompute: tet {problems[error.index].tet}: coarse {what} {error}; "
                         "the sub-problem is degenerate") from None
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def sample_conditions(problems, stiffness, coarse_C, alphas, linear_tol):
    """Nonlinear stress-strain curves and admissible |alpha| of each sub-problem.

    stiffness: (M, 6, 6) fine C per material; coarse_C: (P, 6, 6); alphas: (S,) increasing |alpha|.
    Returns stress, coarse, error (P, 6, 2, S) and alpha_limit (P, 6, 2), inf where no sample failed.
    """
    batches = list(_batches(problems, 12))
    parts = [_sample_batch(problems[s], stiffness, coarse_C[s], alphas, linear_tol)
             for s in progress(batches, "precompute: level selection conditions")]
    return tuple(np.concatenate(arrays) for arrays in zip(*parts))


def _sample_batch(problems, stiffness, coarse_C, alphas, linear_tol):
    batch = Batch(problems, copies=12)  # case = 12 p + 2 slot + (0: alpha > 0, 1: alpha < 0)
    C = stiffness[batch.material]
    cases, samples = batch.case_count, len(alphas)
    problem = np.repeat(np.arange(len(problems)), 12)
    slot = np.tile(np.repeat(np.arange(6), 2), len(problems))
    sign = np.tile([1.0, -1.0], 6 * len(problems))
    stress, coarse, error = (np.full((cases, samples), np.nan) for _ in range(3))
    failed = np.zeros((cases, samples), dtype=bool)
    broken = np.zeros(cases, dtype=bool)        # a fine relaxation collapsed or did not converge
    beyond = np.zeros(cases, dtype=bool)        # the imposed map itself collapses from here on
    failed_at = np.full(cases, samples)
    positions, previous = None, None
    for i, magnitude in enumerate(alphas):
        alpha = sign * magnitude
        F = np.eye(3) + alpha[:, None, None] * BASES[slot]
        beyond |= fem.determinant(F) <= MIN_DET_F
        finished = broken | beyond | (i > failed_at + CURVE_TAIL)
        if finished.all():
            break
        guess = None if positions is None else batch.rest + (magnitude / previous) * (positions - batch.rest)
        relaxed = relax(batch, C, F - np.eye(3), guess, skip=finished)
        newly_broken = ~relaxed.converged & ~finished
        broken |= newly_broken
        positions, previous = relaxed.positions, magnitude
        # Like with like: the fine body's homogenized S against the coarse StVK element's S = C_T : E(F).
        S_coarse = fem.tensor_from_voigt(np.einsum("cij,cj->ci", coarse_C[problem], fem.green_strain_voigt(F)))
        S_hom = np.linalg.solve(np.where(beyond[:, None, None], np.eye(3), F), relaxed.P_avg)  # not taken: any F
        deviation = np.linalg.norm(S_hom - S_coarse, axis=(1, 2))
        reference = np.linalg.norm(S_coarse, axis=(1, 2))
        sampled = ~finished & ~newly_broken
        stress[sampled, i] = np.linalg.norm(S_hom, axis=(1, 2))[sampled]
        coarse[sampled, i] = reference[sampled]
        error[sampled, i] = deviation[sampled]
        failed[:, i] = newly_broken | (sampled & (deviation > linear_tol * reference))
        failed_at = np.where(failed[:, i] & (failed_at == samples), i, failed_at)
    # The range ends before the first failing sample (never narrower than the smallest sample);
    # a curve with no failing sample is unbounded.
    limit = np.where(failed_at < samples, alphas[np.maximum(failed_at - 1, 0)], np.inf)
    shape = (len(problems), 6, 2)
    return stress.reshape(*shape, -1), coarse.reshape(*shape, -1), error.reshape(*shape, -1), limit.reshape(shape)


def relax_subproblem(tree, fine_C, tet, displacement_gradient):
    """Nonlinear relaxation of one coarse tet's sub-problem under x = (I + H) X on its boundary.

    fine_C: (T_finest, 6, 6); displacement_gradient H: (3, 3).
    Returns (energy in J, volume-averaged first Piola-Kirchhoff stress (3, 3) in Pa).
    """
    ids, materials = material_table(np.asarray(fine_C, dtype=np.float64), np.zeros_like(fine_C, dtype=np.float64))
    problem = extract_subproblem(tree, tet, ids)
    batch = Batch([problem], copies=1)
    relaxed = relax(batch, materials[:, 0][batch.material], np.asarray(displacement_gradient, dtype=np.float64)[None])
    if not relaxed.converged[0]:
        raise ValueError(f"precompute: tet {tet}: the relaxation did not converge (collapsed or unstable)")
    return float(relaxed.energy[0]) * problem.scale ** 3, relaxed.P_avg[0]


def _rotation_groups(R):
    """Group (n, 3, 3) signed permutations: yields (matrix, row mask) per distinct one (at most 48)."""
    code = ((np.rint(R).astype(np.int64) + 1).reshape(len(R), 9) * 3 ** np.arange(9)).sum(axis=1)
    unique, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    for index in range(len(unique)):
        yield R[first[index]], inverse == index


def _compute(tree, fine_C, fine_D, ids, materials, linear_tol, samples, symmetry, log):
    T = tree.tet_count
    finest = tree.finest_level
    start = tree.level_tet_start
    tet_C = np.zeros((T, 6, 6))
    tet_D = np.zeros((T, 6, 6))
    tet_C[start[finest]:] = fine_C
    tet_D[start[finest]:] = fine_D
    alpha_lower = np.full((T, 6), -np.inf)
    alpha_upper = np.full((T, 6), np.inf)
    tet_problem = np.full(T, -1, dtype=np.int64)
    tet_rotation = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    problem_tet, stress, coarse_stress, error, alpha_limit = [], [], [], [], []
    alphas = np.geomspace(ALPHA_MIN, 1.0, int(samples))

    mat_C, mat_D = materials[:, 0], materials[:, 1]
    has_D = bool(np.any(mat_D))
    regulariser = D_REGULARISER * np.abs(mat_D).max() / np.abs(mat_C).max() * mat_C
    for level in range(finest):
        began = time.perf_counter()
        classes = classify_level(tree, level, ids, materials, symmetry)
        problems = [extract_subproblem(tree, start[level] + r, ids) for r in classes.representative]
        C_rep = _coarse_matrix(problems, mat_C, None, "C", definite=True)
        D_rep = (_coarse_matrix(problems, mat_D, regulariser, "D", definite=False) if has_D
                 else np.zeros_like(C_rep))
        st, co, er, lim = sample_conditions(problems, mat_C, C_rep, alphas, linear_tol)

        rows = start[level] + np.arange(tree.level_tet_count[level])
        p = classes.tet_class
        R = classes.rotation
        offset = len(problem_tet)
        tet_problem[rows] = offset + p
        tet_rotation[rows] = R
        for r, same in _rotation_groups(R):
            # A rotated copy has the rotated constants (rotate_stiffness: T C T^T) and, per basis,
            # the range of the representative's basis it maps to, mirrored where the sign flips.
            T6 = voigt_rotation(r)
            tet_C[rows[same]] = T6 @ C_rep[p[same]] @ T6.T
            tet_D[rows[same]] = T6 @ D_rep[p[same]] @ T6.T
            source, flip = basis_map(r)
            plus = np.where(flip, 1, 0)
            alpha_upper[rows[same]] = lim[p[same]][:, source, plus]
            alpha_lower[rows[same]] = -lim[p[same]][:, source, 1 - plus]
        problem_tet.extend(start[level] + classes.representative)
        stress.append(st)
        coarse_stress.append(co)
        error.append(er)
        alpha_limit.append(lim)
        order = "10-node" if tree.quadratic else "4-node"
        log(f"precompute: level {level}: {len(rows)} tets, {len(problems)} distinct sub-problems of "
            f"{len(problems[0].tets)} fine {order} tets, admissible Green strain {describe_range(lim)}, "
            f"{time.perf_counter() - began:.2f} s")

    coarse = tet_problem >= 0
    strain_lower = np.full((T, 6), -np.inf)
    strain_upper = np.full((T, 6), np.inf)
    strain_lower[coarse] = green_strain_of_basis(np.arange(6), alpha_lower[coarse])
    strain_upper[coarse] = green_strain_of_basis(np.arange(6), alpha_upper[coarse])
    empty = np.zeros((0, 6, 2, len(alphas)))
    curves = CurveSet(alpha=alphas, stress=np.concatenate(stress) if stress else empty,
                      coarse=np.concatenate(coarse_stress) if coarse_stress else empty,
                      error=np.concatenate(error) if error else empty,
                      alpha_limit=np.concatenate(alpha_limit) if alpha_limit else np.zeros((0, 6, 2)))
    return PrecomputeResult(tet_C=tet_C, tet_D=tet_D, strain_lower=strain_lower, strain_upper=strain_upper,
                            alpha_lower=alpha_lower, alpha_upper=alpha_upper, tet_problem=tet_problem,
                            tet_rotation=tet_rotation, problem_tet=np.array(problem_tet, dtype=np.int64),
                            curves=curves, linear_tol=float(linear_tol), samples=int(samples))


def precompute_levels(tree, fine_C, fine_D, linear_tol=0.05, samples=24, cache_dir=".cache/precompute",
                      log=print, symmetry=True):
    """Coarse C, D and level selection conditions for every tet of ``tree`` (a hierarchy.tree.Hierarchy).

    fine_C, fine_D: (T_finest, 6, 6) Voigt stiffness (Pa) and viscosity (Pa s) per finest tet, in the
        finest level's row order; linear_tol: allowed relative deviation of the homogenized stress
        from the coarse element's (see the module doc); samples: sampled |alpha| per basis and sign (geometric, 1e-3 .. 1);
    cache_dir: folder of the disk cache (None: no cache); log: callable taking one line of text;
    symmetry: also merge sub-problems related by the cube group (same results, fewer solves).
    Returns a PrecomputeResult. Raises ValueError on degenerate input.
    """
    began = time.perf_counter()
    fine_C, fine_D = _check_inputs(tree, fine_C, fine_D, linear_tol, samples)
    # A cache entry is only ever written for inputs that passed every check, so a hit needs no more.
    key = cache.cache_key(tree, fine_C, fine_D, linear_tol, samples, symmetry)
    if cache_dir is not None:
        arrays = cache.load(cache_dir, key, log)
        if arrays is not None:
            result = PrecomputeResult.from_arrays(arrays, fine_C, fine_D)
            result.cache_hit = True
            result.seconds = time.perf_counter() - began
            log(f"precompute: loaded from cache ({result.distinct_problems} distinct sub-problems) "
                f"in {result.seconds:.3f} s")
            return result
    ids, materials = material_table(fine_C, fine_D)
    _check_materials(tree, ids, materials)
    result = _compute(tree, fine_C, fine_D, ids, materials, linear_tol, samples, symmetry, log)
    if cache_dir is not None:
        try:
            cache.save(cache_dir, key, result.arrays())
        except OSError as error:  # an unwritable cache costs the next run time, not this run its result
            log(f"precompute: could not write the cache in {cache_dir} ({error}); continuing without it")
    result.seconds = time.perf_counter() - began
    log(f"precompute: {result.distinct_problems} distinct sub-problems in {result.seconds:.2f} s")
    return result
