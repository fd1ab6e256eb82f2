"""Multi-rate time stepping (sim.schedule): each active level at its own step, 2^(f - l) h.

Checked against independent facts: with one level it is global stepping bit for bit; on a
fixed cut it converges to global stepping as the cycle shrinks, at first order or better;
whole elements' kicks keep linear and angular momentum; the modified energy of the symmetric
method the cycle is conjugate to stays in a band and shrinks as h^4;
the strains the switching marks read are each level's last kick's; adaptive runs switch at
cycle boundaries and land near global stepping's. (Thread counts: test_robustness's
determinism test runs the default, multi-rate, adaptive cantilever.)
"""
import dataclasses
import os

import numpy as np
import pytest

from sim.backend import init_taichi

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def block_scene(levels, element="quadratic", gravity=(0.0, 0.0, 0.0), dt=None, ground=None, loads=(),
                fixed=None, frame_time=1 / 30):
    """A 4 x 1 x 1 block, 1 m long (24 tets at level 0), of soft rubber."""
    from sim.materials import isotropic
    from sim.scene import Box, Levels, Scene, Simulation

    simulation = Simulation(gravity=gravity, dt=dt, frame_time=frame_time, loads=tuple(loads), fixed=fixed,
                            ground_height=ground)
    return Scene(name="block", geometry=Box(cells=(4, 1, 1), size=(1.0, 0.25, 0.25)),
                 material=isotropic(E=1.0e6, nu=0.3, density=1000.0),
                 simulation=simulation, levels=Levels(element=element, **levels))


def make_run(scene, serial=False):
    """A Run; ``serial``: on the CPU's serial path (a frame's steps in one launch), which
    tests/conftest.py turns off for the suite, for runs of many small steps."""
    from sim.runner import Run
    from sim.simulator import SERIAL_MAX_ACTIVE
    run = Run(scene, cache_dir=None, log=lambda line: None)
    if serial:
        run.sim.serial_max_active = SERIAL_MAX_ACTIVE
    return run


def set_stepping(run, mode):
    run.sim.time_stepping = dataclasses.replace(run.sim.time_stepping, mode=mode)


def mixed_cut(tree, levels):
    """A cut of ``levels`` levels (2 or 3), with hanging vertices where they meet: level-0
    tets with centroid x < 0.5 stay; the others refine; with 3 levels their children with
    centroid x > 0.75 refine again."""
    centroid = tree.vertex_rest[tree.tet_vertices].mean(axis=1)[:, 0]
    active = np.zeros(tree.tet_count, dtype=bool)
    active[:tree.level_tet_count[0]] = True

    def refine(t):
        active[t] = False
        active[np.flatnonzero(tree.tet_parent == t)] = True

    for t in np.flatnonzero(active & (centroid >= 0.5)):
        refine(t)
    if levels == 3:
        for t in np.flatnonzero(active & (tree.tet_level == 1) & (centroid > 0.75)):
            refine(t)
    return active


def bend(run, amplitude=0.02):
    """The free block bent into its first mode (tests/test_robustness.free_block's shape)."""
    X = run.tree.vertex_rest
    turn = -(X[:, 1] - 0.125) * amplitude * np.pi * np.cos(np.pi * X[:, 0])
    lift = amplitude * np.sin(np.pi * X[:, 0])
    run.set_positions(X + np.stack([turn, lift, 0 * lift], 1))


def state(run):
    snap = run.snapshot()
    return np.concatenate([snap.x, snap.v])


# ------------------------------------------------------------------ one level
@pytest.mark.fast
@pytest.mark.parametrize("element", ["linear", "quadratic"])
def test_one_level_multirate_is_global_stepping_bit_for_bit(element):
    """One active level: the multi-rate kernel path (each tet's forces scaled by its step, 2^0)
    and global stepping give the same bits, with a ground contact and a point load."""
    init_taichi("cpu", "f32")
    from sim.colliders import PointLoad

    scene = block_scene(dict(count=2, mode="uniform", uniform_level=1), element, gravity=(0.0, -9.81, 0.0),
                        ground=-0.05, loads=[PointLoad(where=lambda X: X[:, 0] >= 1.0 - 1e-9,
                                                       force=(0.0, 0.0, 2.0))])
    run = make_run(scene)
    results = {}
    for mode in ("multirate", "global"):
        set_stepping(run, mode)
        run.reset()
        for _ in range(8):
            stats = run.advance_frame()
        results[mode] = state(run)
        assert stats.cycle == stats.dt   # one level: a cycle is a step
    assert np.abs(results["global"][:, 1]).max() > 0.0
    assert results["multirate"].tobytes() == results["global"].tobytes()


