"""Precompute (paper 4, docs/method.md): coarse C and D, level selection conditions, cache.

Exact answers used here:
- a homogeneous body has homogeneous fine fields under the kinematic boundary condition,
  for either element order, so every level gives back the fine C and D, and the fine body's
  homogenized stress is exactly what the coarse StVK element computes: the admissible range
  is unbounded at every level (the condition compares like with like);
- with the whole boundary held, an inhomogeneous tet's C is the upper (kinematic) estimate:
  Reuss <= C <= Voigt as quadratic forms, and C grows when stiffer material replaces softer;
  for a tet cut by a plane interface, C is also at least the exact laminate (Backus) average;
- the linear homogenization is energy-consistent (Hill-Mandel): 0.5 V e.C.e is the relaxed
  fine energy, up to the StVK nonlinearity, O(|e|) relative.
"""
import os

import numpy as np
import pytest

from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from precompute import plot_curves, precompute_levels, relax_subproblem
from hierarchy.shape import quadrature
from precompute import cache, fem
from precompute.solve import BASES
from precompute.voigt import SPD_TOL, NotSPDError, check_spd
from sim.materials import (isotropic_stiffness, isotropic_viscosity, orthotropic_stiffness, rotate_stiffness,
                           rotation_matrix)

pytestmark = pytest.mark.fast   # make test-fast

SOFT = isotropic_stiffness(1e6, 0.35)
STIFF = isotropic_stiffness(1e7, 0.25)  # E ratio 10, different Poisson ratio: no strain is trivially uniform
ORTHO = rotate_stiffness(orthotropic_stiffness(1e7, 3e6, 1e6, 0.3, 0.25, 0.2, 1e6, 2e6, 3e6),
                         rotation_matrix([1.0, 1.0, 0.0], 30.0))


def quiet(_line):
    pass


def finest_count(tree):
    return int(tree.level_tet_count[tree.finest_level])


def uniform(tree, C):
    return np.broadcast_to(C, (finest_count(tree), 6, 6)).copy()


def coarse_rows(tree):
    return slice(0, int(tree.level_tet_start[tree.finest_level]))


def fine_rows_of(tree, tet):
    """Rows of the finest-level arrays (fine_C) that are descendants of ``tet``."""
    a, b = tree.descendants(tet, tree.finest_level)
    start = int(tree.level_tet_start[tree.finest_level])
    return slice(a - start, b - start)


@pytest.fixture(scope="module")
def cube_tree():
    """One cube of 6 Kuhn tets, 3 levels (coarse tets hold 64 and 8 fine tets)."""
    return build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), levels=3)


@pytest.fixture(scope="module")
def cube_tree_quadratic():
    """The same cube with 10-node tets: quadratic sub-problems."""
    return build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), levels=3, quadratic=True)


KUHN_TET = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])


@pytest.fixture(scope="module")
def kuhn_tree_quadratic():
    """A single Kuhn tet, 3 levels of 10-node tets: the level-0 sub-problem has 64 fine tets and
    35 free nodes (as many as the linear kuhn_tree with one level more)."""
    return build_hierarchy(KUHN_TET, np.array([[0, 1, 2, 3]]), levels=3, quadratic=True)


@pytest.fixture(scope="module")
def kuhn_tree():
    """A single Kuhn tet, 4 levels: the level-0 sub-problem has 512 fine tets and 35 free vertices."""
    return build_hierarchy(KUHN_TET, np.array([[0, 1, 2, 3]]), levels=4)


def inclusion(tree, radius, centre=(0.75, 0.4, 0.2)):
    """Finest tets whose centroid lies in a ball: the stiff region."""
    centroids = tree.vertex_rest[tree.level_tets(tree.finest_level)].mean(axis=1)
    return np.linalg.norm(centroids - np.asarray(centre), axis=1) < radius


@pytest.fixture(scope="module")
def two_material(kuhn_tree):
    results = {}
    for radius in (0.25, 0.35):
        stiff = inclusion(kuhn_tree, radius)
        fine_C = np.where(stiff[:, None, None], STIFF, SOFT)
        results[radius] = (fine_C, precompute_levels(kuhn_tree, fine_C, np.zeros_like(fine_C), cache_dir=None,
                                                     log=quiet))
    return results


# ---------------------------------------------------------------- element math

