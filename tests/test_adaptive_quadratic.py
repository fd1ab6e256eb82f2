"""Mixed levels of quadratic tets (docs/method.md): hanging nodes follow the
coarse element's quadratic trace, so an imposed quadratic field is reproduced exactly across
level interfaces (differences of 1 and 2), forces on the degrees of freedom are minus the
gradient of the constrained energy, refinement leaves the displacement field (and, in the
small-strain regime, the energy) unchanged, and random switching keeps the cut, the masses
and a watertight surface.
"""
import numpy as np
import pytest

from sim.backend import init_taichi
from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.elements import shape
from sim.materials import isotropic_stiffness
from sim.model import Constants
from sim.simulator import Simulator
from sim.surface import SurfaceBuilder
from sim.switching import SwitchingOptions
from tests.test_adaptive import assert_cut, momentum

E, NU, RHO = 1.0e5, 0.3, 1000.0
LEVELS = 3
ROUNDOFF = 1e-10   # f64


@pytest.fixture(scope="module")
def tree():
    init_taichi("cpu", "f64")
    vertices, tets = box_mesh((4, 1, 1), (1.0, 0.25, 0.25))
    return build_hierarchy(vertices, tets, LEVELS, quadratic=True)


@pytest.fixture(scope="module")
def sim(tree):
    T = tree.tet_count
    C = np.broadcast_to(isotropic_stiffness(E, NU), (T, 6, 6)).copy()
    lower, upper = np.full((T, 6), -0.01), np.full((T, 6), 0.01)
    finest = tree.tet_level == tree.finest_level
    lower[finest], upper[finest] = -np.inf, np.inf
    constants = Constants.from_per_tet(C, 2e-3 * C, lower, upper)
    return Simulator(tree, constants, np.full(T, RHO), np.zeros(tree.vertex_count, dtype=bool), gravity=(0, 0, 0))


def random_cut(tree, rng, p1=0.5, p2=0.5):
    """A cut with level differences up to 2: each level-0 tet refines with probability p1,
    each child then with probability p2."""
    active = np.zeros(tree.tet_count, dtype=bool)
    for t in np.flatnonzero(tree.tet_level == 0):
        if rng.random() >= p1:
            active[t] = True
            continue
        for c in range(tree.tet_first_child[t], tree.tet_first_child[t] + 8):
            if rng.random() < p2:
                active[tree.tet_first_child[c]:tree.tet_first_child[c] + 8] = True
            else:
                active[c] = True
    return active


def quadratic_field(X, rng, scale=0.02):
    """u(X) = B X + X^T A X per component, and its gradient as a function of position."""
    B = rng.normal(size=(3, 3)) * scale
    A = rng.normal(size=(3, 3, 3)) * scale
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    return X @ B.T + np.einsum("ijk,nj,nk->ni", A, X, X), lambda P: B[None] + 2.0 * np.einsum("ijk,nk->nij", A, P)


def level_differences(tree, active):
    """Largest level difference between active tets that share a vertex."""
    finest = np.full(tree.vertex_count, -1)
    coarsest = np.full(tree.vertex_count, 99)
    tets = np.flatnonzero(active)
    for j in range(4):
        np.maximum.at(finest, tree.tet_vertices[tets, j], tree.tet_level[tets])
        np.minimum.at(coarsest, tree.tet_vertices[tets, j], tree.tet_level[tets])
    used = finest >= 0
    return int((finest[used] - coarsest[used]).max())


def voigt_green_strain(F):
    Et = 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))
    return np.stack([Et[..., 0, 0], Et[..., 1, 1], Et[..., 2, 2], 2 * Et[..., 1, 2], 2 * Et[..., 0, 2],
                     2 * Et[..., 0, 1]], axis=-1)