# ------------------------------------------------------------------ passes in the launch
def test_passes_inside_the_serial_launch_are_the_hosts():
    """The switching passes the serial launch runs among its steps (sim.schedule.pass_due,
    full_pass) are the ones the host runs between launches: the same states bit for bit, the
    same number of passes and switches, adaptive and multi-rate with switches changing the
    cycle, full and light passes alternating."""
    init_taichi("cpu", "f32")
    from sim.loading import load_scene

    scene = load_scene(os.path.join(ROOT, "scenes", "cantilever.py"))
    scene = dataclasses.replace(scene, geometry=dataclasses.replace(scene.geometry, cells=(4, 1, 1)),
                                levels=dataclasses.replace(scene.levels, switch_interval=5, recovery_every=3))
    results = {}
    for where in ("launch", "host"):
        run = make_run(scene, serial=True)
        if where == "host":
            run.sim._passes_in_launch = lambda: False
        switches, cycles = 0, {run.sim.cycle_steps}
        for _ in range(6):
            stats = run.advance_frame()
            switches += stats.refinements + stats.coarsenings
            cycles.add(run.sim.cycle_steps)
        results[where] = (state(run), run.sim.pass_count, switches, run.sim.passes_in_launch, cycles)
    launch, host = results["launch"], results["host"]
    assert launch[3] > 0 and host[3] == 0
    assert launch[2] > 0 and len(launch[4]) > 1, "no switch changed the cycle: nothing was tested"
    assert launch[1:3] == host[1:3]
    assert launch[0].tobytes() == host[0].tobytes()


# ------------------------------------------------------------------ adaptive agreement
def test_adaptive_multirate_cantilever_tip_agrees_with_global_stepping():
    """The default adaptive cantilever over 1 s (switching at cycle boundaries, coarse levels at
    their own steps): the tip's path agrees with the global-step adaptive run within 3 % of its
    largest deflection, frame by frame."""
    init_taichi("cpu", "f32")
    from sim.loading import load_scene

    scene = load_scene(os.path.join(ROOT, "scenes", "cantilever.py"))
    tips, evaluations = {}, {}
    for mode in ("multirate", "global"):
        run = make_run(dataclasses.replace(scene, levels=dataclasses.replace(scene.levels, time_stepping=mode)),
                       serial=True)   # the default cantilever's own path
        path, count = [], 0
        for _ in range(30):
            stats = run.advance_frame()
            path.append(stats.probes["tip"][1])
            count += stats.element_evaluations
        tips[mode], evaluations[mode] = np.array(path), count
    largest = np.abs(tips["global"]).max()
    gap = np.abs(tips["multirate"] - tips["global"]).max() / largest
    print(f"tip gap {gap:.2%} of {largest:.4f} m; element evaluations multirate/global "
          f"{evaluations['multirate'] / evaluations['global']:.3f}")
    assert largest > 0.05
    assert gap < 0.03, gap
    assert evaluations["multirate"] < 0.9 * evaluations["global"]


# ------------------------------------------------------------------ energy
def level_forces(run, dof):
    """{level: its active tets' forces on the degrees of freedom (hanging shares on their
    masters)} at the current positions, f64."""
    out, above = {}, 0.0
    for level in sorted(run.sim.level_steps(1.0), reverse=True):   # f_l = f(>= l) - f(> l)
        from_here = run.sim.constrained_forces(from_level=level)[dof].astype(np.float64)
        out[level], above = from_here - above, from_here
    return out


def multirate_shadow_energy(run, energy):
    """The energy the multi-rate cycle keeps to O(h^4), at a cycle boundary.

    A cycle (kick level l by h_l, then the finer levels' sub-cycles) is conjugate, by the half
    kicks of every level, v -> v + sum_l (h_l / 2) M^-1 f_l, to the symmetric nested impulse
    method (half kick, sub-cycles, half kick). Being symmetric, that method keeps a modified
    energy with only even powers of h, which the Baker-Campbell-Hausdorff formula gives as
        H + sum_l h_l^2 (v.K_l v / 12 - f_l.M^-1 F_l / 12 - |f_l|^2_M^-1 / 24) + O(h^4),
    K_l the stiffness of level l's tets, F_l the forces of the levels finer than l. Evaluated
    here at the half-kicked velocities, with v.K_l v from central differences of f_l along v.
    With one level and linear forces its first three terms are the single-level test's
    K + U + (h/2) v.f; K + U + sum_l (h_l / 2) v.f_l alone is kept to O(h^2) only (bands of
    3.3e-3 at dt_safety 0.4 and 8e-4 at 0.2 on this block, f64)."""
    sim = run.sim
    snap = run.snapshot()
    dof = snap.vertex_used & ~snap.vertex_hanging
    m = sim.active.vertex_mass.to_numpy()[dof, None].astype(np.float64)
    steps = sim.level_steps(sim.last_dt)
    forces = level_forces(run, dof)
    v = snap.v[dof].astype(np.float64) + sum(0.5 * h * forces[level] / m for level, h in steps.items())
    along = np.zeros(snap.v.shape)
    along[dof] = v * (1e-3 / np.abs(v).max())   # 1 mm at most, on a 1 m block
    x = snap.x.astype(np.float64)
    run.set_positions(x + along)
    ahead = level_forces(run, dof)
    run.set_positions(x - along)
    behind = level_forces(run, dof)
    run.set_positions(x)
    scale = np.abs(v).max() / 1e-3
    total = energy["elastic"] + 0.5 * float(np.sum(m * v * v))
    for level, h in steps.items():
        vKv = -float(np.sum(v * (ahead[level] - behind[level]))) * scale / 2.0
        finer = sum((forces[k] for k in steps if k > level), np.zeros_like(v))
        total += h * h * (vKv / 12.0 - float(np.sum(forces[level] * finer / m)) / 12.0
                          - float(np.sum(forces[level] ** 2 / m)) / 24.0)
    return total