def element_nodes(corners, quadratic):
    """(E, n, 3): the corners, plus the straight edge midpoints of 10-node tets."""
    if not quadratic:
        return corners
    from hierarchy.refine import TET_EDGES
    return np.concatenate([corners, 0.5 * (corners[:, TET_EDGES[:, 0]] + corners[:, TET_EDGES[:, 1]])], axis=1)


@pytest.mark.parametrize("quadratic", [False, True], ids=["linear", "quadratic"])
def test_element_gradient_and_hessian_match_finite_differences(quadratic):
    rng = np.random.default_rng(3)
    unit = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    corners = unit + 0.1 * rng.normal(size=(2, 4, 3))  # two seeded, well-shaped, positively oriented tets
    rest = element_nodes(corners, quadratic)
    G, w = quadrature(corners, quadratic)
    C = np.stack([ORTHO, STIFF])
    x = rest + 0.2 * rng.normal(size=rest.shape)
    dofs = x[0].size
    energy, gradient, F, P, Sv = fem.element_state(x, G, w, C)
    hessian = fem.element_hessian(F, G, w, C, Sv)
    h = 1e-6
    for dof in range(dofs):
        plus, minus = x.reshape(2, dofs).copy(), x.reshape(2, dofs).copy()
        plus[:, dof] += h
        minus[:, dof] -= h
        e_plus, g_plus, *_ = fem.element_state(plus.reshape(x.shape), G, w, C)
        e_minus, g_minus, *_ = fem.element_state(minus.reshape(x.shape), G, w, C)
        np.testing.assert_allclose(gradient[:, dof], (e_plus - e_minus) / (2 * h), rtol=1e-6,
                                   atol=1e-6 * np.abs(gradient).max())
        np.testing.assert_allclose(hessian[:, :, dof], (g_plus - g_minus) / (2 * h), rtol=1e-5,
                                   atol=1e-6 * np.abs(hessian).max())
    # An affine deformation strains a quadratic tet uniformly: the same F at every point.
    A = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    F_affine = fem.deformation_gradient(rest @ A.T, G)
    np.testing.assert_allclose(F_affine, np.broadcast_to(A, F_affine.shape), atol=1e-12)
    if not quadratic:  # the force on vertices 1..3 is -V P Dm^-T (docs/method.md)
        Dm = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 0]],
                      axis=2)
        H = -w[:, 0, None, None] * P[:, 0] @ np.swapaxes(np.linalg.inv(Dm), 1, 2)
        np.testing.assert_allclose(-gradient.reshape(2, 4, 3)[:, 1:], np.swapaxes(H, 1, 2), rtol=1e-12,
                                   atol=1e-12 * np.abs(H).max())


# ---------------------------------------------------------------- homogeneous bodies

ORDERS = [pytest.param(False, id="linear"), pytest.param(True, id="quadratic")]
MATERIALS = [pytest.param(isotropic_stiffness(1e6, 0.3), id="isotropic"), pytest.param(ORTHO, id="rotated orthotropic")]


@pytest.fixture(scope="module")
def cube_trees(cube_tree, cube_tree_quadratic):
    return {False: cube_tree, True: cube_tree_quadratic}


@pytest.mark.parametrize("quadratic", ORDERS)
@pytest.mark.parametrize("C", MATERIALS)
def test_homogeneous_body_gives_back_fine_C_and_D_and_an_unbounded_range(cube_trees, quadratic, C):
    """Like with like: the coarse StVK element reproduces a homogeneous fine body exactly, at
    any strain, so no level needs refining for the material's sake (docs/method.md)."""
    tree = cube_trees[quadratic]
    D = 0.01 * C  # stiffness-proportional damping, 10 ms
    result = precompute_levels(tree, uniform(tree, C), uniform(tree, D), cache_dir=None, log=quiet)
    coarse = coarse_rows(tree)
    error_C = np.abs(result.tet_C[coarse] - C).max() / np.abs(C).max()
    error_D = np.abs(result.tet_D[coarse] - D).max() / np.abs(D).max()
    assert error_C < 1e-6, f"coarse C off by {error_C:.3g} relative"
    assert error_D < 1e-6, f"coarse D off by {error_D:.3g} relative"
    fine = slice(int(tree.level_tet_start[-1]), None)
    assert np.array_equal(result.tet_C[fine], uniform(tree, C))
    assert np.all(np.isneginf(result.strain_lower)) and np.all(np.isposinf(result.strain_upper)), \
        "a homogeneous tet got a bounded range at some level"
    # Every sample that was taken agrees to round-off, all the way to |alpha| = 1 where the
    # imposed map does not collapse (stretch), and the curves cover both levels.
    for tet in (0, 5, 6, 47):
        curves = result.curve_for(tet)
        sampled = ~np.isnan(curves.error)
        assert sampled[:3, 0].all(), "stretch samples missing"
        assert np.all(curves.error[sampled] <= 1e-8 * curves.coarse[sampled])


