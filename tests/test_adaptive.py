"""Level switching at run time (paper 5, docs/method.md): the cut, hanging vertices, masses,
momentum, closed surfaces, no flicker, locality, and agreement with the uniform pipeline.

These tests drive the Simulator with hand-made constants (the fine C at every level and
a chosen admissible strain range), so they check the switching machinery itself,
independently of the precompute numbers.
"""
import numpy as np
import pytest

from sim.backend import init_taichi
from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.materials import isotropic_stiffness
from sim.model import Constants
from sim.simulator import Simulator
from sim.switching import SwitchingOptions
from sim.surface import SurfaceBuilder

LEVELS = 3
E, NU, RHO = 1.0e5, 0.3, 1000.0
STRAIN_RANGE = 0.01  # admissible |Green strain| per component on coarse levels
CANTILEVER_E = 1.0e7


def make_constants(tree, strain_range=STRAIN_RANGE, viscosity_time=2e-3, youngs=E):
    T = tree.tet_count
    C = np.broadcast_to(isotropic_stiffness(youngs, NU), (T, 6, 6)).copy()
    D = viscosity_time * C
    lower = np.full((T, 6), -strain_range)
    upper = np.full((T, 6), strain_range)
    finest = tree.tet_level == tree.finest_level
    lower[finest], upper[finest] = -np.inf, np.inf
    return Constants.from_per_tet(C, D, lower, upper)


@pytest.fixture(scope="module")
def tree():
    init_taichi("cpu", "f64")
    vertices, tets = box_mesh((4, 1, 1), (1.0, 0.25, 0.25))
    return build_hierarchy(vertices, tets, LEVELS)


@pytest.fixture(scope="module")
def free_sim(tree):
    """A free body (nothing fixed, no gravity): momentum must be conserved."""
    fixed = np.zeros(tree.vertex_count, dtype=bool)
    return Simulator(tree, make_constants(tree), np.full(tree.tet_count, RHO), fixed, gravity=(0, 0, 0))


@pytest.fixture(scope="module")
def cantilever_sim(tree):
    fixed = tree.vertex_rest[:, 0] <= 1e-9
    # Stiff enough for small strains (beam theory: 1.2% at the root, 0 at the tip); damping
    # about 2x the first bending frequency (25 rad/s) so it settles in a fraction of a second.
    constants = make_constants(tree, strain_range=0.004, viscosity_time=2e-4, youngs=CANTILEVER_E)
    return Simulator(tree, constants, np.full(tree.tet_count, RHO), fixed, gravity=(0, -9.81, 0), damping=50.0)


def stable_dt(tree, youngs=E):
    h = 0.25 / 4 / np.sqrt(3)  # smallest altitude scale of the finest Kuhn tets
    c = np.sqrt(np.linalg.eigvalsh(isotropic_stiffness(youngs, NU)).max() / RHO)
    return 0.3 * h / c


def assert_cut(tree, active):
    """Exactly one active tet on every root-to-leaf path."""
    finest = np.arange(tree.level_tet_start[-1], tree.tet_count)
    hits = np.zeros(len(finest), dtype=int)
    t = finest.copy()
    for _ in range(tree.level_count):
        hits += active[np.maximum(t, 0)] & (t >= 0)
        t = np.where(t >= 0, tree.tet_parent[np.maximum(t, 0)], -1)
    assert np.all(hits == 1), f"{np.sum(hits != 1)} leaves not covered exactly once"


def momentum(sim, angular=False):
    """Linear momentum of the degrees of freedom, or with angular=True both, (6,)."""
    m, v = sim.active.vertex_mass.to_numpy(), sim.state.v.to_numpy()
    dof = (sim.active.vertex_used.to_numpy() == 1) & (sim.active.vertex_hanging.to_numpy() == 0)
    p = (m[dof, None] * v[dof]).sum(axis=0)
    if not angular:
        return p
    x = sim.state.x.to_numpy()
    return np.concatenate([p, np.cross(x[dof], m[dof, None] * v[dof]).sum(axis=0)])


def assert_hanging_on_midpoints(tree, sim):
    hanging = np.flatnonzero(sim.active.vertex_hanging.to_numpy())
    x = sim.state.x.to_numpy()
    a, b = tree.vertex_parent_edge[hanging, 0], tree.vertex_parent_edge[hanging, 1]
    gap = np.abs(x[hanging] - 0.5 * (x[a] + x[b])).max(initial=0.0)
    assert gap < 1e-12, f"hanging vertex off its parent edge midpoint by {gap}"


def random_velocities(tree, seed, scale):
    rng = np.random.default_rng(seed)
    # a smooth random field (affine + a bending mode) plus noise, so strains vary in space
    X = tree.vertex_rest
    A = rng.normal(size=(3, 3)) * scale
    bend = np.outer(np.sin(np.pi * X[:, 0]), rng.normal(size=3)) * scale
    return X @ A.T + bend + rng.normal(size=X.shape) * 0.2 * scale