def test_quadratic_field_is_reproduced_across_level_interfaces(tree, sim):
    """Interpolation patch test on mixed cuts (level differences 1 and 2): with a quadratic
    field on the degrees of freedom, the hanging nodes resolve onto it exactly and every
    quadrature point of every active tet sees the field's exact Green strain."""
    rng = np.random.default_rng(0)
    X = tree.vertex_rest
    seen = set()
    for p2 in (0.0, 0.5, 0.7):
        active = random_cut(tree, rng, p2=p2)
        seen.add(level_differences(tree, active))
        sim.set_active(active)
        u, grad = quadratic_field(X, rng)
        hanging = sim.active.vertex_hanging.to_numpy().astype(bool)
        assert hanging.any()
        x = X + u
        x[hanging] += 0.1   # wrong on purpose: the constraint must put them back
        sim.set_positions(x)
        assert np.abs(sim.state.x.to_numpy()[hanging] - (X + u)[hanging]).max() < ROUNDOFF
        sim.compute_forces()
        measured = sim.point_strains()
        tets = np.flatnonzero(active)
        corners = X[tree.tet_vertices[tets]]
        for q, l in enumerate(shape.QUADRATURE_BARY):
            exact = voigt_green_strain(np.eye(3) + grad(np.einsum("k,tkd->td", l, corners)))
            assert np.abs(measured[tets, q] - exact).max() < ROUNDOFF
    assert seen >= {1, 2}, f"the cuts must include level differences of 1 and 2, saw {seen}"


def test_forces_are_minus_the_gradient_of_the_constrained_energy(tree, sim):
    rng = np.random.default_rng(1)
    sim.set_active(random_cut(tree, rng))
    X = tree.vertex_rest
    u, _ = quadratic_field(X, rng, 0.01)
    x = X + u + 2e-3 * rng.normal(size=X.shape)
    sim.set_positions(x)
    x = sim.state.x.to_numpy()
    forces = sim.constrained_forces()
    used = sim.active.vertex_used.to_numpy().astype(bool)
    hanging = sim.active.vertex_hanging.to_numpy().astype(bool)
    dofs = np.flatnonzero(used & ~hanging)
    masters = np.unique(tree.vertex_master[hanging])
    picks = np.concatenate([rng.choice(np.intersect1d(dofs, masters), 6, replace=False), rng.choice(dofs, 4)])
    h = 1e-6
    scale = np.abs(forces[dofs]).max()
    for i in picks:
        for axis in range(3):
            energies = []
            for sign in (1, -1):
                y = x.copy()
                y[i, axis] += sign * h
                sim.set_positions(y)          # the hanging nodes follow their masters
                energies.append(sim.elastic_energy())
            gradient = (energies[0] - energies[1]) / (2 * h)
            assert forces[i, axis] == pytest.approx(-gradient, rel=1e-5, abs=1e-7 * scale), (i, axis)
    assert np.abs(forces[hanging]).max() == 0.0, "forces on hanging nodes must have gone to the masters"


def force_refine(sim, tets):
    """Refine the given active tets through the switcher's own apply step."""
    marks = sim.switcher.tet_switch.to_numpy()
    marks[tets] = 1
    sim.switcher.tet_switch.from_numpy(marks)
    sim._take_counts(sim.apply_switches())