@pytest.fixture(scope="module")
def laminates(kuhn_tree, kuhn_tree_quadratic):
    """A Kuhn tet cut by the plane y = 1/2 (a union of fine faces at every level): stiff below,
    soft above, half the volume each; per order: (tree, fine_C, stiff mask, result)."""
    out = {}
    for quadratic, tree in ((False, kuhn_tree), (True, kuhn_tree_quadratic)):
        centroids = tree.vertex_rest[tree.level_tets(tree.finest_level)].mean(axis=1)
        stiff = centroids[:, 1] < 0.5
        fine_C = np.where(stiff[:, None, None], STIFF, SOFT)
        out[quadratic] = (tree, fine_C, stiff, precompute_levels(tree, fine_C, np.zeros_like(fine_C), cache_dir=None,
                                                                 log=quiet))
    return out


def backus_average(layers, fractions, normal=1):
    """The exact effective stiffness of a laminate with layer normal along axis ``normal``:
    the strains in the plane and the tractions on it are uniform (Backus 1962)."""
    n = {0: [0, 4, 5], 1: [1, 3, 5], 2: [2, 3, 4]}[normal]   # Voigt slots carrying the traction
    t = [k for k in range(6) if k not in n]
    inv_nn = [np.linalg.inv(C[np.ix_(n, n)]) for C in layers]
    C_nn = np.linalg.inv(sum(f * i for f, i in zip(fractions, inv_nn)))
    A = sum(f * i @ C[np.ix_(n, t)] for f, i, C in zip(fractions, inv_nn, layers))
    C_tt = sum(f * (C[np.ix_(t, t)] - C[np.ix_(t, n)] @ i @ C[np.ix_(n, t)])
               for f, i, C in zip(fractions, inv_nn, layers)) + A.T @ C_nn @ A
    out = np.zeros((6, 6))
    out[np.ix_(n, n)], out[np.ix_(n, t)], out[np.ix_(t, n)], out[np.ix_(t, t)] = C_nn, C_nn @ A, (C_nn @ A).T, C_tt
    return out


def relative_eigenvalues(A, B):
    """Eigenvalues of B^-1/2 A B^-1/2: A against B as quadratic forms (all >= 1: A stiffer)."""
    w, U = np.linalg.eigh(B)
    root = U @ np.diag(w ** -0.5) @ U.T
    return np.linalg.eigvalsh(root @ A @ root)


@pytest.mark.parametrize("quadratic", ORDERS)
def test_laminate_lies_between_its_bounds_and_above_the_exact_laminate(laminates, quadratic):
    tree, fine_C, stiff, result = laminates[quadratic]
    volumes = tree.tet_rest_volume[int(tree.level_tet_start[-1]):]
    f = volumes[stiff].sum() / volumes.sum()
    assert f == pytest.approx(0.5)
    voigt = f * STIFF + (1 - f) * SOFT
    reuss = np.linalg.inv(f * np.linalg.inv(STIFF) + (1 - f) * np.linalg.inv(SOFT))
    backus = backus_average([STIFF, SOFT], [f, 1 - f])
    C = result.tet_C[0]
    scale = np.linalg.eigvalsh(C).max()
    assert np.linalg.eigvalsh(C - reuss).min() > 0.01 * scale, "not stiffer than Reuss"
    assert np.linalg.eigvalsh(voigt - C).min() >= -1e-10 * scale, "stiffer than Voigt"
    # The kinematic condition on the whole boundary is an upper estimate: at least the exact
    # laminate, equal to it for the three in-plane strains (uniform in both layers), and about
    # 2-3x stiffer for those that cross the interface (the layers cannot slide freely).
    ratio = relative_eigenvalues(C, backus)
    assert ratio.min() >= 1 - 1e-9, ratio
    np.testing.assert_allclose(ratio[:3], 1.0, atol=1e-9)
    assert 1.5 < ratio[3] and ratio[-1] < 4.0, ratio