def test_random_run_keeps_cut_mass_momentum_and_midpoints(tree, free_sim):
    """A long free run with random velocities: after every switch the active set is a cut,
    total mass is rho V, every hanging vertex sits on its parent edge's midpoint; linear and
    angular momentum are unchanged to round-off by every switch: lumped masses change when
    elements switch, and a rigid-body velocity correction of the switched nodes puts both
    back (before it, coarsenings moved momentum by up to 2 % of its scale)."""
    sim = free_sim
    sim.reset(0)
    sim.state.v.from_numpy(random_velocities(tree, 1, 0.5))
    body_mass = RHO * tree.tet_rest_volume[tree.tet_level == 0].sum()
    scale = body_mass * np.abs(sim.state.v.to_numpy()).max()
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.5, recovery_tol=None)
    dt = stable_dt(tree)
    refinements = coarsenings = 0
    for step in range(600):
        before = momentum(sim, angular=True)
        r, c = sim.switch_levels(options)
        after = momentum(sim, angular=True)
        if r or c:
            assert_cut(tree, sim.state.tet_active.to_numpy().astype(bool))
            assert sim.active.vertex_mass.to_numpy().sum() == pytest.approx(body_mass, rel=1e-12)
            assert_hanging_on_midpoints(tree, sim)
            # f64 round-off; the lever arm of the angular part is at most the body length, 1 m
            assert np.abs(after - before).max() <= 1e-11 * scale, (r, c, before, after)
        refinements += r
        coarsenings += c
        sim.advance(dt)
        assert_hanging_on_midpoints(tree, sim)
    assert refinements > 0 and coarsenings > 0, "the run must exercise both kinds of switch"


def test_refinement_only_conserves_momentum_exactly(tree, free_sim):
    """Refining from level 0 to 1 to 2 under a random velocity field: momentum identical to round-off."""
    sim = free_sim
    sim.reset(0)
    sim.state.v.from_numpy(random_velocities(tree, 2, 1.0))
    sim.advance(stable_dt(tree))
    p0 = momentum(sim)
    strain_always_fails = SwitchingOptions(max_level=LEVELS - 1, hysteresis=1e-9, coarsen_tol=1e-9)
    # an empty range makes every coarse tet fail its condition; the tiny hysteresis blocks coarsening
    sim.model.set_upper_bounds(np.full(6, -1.0))
    try:
        for _ in range(2):
            r, c = sim.switch_levels(strain_always_fails)
            assert r > 0 and c == 0
        assert sim.stats()["active_per_level"][-1] == tree.level_tet_count[-1]
        np.testing.assert_allclose(momentum(sim), p0, rtol=0, atol=1e-12 * np.abs(p0).max())
    finally:
        reset_ranges(tree, sim)


def reset_ranges(tree, sim):
    sim.set_constants(make_constants(tree))


def test_surface_is_closed_with_mixed_levels(tree, free_sim):
    """With levels mixed (hanging vertices present) the surface triangles form a closed
    manifold: every undirected edge is shared by exactly two triangles, and the enclosed
    volume (divergence theorem) equals the body's."""
    sim = free_sim
    active = np.zeros(tree.tet_count, dtype=bool)
    active[tree.tet_level == 0] = True
    # refine level-0 tet 0 twice deep and tet 5 once: levels 0, 1 and 2 side by side
    for t in (0, 5):
        active[t] = False
        children = tree.tet_first_child[t] + np.arange(8)
        active[children] = True
    active[children[0]] = False
    grandchildren = tree.tet_first_child[children[0]] + np.arange(8)
    active[grandchildren] = True
    sim.reset(0)
    sim.set_active(active)
    assert sim.stats()["hanging"] > 0
    needed = (sim.active.vertex_used.to_numpy() | sim.active.vertex_hanging.to_numpy()).astype(bool)
    tris, _ = SurfaceBuilder(tree).triangles(active, needed)
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), f"{np.sum(counts != 2)} surface edges not shared by two triangles"
    x = tree.vertex_rest[tris]
    volume = np.einsum("ij,ij->i", x[:, 0], np.cross(x[:, 1], x[:, 2])).sum() / 6.0
    assert volume == pytest.approx(1.0 * 0.25 * 0.25, rel=1e-12)


