"""Which coarse tetrahedra pose the same homogenization sub-problem (docs/method.md, "Cost").

Two tets pose the same sub-problem when their finest-level descendants, with
their materials, coincide after removing translation and scale (strain and
stress do not see either) and, optionally, one of the 48 signed axis
permutations of the cube group applied to geometry and materials together.
Then the answer of one follows from the other's by rotating it: a rotated
copy of a sub-problem has the rotated C, D and strain ranges.

Comparison is exact on quantised coordinates, never by hash alone: a
sub-problem is keyed by the lexicographically sorted list of its fine tets,
each written as (its 4 packed vertex positions sorted, its material id).
"""
import itertools
from dataclasses import dataclass

import numpy as np

from precompute.voigt import rotate_stiffness

# Normalised coordinates (|y| <= 1, see _normalised_corners) are quantised to 2^-18;
# three such integers (offset into [0, 2^21)) pack into one int64 vertex key.
QUANT = 2.0 ** 18
_OFFSET = 2 ** 20
_BITS = 21


def cube_group(symmetry):
    """(G, 3, 3) signed permutation matrices: all 48 when ``symmetry``, else only the identity."""
    if not symmetry:
        return np.eye(3)[None]
    mats = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[np.arange(3), perm] = signs
            mats.append(Q)
    # Identity first, so that a sub-problem with no better match keeps its own frame.
    mats.sort(key=lambda Q: (not np.array_equal(Q, np.eye(3)),))
    return np.array(mats)


def material_table(fine_C, fine_D):
    """Distinct (C, D) pairs of the finest tets.

    Returns ids (T_finest,) int64 and materials (M, 2, 6, 6).
    """
    count = len(fine_C)
    C, D = fine_C.reshape(count, 36), fine_D.reshape(count, 36)
    # Bodies have few materials and many tets: group by a random projection of the values (one
    # BLAS pass), confirm equality with each group's first row, and merge groups whose first rows
    # are equal (two equal rows may project one rounding apart). A collision takes the exact path.
    weights = np.random.default_rng(0).uniform(0.5, 1.5, size=(2, 36))
    group, first = _first_appearance_ids((C @ weights[0] + D @ weights[1])[:, None])
    if not (np.array_equal(C, C[first[group]]) and np.array_equal(D, D[first[group]])):
        group, first = np.arange(count), np.arange(count)
    flat = np.concatenate([C[first], D[first]], axis=1) + 0.0  # + 0.0: -0.0 and 0.0 compare equal
    exact, exact_first = _first_appearance_ids(flat)
    ids = exact[group]
    pairs = np.stack([fine_C[first[exact_first]], fine_D[first[exact_first]]], axis=1) + 0.0
    return ids.astype(np.int64), pairs


class _MaterialIds:
    """Ids for materials and their rotated copies, shared by all keys so they compare."""

    def __init__(self, materials):
        self.known = {}
        for m in materials:
            self.lookup(m)

    def lookup(self, pair):
        key = (pair + 0.0).tobytes()
        return self.known.setdefault(key, len(self.known))

    def rotated(self, materials, Q):
        """(M,) ids of the materials rotated by Q (a signed permutation: exact in float)."""
        return np.array([self.lookup(np.stack([rotate_stiffness(C, Q), rotate_stiffness(D, Q)]))
                         for C, D in materials], dtype=np.int64)


def _normalised_corners(tree, level):
    """Quantised fine-tet corners of every tet of ``level``, relative to it.

    y = (x - centroid) / longest edge, so |y| <= 1 inside the tet.
    Returns q (n, k, 4, 3) int64, n tets of the level with k finest descendants each.
    """
    count = int(tree.level_tet_count[level])
    k = 8 ** (tree.finest_level - level)
    corners = tree.vertex_rest[tree.level_tets(level)]  # (n, 4, 3)
    centre = corners.mean(axis=1)
    edges = corners[:, [1, 2, 3, 2, 3, 3]] - corners[:, [0, 0, 0, 1, 1, 2]]
    scale = np.linalg.norm(edges, axis=2).max(axis=1)
    fine = tree.vertex_rest[tree.level_tets(tree.finest_level)].reshape(count, k, 4, 3)
    y = (fine - centre[:, None, None, :]) / scale[:, None, None, None]
    if np.abs(y).max() > 1.0 + 1e-9:
        raise ValueError(f"precompute: level {level} has finest descendants outside their ancestor "
                         "(the tree is not nested)")
    return np.rint(y * QUANT).astype(np.int64)