def test_refinement_keeps_the_displacement_field_and_the_small_strain_energy(tree, sim):
    """The children's new nodes take the parent's quadratic interpolant: every node that
    existed keeps its position, the new ones lie on the parent's field, and the elastic
    energy (small strain: StVK's quartic terms are 1e-6 of it) is unchanged."""
    rng = np.random.default_rng(2)
    X = tree.vertex_rest
    sim.set_active(random_cut(tree, rng, p1=0.3, p2=0.3))
    x = X + 1e-6 * np.sin(3 * X[:, [1, 2, 0]]) + 1e-6 * rng.normal(size=X.shape)  # any field, not quadratic
    sim.set_positions(x)
    before = sim.state.x.to_numpy()
    needed_before = (sim.active.vertex_used.to_numpy() | sim.active.vertex_hanging.to_numpy()).astype(bool)
    energy_before = sim.elastic_energy()
    active = sim.state.tet_active.to_numpy().astype(bool)
    coarse = np.flatnonzero(active & (tree.tet_level < tree.finest_level))
    chosen = rng.choice(coarse, max(1, len(coarse) // 3), replace=False)
    force_refine(sim, chosen)
    after = sim.state.x.to_numpy()
    assert np.array_equal(after[needed_before], before[needed_before]), "existing nodes must not move"
    for t in chosen:   # the children's nodes lie on the parent's quadratic field
        children = np.arange(tree.tet_first_child[t], tree.tet_first_child[t] + 8)
        nodes = np.unique(tree.tet_nodes[children])
        l = np.array([np.linalg.solve(np.vstack([X[tree.tet_vertices[t]].T, np.ones(4)]), np.append(X[n], 1.0))
                      for n in nodes])
        interpolant = shape.shape_values(l) @ before[tree.tet_nodes[t]]
        assert np.abs(after[nodes] - interpolant).max() < ROUNDOFF
    assert sim.elastic_energy() == pytest.approx(energy_before, rel=1e-5)


def closed_surface(tree, sim):
    """Every edge of the drawn surface is shared by exactly two triangles."""
    active = sim.state.tet_active.to_numpy().astype(bool)
    needed = (sim.active.vertex_used.to_numpy() | sim.active.vertex_hanging.to_numpy()).astype(bool)
    tris, _ = SurfaceBuilder(tree).triangles(active, needed)
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return np.all(counts == 2)


def test_random_switching_keeps_cut_masses_conformity_and_a_watertight_surface(tree, sim):
    """A free run with random velocities and level switching: after every switch the active
    set is a cut, the masses are positive and sum to rho V, every hanging node lies on its
    coarse element's quadratic trace, its masters are maintained, the surface is closed, and
    linear and angular momentum are unchanged to round-off (the rigid-body correction); the
    kinetic energy change of one switch is measured and stays below 5 %."""
    rng = np.random.default_rng(3)
    sim.reset(1)   # level 1 coarsens first where the field is smooth, then refines as the strains grow
    X = tree.vertex_rest
    # strains that cross the coarse ranges (1 %) within the 400 steps: both kinds of switch happen
    v = np.outer(np.sin(np.pi * X[:, 0]), rng.normal(size=3)) * 0.15 + X @ rng.normal(size=(3, 3)) * 0.09
    sim.set_velocities(v)
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.5, recovery_tol=0.1)
    dt = 2e-5
    body_mass = RHO * tree.tet_rest_volume[tree.tet_level == 0].sum()
    refinements = coarsenings = 0
    scale = body_mass * np.abs(v).max()
    worst_kinetic = 0.0
    for step in range(400):
        p_before, k_before = momentum(sim, angular=True), sim.kinetic_energy()
        r, c = sim.switch_levels(options)
        refinements, coarsenings = refinements + r, coarsenings + c
        if r or c:
            p_after = momentum(sim, angular=True)
            assert np.abs(p_after - p_before).max() < 1e-11 * scale, "momentum must survive a switch"
            worst_kinetic = max(worst_kinetic, abs(sim.kinetic_energy() - k_before) / k_before)
            assert_cut(tree, sim.state.tet_active.to_numpy().astype(bool))
            m = sim.active.vertex_mass.to_numpy()
            used = sim.active.vertex_used.to_numpy().astype(bool)
            hanging = sim.active.vertex_hanging.to_numpy().astype(bool)
            assert m.sum() == pytest.approx(body_mass, rel=1e-12)
            assert np.all(m[used & ~hanging] > 0)
            x = sim.state.x.to_numpy()
            trace = np.einsum("nj,njd->nd", tree.vertex_master_weight[hanging], x[tree.vertex_master[hanging]])
            assert np.abs(trace - x[hanging]).max(initial=0.0) < ROUNDOFF
            # the kernels' hanging detection agrees with the tree's geometry: only vertices on an
            # edge or face of their grandparent can hang
            assert np.all(tree.vertex_can_hang[hanging])
            weighted = tree.vertex_master[hanging][tree.vertex_master_weight[hanging] != 0.0]
            assert np.all(used[weighted] | hanging[weighted]), "a master is not maintained"
            assert closed_surface(tree, sim)
        sim.advance(dt)
    assert refinements > 10 and coarsenings > 0, (refinements, coarsenings)
    print(f"largest kinetic energy change in one switch: {100 * worst_kinetic:.2f} %")
    assert worst_kinetic < 0.05


# ------------------------------------------------------------------ stability
def level_dt_limits(tree, E_, viscosity_time=0.0):
    """Stable dt per level (s) of the tree in one material, with D = viscosity_time C."""
    from sim.timestep import stable_dt_per_level
    C = np.broadcast_to(isotropic_stiffness(E_, NU), (tree.tet_count, 6, 6))
    return stable_dt_per_level(tree, C, viscosity_time * C, np.full(tree.tet_count, RHO))[0]


def quadratic_dt(tree, E_):
    return 0.4 * level_dt_limits(tree, E_)[-1]


def test_rest_never_switches_and_bending_refines_locally(tree, sim):
    """At rest from the finest level everything coarsens to level 0 once, then nothing
    switches (no flicker); a bending shape refines the clamped root and leaves the free end
    coarse (locality)."""
    options = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.25, recovery_tol=None)
    dt = quadratic_dt(tree, E)
    sim.reset(LEVELS - 1)
    sim.compute_forces()
    history = []
    for _ in range(20):
        history.append(sim.switch_levels(options))
        sim.advance(dt)
    assert history[0][1] > 0 and all(h == (0, 0) for h in history[2:]), history[:4]
    assert sim.stats()["active_per_level"] == [tree.level_tet_count[0], 0, 0]
    # locality: a clamped beam's bending shape w = d x^2 (3 - x) / 2 with plane sections
    # (u_x = -(y - y_mid) w'), whose bending strain (1.5 % at the root, against the coarse
    # range of 1 %) falls linearly to zero at the tip
    sim.reset(0)
    X = tree.vertex_rest
    d = 0.04
    w, slope = d * X[:, 0] ** 2 * (3.0 - X[:, 0]) / 2.0, d * (6.0 * X[:, 0] - 3.0 * X[:, 0] ** 2) / 2.0
    bent = X.copy()
    bent[:, 1] -= w
    bent[:, 0] += (X[:, 1] - 0.125) * slope
    for _ in range(3):
        sim.set_positions(bent)
        sim.compute_forces()
        sim.switch_levels(options)
    active = sim.state.tet_active.to_numpy().astype(bool)
    centroid_x = tree.vertex_rest[tree.tet_vertices].mean(axis=1)[:, 0]
    assert tree.tet_level[active & (centroid_x < 0.25)].max() > 0, "the root must refine"
    assert np.all(tree.tet_level[active & (centroid_x > 0.75)] == 0), "the free end must stay coarse"