def test_always_refine_matches_uniform_finest(tree, free_sim):
    """Adaptive forced to the finest level (every coarse condition fails, coarsening off)
    reproduces the uniform finest pipeline from the same state: the same kernels on the
    same set, so the trajectories agree to round-off (only the order of atomic force
    sums may differ, ~1e-16 relative per step in f64)."""
    sim = free_sim
    dt = stable_dt(tree)
    never_coarsen = SwitchingOptions(max_level=LEVELS - 1, hysteresis=1e-9, coarsen_tol=1e-9)
    sim.reset(0)
    sim.state.v.from_numpy(random_velocities(tree, 3, 0.3))
    sim.model.set_upper_bounds(np.full(6, -1.0))  # zero strain fails
    try:
        sim.switch_levels(never_coarsen)
        sim.switch_levels(never_coarsen)
        assert sim.stats()["active_per_level"][-1] == tree.level_tet_count[-1]
        start_velocity = sim.state.v.to_numpy()
        for _ in range(200):
            assert sim.switch_levels(never_coarsen) == (0, 0)
            sim.advance(dt)
        adaptive = sim.state.x.to_numpy()
    finally:
        reset_ranges(tree, sim)
    sim.reset(LEVELS - 1)
    sim.state.v.from_numpy(start_velocity)
    for _ in range(200):
        sim.advance(dt)
    uniform = sim.state.x.to_numpy()
    used = sim.active.vertex_used.to_numpy().astype(bool)
    moved = np.abs(uniform[used] - tree.vertex_rest[used]).max()
    assert moved > 1e-3, "the run must actually move"
    np.testing.assert_allclose(adaptive[used], uniform[used], rtol=0, atol=1e-12)


def test_rest_never_switches(tree, free_sim):
    """No load, no motion: from level 0 nothing ever switches; from the finest level the
    body coarsens to level 0 (all strains are zero) and then never switches again."""
    sim = free_sim
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.25, recovery_tol=0.5)
    dt = stable_dt(tree)
    sim.reset(0)
    for _ in range(50):
        assert sim.switch_levels(options) == (0, 0)
        sim.advance(dt)
    sim.reset(LEVELS - 1)
    sim.compute_forces()  # strains of the active set
    history = []
    for _ in range(50):
        history.append(sim.switch_levels(options))
        sim.advance(dt)
    assert history[0][1] > 0 and sum(r for r, _ in history) == 0
    assert sim.stats()["active_per_level"] == [tree.level_tet_count[0], 0, 0]
    assert all(h == (0, 0) for h in history[2:])


def test_constant_load_settles_and_refines_locally(tree, cantilever_sim):
    """A damped cantilever under gravity reaches a steady set of levels (no switches over
    the last 300 steps), refined at the clamped root where the bending strain is largest
    and still coarse (level 0) at the free end."""
    sim = cantilever_sim
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.25, recovery_tol=None)
    dt = stable_dt(tree, CANTILEVER_E)
    sim.reset(0)
    switches = []
    for step in range(6000):
        switches.append(sum(sim.switch_levels(options)))
        sim.advance(dt)
    assert sum(switches[-300:]) == 0, f"still switching: {sum(switches[-300:])} in the last 300 steps"
    active = sim.state.tet_active.to_numpy().astype(bool)
    centroid_x = tree.vertex_rest[tree.tet_vertices].mean(axis=1)[:, 0]
    root = active & (centroid_x < 0.25)
    tip = active & (centroid_x > 0.75)
    assert tree.tet_level[root].max() > 0, "the root must refine"
    assert np.all(tree.tet_level[tip] == 0), "the free end must stay coarse"


def test_light_passes_check_the_condition_alone(tree, free_sim):
    """Between full passes (Levels.recovery_every) a pass checks the level selection condition
    alone: it still refines a tet that fails it, but neither refines by the recovery indicator
    nor coarsens, both of which a full pass from the same state does."""
    sim = free_sim
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.25, recovery_tol=0.05)
    # at rest on the finest level every family may coarsen: only a full pass does
    sim.reset(LEVELS - 1)
    sim.compute_forces()
    assert sim.switch_levels(options, full=False) == (0, 0)
    assert sim.switch_levels(options).coarsened > 0
    # a bend at level 0 within the strain range (0.01): only the indicator refines, on a full pass
    sim.reset(0)
    X = tree.vertex_rest
    bent = X.copy()
    bent[:, 1] += 0.01 * (X[:, 0] - 0.5) ** 2
    sim.set_positions(bent)
    sim.compute_forces()
    strain = np.abs(sim.tet_strain()[tree.tet_level == 0]).max()
    assert 1e-3 < strain < STRAIN_RANGE, strain
    assert sim.switch_levels(options, full=False) == (0, 0)
    assert sim.switch_levels(options).refined > 0
    # the condition refines on a light pass too: an empty range fails everywhere
    sim.reset(0)
    sim.model.set_upper_bounds(np.full(6, -1.0))
    try:
        assert sim.switch_levels(options, full=False).refined == tree.level_tet_count[0]
    finally:
        reset_ranges(tree, sim)


def test_full_and_light_passes_alternate_as_the_options_say():
    """sim.schedule.full_pass, which the host and the serial launch both call: every
    recovery_every-th pass from the first is full; without the indicator every pass is."""
    for every in (1, 2, 3):
        options = SwitchingOptions(max_level=1, recovery_tol=0.2, recovery_every=every)
        assert [options.full_pass(i) for i in range(7)] == [i % every == 0 for i in range(7)]
    assert SwitchingOptions(max_level=1, recovery_tol=None, recovery_every=3).full_every == 1