def test_inhomogeneous_ranges_are_finite_and_shrink_with_the_tolerance(kuhn_tree, kuhn_tree_quadratic):
    """Only micro-structure bounds a range: the laminate's coarse tet gets finite ranges for
    the strains that cross its interface, and a tighter tolerance never widens one."""
    for tree in (kuhn_tree, kuhn_tree_quadratic):
        centroids = tree.vertex_rest[tree.level_tets(tree.finest_level)].mean(axis=1)
        fine_C = np.where((centroids[:, 1] < 0.5)[:, None, None], STIFF, SOFT)
        ranges = []
        for tol in (0.1, 0.05, 0.02):
            result = precompute_levels(tree, fine_C, np.zeros_like(fine_C), linear_tol=tol, cache_dir=None,
                                       log=quiet, samples=16)
            ranges.append((result.strain_lower[0], result.strain_upper[0]))
        (lo_a, up_a), (lo_b, up_b), (lo_c, up_c) = ranges
        assert np.isfinite(up_c).sum() + np.isfinite(lo_c).sum() >= 4, ranges[-1]
        assert np.all(up_b <= up_a) and np.all(up_c <= up_b), "an upper limit widened as the tolerance shrank"
        assert np.all(lo_b >= lo_a) and np.all(lo_c >= lo_b), "a lower limit widened as the tolerance shrank"
        assert np.any(up_c < up_a) or np.any(lo_c > lo_a), "the tolerance changed no range"
        assert np.all(lo_c < 0) and np.all(up_c > 0)


def test_shear_columns_follow_the_engineering_convention(cube_tree):
    """Paper 4.2: basis e(4) = unit xy + unit yx gives sigma = 2 alpha C_ij12, i.e. 2 alpha times Voigt column 5."""
    C = ORTHO
    result = precompute_levels(cube_tree, uniform(cube_tree, C), np.zeros((finest_count(cube_tree), 6, 6)),
                               cache_dir=None, log=quiet)
    for tet in (0, 3, 10):
        np.testing.assert_allclose(result.tet_C[tet][:, 3:], C[:, 3:], rtol=0, atol=1e-9 * np.abs(C).max())
    alpha = 1e-6
    for slot in (3, 4, 5):
        _, P = relax_subproblem(cube_tree, uniform(cube_tree, C), 0, alpha * BASES[slot])
        expected = fem.tensor_from_voigt(2.0 * alpha * C[:, slot])
        np.testing.assert_allclose(P, expected, rtol=0, atol=1e-5 * np.abs(expected).max())


def test_one_material_kuhn_box_has_one_sub_problem_per_level():
    tree = build_hierarchy(*box_mesh((2, 1, 1), (0.5, 0.25, 0.25)), levels=3)
    C = isotropic_stiffness(1e6, 0.3)
    merged = precompute_levels(tree, uniform(tree, C), uniform(tree, 0 * C), cache_dir=None, log=quiet)
    assert merged.distinct_problems == 2
    translated = precompute_levels(tree, uniform(tree, C), uniform(tree, 0 * C), cache_dir=None, log=quiet,
                                   symmetry=False)
    assert 2 < translated.distinct_problems <= 12  # at most the 6 Kuhn orientations per level
    np.testing.assert_allclose(merged.tet_C, translated.tet_C, rtol=0, atol=1e-9 * np.abs(C).max())


# ---------------------------------------------------------------- inhomogeneous bodies

def test_two_material_C_lies_between_reuss_and_voigt(kuhn_tree, two_material):
    fine_C, result = two_material[0.25]
    volumes = kuhn_tree.tet_rest_volume[int(kuhn_tree.level_tet_start[-1]):]
    straddling = 0
    for tet in range(int(kuhn_tree.level_tet_start[-1])):
        rows = fine_rows_of(kuhn_tree, tet)
        w = volumes[rows] / volumes[rows].sum()
        voigt = np.einsum("i,ijk->jk", w, fine_C[rows])
        reuss = np.linalg.inv(np.einsum("i,ijk->jk", w, np.linalg.inv(fine_C[rows])))
        C = result.tet_C[tet]
        scale = np.linalg.eigvalsh(C).max()
        assert np.linalg.eigvalsh(C).min() > 0.01 * scale, f"tet {tet}: coarse C not SPD"
        assert np.allclose(C, C.T)
        # Round-off allowance 1e-10: tets without free vertices give exactly the Voigt average.
        assert np.linalg.eigvalsh(C - reuss).min() >= -1e-10 * scale, f"tet {tet}: softer than Reuss"
        assert np.linalg.eigvalsh(voigt - C).min() >= -1e-10 * scale, f"tet {tet}: stiffer than Voigt"
        straddling += len(np.unique(fine_C[rows].reshape(len(w), -1), axis=0)) > 1
    assert straddling >= 3
    # The level-0 tet has free interior vertices: strictly inside both bounds.
    rows = fine_rows_of(kuhn_tree, 0)
    w = volumes[rows] / volumes[rows].sum()
    voigt = np.einsum("i,ijk->jk", w, fine_C[rows])
    reuss = np.linalg.inv(np.einsum("i,ijk->jk", w, np.linalg.inv(fine_C[rows])))
    scale = np.linalg.eigvalsh(result.tet_C[0]).max()
    assert np.linalg.eigvalsh(result.tet_C[0] - reuss).min() > 0.01 * scale
    assert np.linalg.eigvalsh(voigt - result.tet_C[0]).min() > 1e-4 * scale