# ------------------------------------------------------------------ accuracy and steadiness
CANTILEVER_E = 1.0e7   # beam theory: 1.2 % root strain under gravity, first bending mode 25 rad/s
CANTILEVER_MAX_LEVEL = 1
CANTILEVER_VISCOSITY_TIME = 1e-4   # s: D = this x C
# recovery_tol, loosest first; the last refines everything the run may use
TOLERANCE_SEQUENCE = (0.4, 0.2, 0.1, 0.05, 1e-9)
SETTLE_STEPS, SWITCH_INTERVAL = 5000, 8


@pytest.fixture(scope="module")
def cantilever(tree):
    """The clamped beam with the constants a homogeneous body gets from the precompute (an
    unbounded range at every level: only the recovery indicator refines), damped near
    critically (2 omega_1) so that it settles under gravity."""
    T = tree.tet_count
    C = np.broadcast_to(isotropic_stiffness(CANTILEVER_E, NU), (T, 6, 6)).copy()
    constants = Constants.from_per_tet(C, CANTILEVER_VISCOSITY_TIME * C, np.full((T, 6), -np.inf),
                                       np.full((T, 6), np.inf))
    fixed = tree.vertex_rest[:, 0] <= 1e-9
    return Simulator(tree, constants, np.full(T, RHO), fixed, gravity=(0, -9.81, 0), damping=50.0)