def _sorted_rows(q, material):
    """(n, k * 5) int64 canonical description of n sub-problems (see module docstring)."""
    n, k = material.shape
    packed = ((q[..., 0] + _OFFSET) << (2 * _BITS)) | ((q[..., 1] + _OFFSET) << _BITS) | (q[..., 2] + _OFFSET)
    rows = np.concatenate([np.sort(packed, axis=2), material[..., None]], axis=2).reshape(n * k, 5)
    group = np.repeat(np.arange(n), k)
    order = np.lexsort((rows[:, 4], rows[:, 3], rows[:, 2], rows[:, 1], rows[:, 0], group))
    return rows[order].reshape(n, k * 5)


def _lex_less(a, b):
    """(n,) bool: row i of a sorts strictly before row i of b."""
    differ = a != b
    first = np.argmax(differ, axis=1)
    rows = np.arange(len(a))
    return differ.any(axis=1) & (a[rows, first] < b[rows, first])


def _first_appearance_ids(rows):
    """Group bitwise-equal rows of a 2-D array; ids numbered by first appearance, so they do not
    depend on how the values sort. Returns (ids (n,), first row of each id)."""
    rows = np.ascontiguousarray(rows)
    as_bytes = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(as_bytes, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[inverse.ravel()], first[order]


@dataclass
class LevelClasses:
    """Distinct sub-problems of one level.

    tet_class: (n,) class of each tet of the level (local row order);
    representative: (P,) local row of the tet solved for each class;
    rotation: (n, 3, 3) signed permutation R with (tet's sub-problem) = R (representative's),
              so the tet's C is rotate_stiffness(C_rep, R).
    """
    tet_class: np.ndarray
    representative: np.ndarray
    rotation: np.ndarray


def classify_level(tree, level, material_ids, materials, symmetry=True):
    """Group the tets of ``level`` into distinct sub-problems (exact on quantised geometry)."""
    count = int(tree.level_tet_count[level])
    k = 8 ** (tree.finest_level - level)
    q = _normalised_corners(tree, level)
    material = material_ids.reshape(count, k)

    # Stage 1: translation and scale only, every tet at once.
    translation_class, translation_rep = _first_appearance_ids(_sorted_rows(q, material))

    # Stage 2: the cube group on the (few) stage-1 representatives.
    group = cube_group(symmetry)
    best_index = np.zeros(len(translation_rep), dtype=np.int64)
    best_rows = _sorted_rows(q[translation_rep], material[translation_rep])
    if len(group) > 1:
        ids = _MaterialIds(materials)
        for index in range(1, len(group)):
            Q = group[index]
            perm = np.argmax(np.abs(Q), axis=1)
            signs = Q[np.arange(3), perm].astype(np.int64)
            q_rot = q[translation_rep][..., perm] * signs  # (Q y)_i = sign_i y_perm(i), exact on integers
            rows = _sorted_rows(q_rot, ids.rotated(materials, Q)[material[translation_rep]])
            better = _lex_less(rows, best_rows)
            best_rows[better] = rows[better]
            best_index[better] = index
    rep_class, class_rep = _first_appearance_ids(best_rows)

    tet_class = rep_class[translation_class]
    representative = translation_rep[class_rep]
    Q_tet = group[best_index[translation_class]]              # maps each tet's sub-problem to canonical form
    Q_rep = group[best_index[class_rep]][tet_class]           # same for the representative of its class
    rotation = np.einsum("nji,njk->nik", Q_tet, Q_rep)       # R = Q_tet^T Q_rep
    return LevelClasses(tet_class, representative, rotation)