def test_more_stiff_material_gives_a_stiffer_coarse_tet(kuhn_tree, two_material):
    (_, small), (_, large) = two_material[0.25], two_material[0.35]
    assert inclusion(kuhn_tree, 0.35).sum() > inclusion(kuhn_tree, 0.25).sum()
    gain = np.linalg.eigvalsh(large.tet_C[0] - small.tet_C[0])
    assert gain.min() > 0, f"more stiff material made tet 0 softer in some direction: {gain}"


def test_coarse_energy_equals_relaxed_fine_energy(kuhn_tree, two_material):
    fine_C, result = two_material[0.25]
    rng = np.random.default_rng(7)
    A = rng.normal(size=(3, 3))
    H = 1e-5 * (A + A.T) / np.abs(A + A.T).max()  # small symmetric displacement gradient
    e = fem.green_strain_voigt((np.eye(3) + H)[None])[0]
    coarse_energy = 0.5 * kuhn_tree.tet_rest_volume[0] * e @ result.tet_C[0] @ e
    fine_energy, _ = relax_subproblem(kuhn_tree, fine_C, 0, H)
    # StVK is linear only to O(|H|) = 1e-5 relative; the unrelaxed (Voigt) energy is ~16 % higher.
    assert fine_energy == pytest.approx(coarse_energy, rel=1e-4)
    voigt = np.einsum("i,ijk->jk", kuhn_tree.tet_rest_volume[fine_rows_of(kuhn_tree, 0)], fine_C) / \
        kuhn_tree.tet_rest_volume[0]
    assert 0.5 * kuhn_tree.tet_rest_volume[0] * e @ voigt @ e > 1.05 * fine_energy


