"""Precompute (paper 4, DESIGN.md 5): coarse C and D, level selection conditions, cache.

Exact answers used here:
- a homogeneous body has homogeneous fine fields under the kinematic boundary condition,
  so every level gives back the fine C and D, and the admissible range follows in closed
  form from P = F S(E(F)) with F = I + alpha H uniform;
- with the whole boundary held, an inhomogeneous tet's C is the upper (kinematic) estimate:
  Reuss <= C <= Voigt as quadratic forms, and C grows when stiffer material replaces softer;
- the linear homogenization is energy-consistent (Hill-Mandel): 0.5 V e.C.e is the relaxed
  fine energy, up to the StVK nonlinearity, O(|e|) relative.
"""
import os

import numpy as np
import pytest

from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from precompute import plot_curves, precompute_levels, relax_subproblem
from precompute import fem
from precompute.solve import BASES
from precompute.voigt import SPD_TOL, NotSPDError, check_spd
from sim.materials import (isotropic_stiffness, isotropic_viscosity, orthotropic_stiffness, rotate_stiffness,
                           rotation_matrix)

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
def kuhn_tree():
    """A single Kuhn tet, 4 levels: the level-0 sub-problem has 512 fine tets and 35 free vertices."""
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    return build_hierarchy(vertices, np.array([[0, 1, 2, 3]]), levels=4)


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


def closed_form_deviation(C, slot, alpha):
    """(|P - L|, |L|) for the uniform F = I + alpha H_slot: StVK stress vs the linear prediction L."""
    F = np.eye(3) + alpha * BASES[slot]
    P = F @ fem.tensor_from_voigt(C @ fem.green_strain_voigt(F[None])[0])
    engineering = 2.0 if slot >= 3 else 1.0
    L = fem.tensor_from_voigt(alpha * engineering * C[:, slot])
    return np.linalg.norm(P - L), np.linalg.norm(L)


def closed_form_limit(C, slot, sign, alphas, tol):
    """Largest sampled |alpha| whose homogeneous StVK stress stays within tol of alpha C e (all below too)."""
    limit = alphas[0]
    for a in alphas:
        error, linear = closed_form_deviation(C, slot, sign * a)
        if error > tol * linear:
            break
        limit = a
    return limit


# ---------------------------------------------------------------- element math

def test_element_gradient_and_hessian_match_finite_differences():
    rng = np.random.default_rng(3)
    unit = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    rest = unit + 0.1 * rng.normal(size=(2, 4, 3))  # two seeded, well-shaped, positively oriented tets
    G, V = fem.shape_gradients(rest)
    C = np.stack([ORTHO, STIFF])
    x = rest + 0.2 * rng.normal(size=rest.shape)
    energy, gradient, F, P, Sv = fem.element_state(x, G, V, C)
    hessian = fem.element_hessian(F, G, V, C, Sv)
    h = 1e-6
    for dof in range(12):
        plus, minus = x.reshape(2, 12).copy(), x.reshape(2, 12).copy()
        plus[:, dof] += h
        minus[:, dof] -= h
        e_plus, g_plus, *_ = fem.element_state(plus.reshape(2, 4, 3), G, V, C)
        e_minus, g_minus, *_ = fem.element_state(minus.reshape(2, 4, 3), G, V, C)
        np.testing.assert_allclose(gradient[:, dof], (e_plus - e_minus) / (2 * h), rtol=1e-6,
                                   atol=1e-6 * np.abs(gradient).max())
        np.testing.assert_allclose(hessian[:, :, dof], (g_plus - g_minus) / (2 * h), rtol=1e-5,
                                   atol=1e-6 * np.abs(hessian).max())
    # The force on vertices 1..3 is -V P Dm^-T (DESIGN.md 3).
    Dm = np.stack([rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0], rest[:, 3] - rest[:, 0]], axis=2)
    H = -V[:, None, None] * P @ np.swapaxes(np.linalg.inv(Dm), 1, 2)
    np.testing.assert_allclose(-gradient.reshape(2, 4, 3)[:, 1:], np.swapaxes(H, 1, 2), rtol=1e-12,
                               atol=1e-12 * np.abs(H).max())


# ---------------------------------------------------------------- homogeneous bodies

@pytest.mark.parametrize("name, C", [("isotropic", isotropic_stiffness(1e6, 0.3)), ("rotated orthotropic", ORTHO)])
def test_homogeneous_body_gives_back_fine_C_and_D_at_every_level(cube_tree, name, C):
    D = 0.01 * C  # stiffness-proportional damping, 10 ms
    result = precompute_levels(cube_tree, uniform(cube_tree, C), uniform(cube_tree, D), cache_dir=None, log=quiet)
    coarse = coarse_rows(cube_tree)
    error_C = np.abs(result.tet_C[coarse] - C).max() / np.abs(C).max()
    error_D = np.abs(result.tet_D[coarse] - D).max() / np.abs(D).max()
    assert error_C < 1e-6, f"{name}: coarse C off by {error_C:.3g} relative"
    assert error_D < 1e-6, f"{name}: coarse D off by {error_D:.3g} relative"
    fine = slice(int(cube_tree.level_tet_start[-1]), None)
    assert np.array_equal(result.tet_C[fine], uniform(cube_tree, C))
    assert np.all(np.isneginf(result.strain_lower[fine])) and np.all(np.isposinf(result.strain_upper[fine]))
    assert np.all(result.strain_lower[coarse] < 0) and np.all(result.strain_upper[coarse] > 0)