def settle(tree, sim, options):
    """Steps from rest at CANTILEVER_MAX_LEVEL, at its dt, switching every SWITCH_INTERVAL steps
    from the first interval on (options None: never, the uniform run). At rest every tet would
    coarsen at once; a step later the strain varies, and a tolerance small enough refines
    everything, so that run stays uniform. Returns the tip deflection (mean y displacement of
    the free end's level-0 vertices), the switches of the last third and the level counts."""
    dt = 0.4 * level_dt_limits(tree, CANTILEVER_E, CANTILEVER_VISCOSITY_TIME)[CANTILEVER_MAX_LEVEL]
    sim.reset(CANTILEVER_MAX_LEVEL)
    late_switches = 0
    for step in range(SETTLE_STEPS):
        if options is not None and step % SWITCH_INTERVAL == 0 and step > 0:
            result = sim.switch_levels(options)
            if step >= 2 * SETTLE_STEPS // 3:
                late_switches += result.refined + result.coarsened
        sim.advance(dt)
    tip = np.flatnonzero((tree.vertex_rest[:, 0] >= 1.0 - 1e-9) & (tree.vertex_level == 0))
    x = sim.state.x.to_numpy()
    return float(np.mean(x[tip, 1] - tree.vertex_rest[tip, 1])), late_switches, sim.stats()["active_per_level"]


def test_adaptive_converges_to_uniform_and_settles_on_steady_levels(tree, cantilever):
    """As the recovery tolerance shrinks over TOLERANCE_SEQUENCE, the settled tip's error
    against the uniform run at the max level never grows, and with everything refined it is
    round-off; under the constant load the levels stop changing (no switch in the last third
    of each run)."""
    reference, _, _ = settle(tree, cantilever, None)
    assert reference < -1e-3, "the beam must bend"
    errors = []
    for tol in TOLERANCE_SEQUENCE:
        options = SwitchingOptions(max_level=CANTILEVER_MAX_LEVEL, hysteresis=0.7, coarsen_tol=0.25,
                                   recovery_tol=tol)
        tip, late, per_level = settle(tree, cantilever, options)
        errors.append(abs(tip / reference - 1.0))
        assert late == 0, f"recovery_tol {tol}: {late} switches after the beam settled ({per_level})"
    assert all(b <= a + 1e-12 for a, b in zip(errors, errors[1:])), errors
    assert errors[0] > 1e-3, f"the loosest tolerance should leave some error: {errors}"
    assert errors[-1] < ROUNDOFF, errors


def test_ten_thousand_steps_at_the_mixed_level_dt_stay_stable(tree, cantilever):
    """Adaptive quadratic run through Simulator.step: the step follows the finest active
    level (dt_safety 0.4 of its stable limit) while levels switch every 8 steps; 10,000 steps
    from rest under gravity end settled on mixed levels, with no blow-up on the way."""
    from sim.simulator import TimeStepping
    sim = cantilever
    sim.time_stepping = TimeStepping(level_dt_limits(tree, CANTILEVER_E, CANTILEVER_VISCOSITY_TIME))
    sim.switching = SwitchingOptions(max_level=LEVELS - 1, hysteresis=0.7, coarsen_tol=0.25, recovery_tol=0.1)
    sim.switch_interval = SWITCH_INTERVAL
    try:
        sim.reset(0)
        fastest, levels_seen = 0.0, set()
        for step in range(10_000):
            sim.step()
            if step % 500 == 0:
                v = sim.state.v.to_numpy()
                assert np.all(np.isfinite(v)), f"step {step}: non-finite velocities"
                fastest = max(fastest, float(np.abs(v).max()))
                levels_seen.add(sim.finest_active_level)
        x = sim.state.x.to_numpy()
        assert np.all(np.isfinite(x))
        per_level = sim.stats()["active_per_level"]
    finally:
        sim.switching, sim.time_stepping = None, None
    assert sum(1 for n in per_level if n) >= 2, f"the levels should be mixed at the end: {per_level}"
    assert max(levels_seen) >= 1, f"the step never followed a finer level: {levels_seen}"
    # The beam sags by about 2.4 cm; an instability would outgrow these by orders of magnitude.
    assert fastest < 1.0, f"a node reached {fastest:.3g} m/s"
    mass = RHO * tree.tet_rest_volume[tree.tet_level == 0].sum()
    assert sim.kinetic_energy() < mass * 9.81 * 0.05, "more kinetic energy than gravity can supply"