@pytest.mark.parametrize("split", ["kuhn", "five"])
def test_cube_symmetry_merging_matches_solving_every_class(cube_tree, split):
    """Merged sub-problems must give what solving each translation class directly gives.

    Kuhn: an off-centre anisotropic inclusion (merges by the central inversion only).
    Five: the paper's split, whose corner tets are mirror images: with a centred ball, tets merge
    under reflections that reverse shear bases, and the ranges are not symmetric in +-alpha,
    so a wrong sign mapping would show.
    """
    if split == "kuhn":
        tree = cube_tree
        stiff = inclusion(tree, 0.35, centre=(0.3, 0.6, 0.5))
        fine_C = np.where(stiff[:, None, None], ORTHO, SOFT)
    else:
        tree = build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0), cube_split="five"), levels=3)
        stiff = inclusion(tree, 0.45, centre=(0.5, 0.5, 0.5))
        fine_C = np.where(stiff[:, None, None], STIFF, SOFT)
    fine_D = 0.02 * fine_C
    merged = precompute_levels(tree, fine_C, fine_D, cache_dir=None, log=quiet)
    direct = precompute_levels(tree, fine_C, fine_D, cache_dir=None, log=quiet, symmetry=False)
    assert merged.distinct_problems < direct.distinct_problems
    coarse = coarse_rows(tree)
    if split == "five":
        assert np.any(merged.alpha_upper[coarse] != -merged.alpha_lower[coarse])
    scale = np.abs(fine_C).max()
    np.testing.assert_allclose(merged.tet_C, direct.tet_C, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(merged.tet_D, direct.tet_D, rtol=0, atol=1e-10 * 0.02 * scale)
    np.testing.assert_array_equal(merged.strain_lower, direct.strain_lower)
    np.testing.assert_array_equal(merged.strain_upper, direct.strain_upper)
    for tet in range(int(tree.level_tet_start[-1])):
        a, b = merged.curve_for(tet), direct.curve_for(tet)
        np.testing.assert_allclose(a.stress, b.stress, rtol=1e-8, equal_nan=True)
        np.testing.assert_array_equal(a.alpha, b.alpha)


def test_viscosity_is_homogenized_like_C(cube_tree):
    stiff = inclusion(cube_tree, 0.35, centre=(0.3, 0.6, 0.5))
    fine_C = np.where(stiff[:, None, None], STIFF, SOFT)
    coarse = coarse_rows(cube_tree)
    # D proportional to C: the same linear problem, so the coarse D is the same multiple of the coarse C.
    proportional = precompute_levels(cube_tree, fine_C, 0.01 * fine_C, cache_dir=None, log=quiet)
    np.testing.assert_allclose(proportional.tet_D[coarse], 0.01 * proportional.tet_C[coarse], rtol=0,
                               atol=1e-9 * 0.01 * np.abs(fine_C).max())
    # Shear-only viscosity (singular D): a volumetric strain rate dissipates nothing, coarse or fine.
    fine_D = np.where(stiff[:, None, None], isotropic_viscosity(10.0), isotropic_viscosity(1.0))
    deviatoric = precompute_levels(cube_tree, fine_C, fine_D, cache_dir=None, log=quiet)
    volumetric = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    D = deviatoric.tet_D[coarse]
    assert np.abs(D @ volumetric).max() < 1e-6 * np.abs(D).max()
    assert np.linalg.eigvalsh(D).min() > -1e-9 * np.abs(D).max()
    # No viscosity at all: zero.
    none = precompute_levels(cube_tree, fine_C, np.zeros_like(fine_C), cache_dir=None, log=quiet)
    assert not np.any(none.tet_D)


# ---------------------------------------------------------------- cache

@pytest.fixture()
def cube_inputs(cube_tree):
    C = isotropic_stiffness(1e6, 0.3)
    return uniform(cube_tree, C), uniform(cube_tree, 0.01 * C)


def assert_same(a, b):
    for name, value in a.arrays().items():
        np.testing.assert_array_equal(value, b.arrays()[name], err_msg=name)


def test_cache_hit_returns_the_same_arrays(tmp_path, cube_tree, cube_inputs):
    first = precompute_levels(cube_tree, *cube_inputs, cache_dir=str(tmp_path), log=quiet)
    second = precompute_levels(cube_tree, *cube_inputs, cache_dir=str(tmp_path), log=quiet)
    assert not first.cache_hit and second.cache_hit
    assert_same(first, second)
    assert second.distinct_problems == first.distinct_problems
    np.testing.assert_array_equal(second.curve_for(7).stress, first.curve_for(7).stress)
    assert [f for f in os.listdir(tmp_path) if f.endswith(".tmp")] == []  # the atomic write left no debris


def test_a_one_level_tree_is_cached_too(tmp_path):
    """A tree of one level has no coarse tets: empty arrays, saved and read back all the same."""
    tree = build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), levels=1, quadratic=True)
    C = isotropic_stiffness(1e6, 0.3)
    first = precompute_levels(tree, uniform(tree, C), uniform(tree, 0.01 * C), cache_dir=str(tmp_path), log=quiet)
    second = precompute_levels(tree, uniform(tree, C), uniform(tree, 0.01 * C), cache_dir=str(tmp_path), log=quiet)
    assert not first.cache_hit and second.cache_hit
    assert_same(first, second)


def test_cache_misses_when_one_material_changes(tmp_path, cube_tree, cube_inputs):
    fine_C, fine_D = cube_inputs
    base = precompute_levels(cube_tree, fine_C, fine_D, cache_dir=str(tmp_path), log=quiet)
    changed = fine_C.copy()
    changed[5] = isotropic_stiffness(2e6, 0.3)
    other = precompute_levels(cube_tree, changed, fine_D, cache_dir=str(tmp_path), log=quiet)
    assert not other.cache_hit
    finest_row = int(cube_tree.level_tet_start[-1]) + 5
    ancestors = {int(cube_tree.tet_parent[finest_row]), int(cube_tree.tet_parent[cube_tree.tet_parent[finest_row]])}
    # Round-off aside (another representative may now stand for an unchanged tet), only the
    # changed tet and its ancestors move.
    change = np.abs(other.tet_C - base.tet_C).max(axis=(1, 2)) / np.abs(fine_C).max()
    differs = {int(t) for t in np.flatnonzero(change > 1e-9)}
    assert differs == ancestors | {finest_row}