@pytest.mark.parametrize("C", [isotropic_stiffness(1e6, 0.3), ORTHO], ids=["isotropic", "rotated orthotropic"])
def test_homogeneous_range_matches_the_closed_form(cube_tree, C):
    """The relaxed body stays affine, so the range is that of one uniformly strained StVK point.

    The anisotropic case matters: only there is P = F S unsymmetric under a shear basis."""
    tol = 0.05
    result = precompute_levels(cube_tree, uniform(cube_tree, C), np.zeros((finest_count(cube_tree), 6, 6)),
                               linear_tol=tol, cache_dir=None, log=quiet)
    alphas = result.curves.alpha
    for tet in (0, 5, 6, 47):  # both coarse levels, several orientations
        for slot in range(6):
            upper = closed_form_limit(C, slot, +1, alphas, tol)
            lower = closed_form_limit(C, slot, -1, alphas, tol)
            assert result.alpha_upper[tet, slot] == pytest.approx(upper, rel=1e-12)
            assert result.alpha_lower[tet, slot] == pytest.approx(-lower, rel=1e-12)
            # Green-strain terms: E_xx = a + a^2 / 2 for a normal basis, gamma = 2 a for a shear basis.
            expected = (upper + 0.5 * upper ** 2, -lower + 0.5 * lower ** 2) if slot < 3 else (2 * upper, -2 * lower)
            assert result.strain_upper[tet, slot] == pytest.approx(expected[0], rel=1e-12)
            assert result.strain_lower[tet, slot] == pytest.approx(expected[1], rel=1e-12)
            # The sampled deviations themselves (the full, unsymmetric P enters the criterion).
            curves = result.curve_for(tet)
            for side in (0, 1):
                sampled = ~np.isnan(curves.error[slot, side])
                assert sampled.sum() >= 10
                expected_error = [closed_form_deviation(C, slot, a)[0] for a in curves.alpha[slot, side, sampled]]
                np.testing.assert_allclose(curves.error[slot, side, sampled], expected_error, rtol=1e-6)
    # A homogeneous body is linear only for a few percent of strain at 5 %.
    assert np.all((0.005 < result.strain_upper[0]) & (result.strain_upper[0] < 0.1))


def test_admissible_range_shrinks_with_the_tolerance(cube_tree):
    fine_C = uniform(cube_tree, ORTHO)
    fine_D = np.zeros_like(fine_C)
    loose = precompute_levels(cube_tree, fine_C, fine_D, linear_tol=0.05, cache_dir=None, log=quiet)
    tight = precompute_levels(cube_tree, fine_C, fine_D, linear_tol=0.01, cache_dir=None, log=quiet)
    coarse = coarse_rows(cube_tree)
    assert np.all(tight.strain_upper[coarse] < loose.strain_upper[coarse])
    assert np.all(tight.strain_lower[coarse] > loose.strain_lower[coarse])
    assert np.all(tight.strain_lower[coarse] < 0) and np.all(tight.strain_upper[coarse] > 0)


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
    # At the smallest sample the homogenized stress is the linear prediction.
    np.testing.assert_allclose(curves.stress[:, :, 0], curves.linear[:, :, 0], rtol=2e-3)
    with pytest.raises(ValueError, match="finest"):
        result.curve_for(int(cube_tree.level_tet_start[-1]))
    path = plot_curves(result, 3, str(tmp_path / "fig1.png"))
    with open(path, "rb") as image:
        assert image.read(8) == b"\x89PNG\r\n\x1a\n"


def test_cache_key_covers_the_precompute_code(tmp_path, monkeypatch):
    """Editing any source of precompute/ changes the digest the cache key starts from, so
    constants computed by older code are never served (no version to bump by hand)."""
    import shutil

    from precompute import cache
    copy = tmp_path / "precompute"
    shutil.copytree(os.path.dirname(cache.__file__), copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert cache.source_digest(str(copy)) == cache.SOURCE_DIGEST
    with open(copy / "solve.py", "a") as handle:
        handle.write("\n# a change in the procedure\n")
    assert cache.source_digest(str(copy)) != cache.SOURCE_DIGEST
    from hierarchy.mesh import box_mesh
    from hierarchy.tree import build_hierarchy
    tree = build_hierarchy(*box_mesh((1, 1, 1), (1.0, 1.0, 1.0)), 2)
    C = np.zeros((tree.level_tet_count[-1], 6, 6))
    key = cache.cache_key(tree, C, C, 0.05, 8, True)
    monkeypatch.setattr(cache, "SOURCE_DIGEST", cache.source_digest(str(copy)))
    assert cache.cache_key(tree, C, C, 0.05, 8, True) != key