def energy_band(run, cycles, safety):
    """(shadow energies at frame ends relative to the first frame's, kinetic energies relative
    to the same) over ``cycles`` cycles of the bent block, 3 levels mixed, at ``safety``."""
    run.sim.time_stepping = dataclasses.replace(run.sim.time_stepping, dt_safety=safety)
    run.reset()
    run.sim.set_active(mixed_cut(run.tree, 3))
    bend(run)
    totals, kinetic, done = [], [], 0
    while done < cycles:
        stats = run.advance_frame()
        done += stats.steps // run.sim.cycle_steps
        totals.append(multirate_shadow_energy(run, stats.energy))   # from the first frame on: it needs h
        kinetic.append(stats.energy["kinetic"])
    return np.array(totals) / totals[0] - 1.0, np.array(kinetic) / totals[0]


def test_undamped_multirate_energy_stays_in_a_band_without_drift():
    """The undamped bent block, 3 levels mixed, 10,000 cycles at the default dt_safety, f32: the
    shadow energy (multirate_shadow_energy) at every frame end stays within 2e-3 of its start,
    and its mean does not drift (under 1e-3, test_robustness's single-level bound)."""
    init_taichi("cpu", "f32")
    from sim.scene import Simulation

    run = make_run(block_scene(dict(count=3, mode="uniform", uniform_level=0)), serial=True)
    relative, kinetic = energy_band(run, 10_000, Simulation.dt_safety)
    tenth = max(1, len(relative) // 10)
    drift = relative[-tenth:].mean() - relative[:tenth].mean()
    print(f"band {relative.min():+.2e} .. {relative.max():+.2e}, drift {drift:+.2e} over {len(relative)} frames")
    assert kinetic.max() > 0.3, "the block hardly moved: nothing was traded"
    assert abs(drift) < 1e-3, drift
    assert np.abs(relative).max() < 2e-3, (relative.min(), relative.max())


# ------------------------------------------------------------------ momentum
@pytest.mark.parametrize("precision, tolerance", [("f32", 1e-5), ("f64", 1e-10)])
def test_free_multirate_run_keeps_linear_and_angular_momentum(precision, tolerance):
    """A free, undamped block, 3 levels mixed (hanging vertices where they meet), drifting and
    spinning, 2,000 cycles: kicks apply whole elements' forces (they sum to zero with zero
    torque) with the hanging vertices resolved before each, so P and L are kept to round-off,
    relative to sum m |v| and sum m |x| |v|."""
    init_taichi("cpu", precision)
    run = make_run(block_scene(dict(count=3, mode="uniform", uniform_level=0)))
    run.sim.set_active(mixed_cut(run.tree, 3))
    assert run.sim.stats()["hanging"] > 0 and run.sim.cycle_steps == 4
    bend(run)
    X = run.snapshot().x
    spin = np.array([0.3, 1.0, -0.5])
    run.set_velocities(np.array([0.2, -0.1, 0.05]) + np.cross(spin, X - X.mean(axis=0)))

    def momenta():
        snap = run.snapshot()
        dof = snap.vertex_used & ~snap.vertex_hanging
        m = run.sim.active.vertex_mass.to_numpy()[dof, None].astype(np.float64)
        x, v = snap.x[dof].astype(np.float64), snap.v[dof].astype(np.float64)
        scales = (np.sum(m * np.linalg.norm(v, axis=1)[:, None]),
                  np.sum(m[:, 0] * np.linalg.norm(x, axis=1) * np.linalg.norm(v, axis=1)))
        return (m * v).sum(axis=0), (m * np.cross(x, v)).sum(axis=0), scales

    P0, L0, (p_scale, l_scale) = momenta()
    cycles = 0
    while cycles < 2000:
        run.step()
        cycles += 1
    P, L, _ = momenta()
    print(f"{precision}: |dP| {np.abs(P - P0).max() / p_scale:.2e}, |dL| {np.abs(L - L0).max() / l_scale:.2e}")
    assert run.sim.step_count == 4 * cycles
    assert np.abs(P - P0).max() < tolerance * p_scale, (P, P0)
    assert np.abs(L - L0).max() < tolerance * l_scale, (L, L0)


# ------------------------------------------------------------------ energy, its order in h
def test_the_shadow_energy_band_shrinks_as_h_to_the_fourth():
    """f64, the same block over the same simulated time at the default dt_safety and half of it:
    the band shrinks by at least 8x (16x is h^4; measured 16.4x over 10,000 cycles). An error of
    the shadow energy's h^2 terms would leave 4x, and energy pumped by a resonance would not
    shrink at all."""
    init_taichi("cpu", "f64")
    from sim.scene import Simulation

    run = make_run(block_scene(dict(count=3, mode="uniform", uniform_level=0)), serial=True)
    bands = {safety: np.abs(energy_band(run, cycles, safety)[0]).max()
             for safety, cycles in ((Simulation.dt_safety, 1_500), (0.5 * Simulation.dt_safety, 3_000))}
    print(f"bands: {bands}")
    assert bands[Simulation.dt_safety] > 8.0 * bands[0.5 * Simulation.dt_safety], bands


# ------------------------------------------------------------------ convergence on a fixed cut
@pytest.mark.parametrize("levels", [2, 3])
def test_multirate_converges_to_global_stepping_on_a_fixed_cut(levels):
    """A fixed cut (no switching), f64: multi-rate with finest step h against global stepping
    at the same h, over the same 20 ms of the bent block's swing. The difference comes from the
    coarse levels' longer steps and shrinks with the cycle H = 2^(levels - 1) h at an observed
    order of at least 1."""
    init_taichi("cpu", "f64")
    duration = 0.02
    errors, cycles = [], []
    run = make_run(block_scene(dict(count=levels, mode="uniform", uniform_level=0), frame_time=duration))
    cut = mixed_cut(run.tree, levels)
    limit = run.sim.time_stepping.finest_step(np.arange(levels))   # the 0.4 x stable multi-rate step
    base_cycles = int(np.ceil(duration / (limit * 2 ** (levels - 1))))
    for refinement in (1, 2, 4):
        count = base_cycles * refinement
        h = duration / (count * 2 ** (levels - 1))
        finals = {}
        for mode in ("multirate", "global"):
            run.sim.time_stepping = dataclasses.replace(run.sim.time_stepping, mode=mode, dt=h * (1 + 1e-9))
            run.reset()
            run.sim.set_active(cut)
            bend(run)
            stats = run.advance_frame()
            assert stats.steps == count * 2 ** (levels - 1), (mode, stats.steps)
            finals[mode] = run.snapshot().x
        errors.append(np.abs(finals["multirate"] - finals["global"]).max())
        cycles.append(h * 2 ** (levels - 1))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    print(f"{levels} levels: cycle {cycles}, max |x_multirate - x_global| {errors}, observed orders {orders}")
    assert errors[0] > 0.0, "no difference at all: the coarse levels did not take longer steps"
    assert np.all(orders >= 1.0 - 0.1), orders   # 0.1: the asymptotic regime is near, not reached


# ------------------------------------------------------------------ what the marks read
def test_each_level_keeps_the_strain_of_its_last_kick():
    """After a cycle, a level-l tet's tet_strain (what the switching pass at the cycle boundary
    reads) is its strain where its last kick began: for the coarsest level the cycle's start, a
    whole cycle old; for the finest the cycle's last step."""
    init_taichi("cpu", "f64")
    run = make_run(block_scene(dict(count=3, mode="uniform", uniform_level=0)))
    sim = run.sim
    sim.set_active(mixed_cut(run.tree, 3))
    bend(run, amplitude=0.05)
    h = sim.finest_step_limit()
    positions = []
    for _ in range(sim.cycle_steps):
        positions.append(sim.state.x.to_numpy())
        sim.advance(h, 1)
    strains = sim.tet_strain().copy()
    level = run.tree.tet_level
    active = sim.state.tet_active.to_numpy().astype(bool)
    for L in range(3):
        last_kick = sim.cycle_steps - 2 ** (2 - L)
        sim.set_positions(positions[last_kick])
        sim.compute_forces()
        expected = sim.tet_strain()
        chosen = active & (level == L)
        assert np.abs(strains[chosen] - expected[chosen]).max() < 1e-12 * np.abs(expected[chosen]).max()
        if L < 2:   # and not the strain at the cycle's end: the test can tell them apart
            sim.set_positions(positions[-1])
            sim.compute_forces()
            assert np.abs(strains[chosen] - sim.tet_strain()[chosen]).max() > 1e-6 * np.abs(expected[chosen]).max()