KEY_CHANGES = {
    "fine C": lambda tree, C, D: dict(fine_C=C * 1.001),
    "fine D": lambda tree, C, D: dict(fine_D=D * 1.001),
    "linear_tol": lambda tree, C, D: dict(linear_tol=0.051),
    "samples": lambda tree, C, D: dict(samples=23),
    "symmetry": lambda tree, C, D: dict(symmetry=False),
    "geometry": lambda tree, C, D: dict(tree=build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.001)), levels=3)),
    "element order": lambda tree, C, D: dict(tree=build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), levels=3,
                                                                  quadratic=True)),
}


@pytest.mark.parametrize("change", list(KEY_CHANGES))
def test_a_change_to_each_key_input_recomputes(tmp_path, cube_tree, cube_inputs, change):
    """The cache key covers the fine C and D, linear_tol, the samples, the symmetry merging,
    the geometry and the element order (and the code, see the last test): a change to any
    one recomputes, the same inputs hit."""
    base = dict(tree=cube_tree, fine_C=cube_inputs[0], fine_D=cube_inputs[1], linear_tol=0.05, samples=24,
                symmetry=True)
    first = precompute_levels(**base, cache_dir=str(tmp_path), log=quiet)
    same = precompute_levels(**base, cache_dir=str(tmp_path), log=quiet)
    changed = dict(base, **KEY_CHANGES[change](cube_tree, *cube_inputs))
    other = precompute_levels(**changed, cache_dir=str(tmp_path), log=quiet)
    assert not first.cache_hit and same.cache_hit
    assert not other.cache_hit, f"a change of {change} was served from the cache"
    assert len([f for f in os.listdir(tmp_path) if f.endswith(".npz")]) == 2


def test_the_tests_never_use_the_project_cache():
    """conftest.py points every run of the session (and main.py's subprocesses) at a temporary
    folder, so stale constants in the project's .cache can never be served to a test."""
    from sim.runner import PROJECT_CACHE_DIR, default_cache_dir
    folder = default_cache_dir()
    assert os.path.abspath(folder) != os.path.abspath(PROJECT_CACHE_DIR)
    assert not os.path.abspath(folder).startswith(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cache_file(tmp_path):
    (name,) = [f for f in os.listdir(tmp_path) if f.endswith(".npz")]
    return os.path.join(tmp_path, name)


@pytest.mark.parametrize("damage", ["truncate", "overwrite", "valid archive, altered payload"])
def test_cache_recovers_from_a_damaged_file(tmp_path, cube_tree, cube_inputs, damage):
    good = precompute_levels(cube_tree, *cube_inputs, cache_dir=str(tmp_path), log=quiet)
    path = cache_file(tmp_path)
    data = open(path, "rb").read()
    if damage == "truncate":
        open(path, "wb").write(data[:len(data) // 2])
    elif damage == "overwrite":
        middle = len(data) // 2
        open(path, "wb").write(data[:middle] + bytes(b ^ 0xFF for b in data[middle:middle + 64]) + data[middle + 64:])
    else:  # a well-formed archive whose numbers changed: only the payload checksum can tell
        with np.load(path) as archive:
            arrays = {name: archive[name] for name in archive.files}
        arrays["tet_C"] = arrays["tet_C"] * 1.5
        np.savez(path, **arrays)
    lines = []
    recovered = precompute_levels(cube_tree, *cube_inputs, cache_dir=str(tmp_path), log=lines.append)
    assert not recovered.cache_hit
    assert any("recomputing" in line for line in lines), lines
    assert_same(good, recovered)
    again = precompute_levels(cube_tree, *cube_inputs, cache_dir=str(tmp_path), log=quiet)
    assert again.cache_hit  # the recomputed file replaced the damaged one


# ---------------------------------------------------------------- input checks, curves, plot

def test_degenerate_input_raises(cube_tree, cube_inputs):
    fine_C, fine_D = cube_inputs
    with pytest.raises(ValueError, match="shape"):
        precompute_levels(cube_tree, fine_C[:-1], fine_D, cache_dir=None, log=quiet)
    bad = fine_C.copy()
    bad[3] = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="finest tet .* not positive definite"):
        precompute_levels(cube_tree, bad, fine_D, cache_dir=None, log=quiet)
    bad = fine_D.copy()
    bad[0] = -fine_D[0]
    with pytest.raises(ValueError, match="fine_D .* semi-definite"):
        precompute_levels(cube_tree, fine_C, bad, cache_dir=None, log=quiet)
    nan = fine_C.copy()
    nan[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        precompute_levels(cube_tree, nan, fine_D, cache_dir=None, log=quiet)
    with pytest.raises(ValueError, match="linear_tol"):
        precompute_levels(cube_tree, fine_C, fine_D, linear_tol=0.0, cache_dir=None, log=quiet)
    with pytest.raises(ValueError, match="samples"):
        precompute_levels(cube_tree, fine_C, fine_D, samples=1, cache_dir=None, log=quiet)


def test_one_spd_check_separates_roundoff_from_defects():
    """check_spd (used for scene materials and precompute alike) accepts defects far below SPD_TOL
    of the largest entry (float64 roundoff) and refuses ones above it, naming the matrix of a stack."""
    C = isotropic_stiffness(1e6, 0.3)
    scale = np.abs(C).max()
    nudge = np.zeros((6, 6))
    nudge[0, 1] = scale
    check_spd(C + 1e-3 * SPD_TOL * nudge)
    with pytest.raises(NotSPDError, match="not symmetric"):
        check_spd(C + 10 * SPD_TOL * nudge)
    stack = np.stack([C, C, C - np.eye(6) * np.linalg.eigvalsh(C).min()])  # the last one is singular
    with pytest.raises(NotSPDError, match="not positive definite") as error:
        check_spd(stack)
    assert error.value.index == 2
    check_spd(isotropic_viscosity(1.0), semi=True)  # shear-only viscosity: PSD, not PD
    with pytest.raises(NotSPDError, match="not positive definite"):
        check_spd(isotropic_viscosity(1.0))
    with pytest.raises(NotSPDError, match="semi-definite"):
        check_spd(-isotropic_viscosity(1.0), semi=True)
    with pytest.raises(NotSPDError, match="NaN"):
        check_spd(np.full((6, 6), np.nan))


def test_curves_and_plot(tmp_path, cube_tree, cube_inputs):
    result = precompute_levels(cube_tree, *cube_inputs, samples=12, cache_dir=None, log=quiet)
    curves = result.curve_for(3)
    assert curves.stress.shape == (6, 2, 12)
    assert np.all(curves.alpha[:, 0] > 0) and np.all(curves.alpha[:, 1] < 0)
    # A homogeneous body: the homogenized stress is the coarse element's at every sample taken.
    sampled = ~np.isnan(curves.stress)
    np.testing.assert_allclose(curves.stress[sampled], curves.coarse[sampled], rtol=1e-9)
    with pytest.raises(ValueError, match="finest"):
        result.curve_for(int(cube_tree.level_tet_start[-1]))
    path = plot_curves(result, 3, str(tmp_path / "fig1.png"))
    with open(path, "rb") as image:
        assert image.read(8) == b"\x89PNG\r\n\x1a\n"


def test_cache_key_covers_the_precompute_code(tmp_path, monkeypatch):
    """Editing any source of precompute/ (or hierarchy/shape.py) changes the digest the cache key starts from, so
    constants computed by older code are never served (no version to bump by hand)."""
    import shutil

    copy = tmp_path / "precompute"
    shutil.copytree(os.path.dirname(cache.__file__), copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert cache.source_digest(str(copy)) == cache.SOURCE_DIGEST
    with open(copy / "solve.py", "a") as handle:
        handle.write("\n# a change in the procedure\n")
    assert cache.source_digest(str(copy)) != cache.SOURCE_DIGEST
    # The element math of the sub-problems (hierarchy/shape.py) is part of the procedure too.
    shape = tmp_path / "shape.py"
    shutil.copy(cache.SHAPE_SOURCE, shape)
    with open(shape, "a") as handle:
        handle.write("\n# another quadrature rule\n")
    assert cache.source_digest(extra=(str(shape),)) != cache.SOURCE_DIGEST
    tree = build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), 2)
    C = np.zeros((tree.level_tet_count[-1], 6, 6))
    key = cache.cache_key(tree, C, C, 0.05, 8, True)
    monkeypatch.setattr(cache, "SOURCE_DIGEST", cache.source_digest(str(copy)))
    assert cache.cache_key(tree, C, C, 0.05, 8, True) != key
