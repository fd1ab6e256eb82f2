"""Colliders, Coulomb friction, held components and the static solve (sim.contact, sim.colliders).

Checked against what does not depend on the code: a resting block's reaction is its weight;
Coulomb's law says a block on a slope sticks exactly while tan(angle) <= mu and otherwise slides
with acceleration g (sin - mu cos), and a sliding block stops after v^2 / (2 mu g) at any time
step; a rigid obstacle cannot give a body energy; Hertz's law gives the force of a sphere pressed
into a half-space, and a quarter model with symmetry planes the same force as the whole.

One ti.init (f64: the static solves converge below f32's rounding floor). The small block's
Run is shared: its kernels compile once, and each test moves its colliders or changes gravity.
"""
import dataclasses
import math

import numpy as np
import pytest

from sim.backend import init_taichi
from hierarchy.mesh import box_mesh, orient_positive
from sim.materials import isotropic
from sim.runner import Run
from sim.scene import (Box, BoxCollider, Levels, PlaneCollider, PointLoad, Scene, Simulation, Sphere, SphereCollider,
                       SurfacePressure, TetMesh)

G = 9.81
MU = 0.5
SIDE = 0.1                      # m, the small block's edge
# Stiff, so that it barely deforms under its weight, and damped inside: an undamped block let go
# on a slope keeps shaking, and shaking walks it downhill (0.35 mm in 0.2 s at tan = 0.8 mu).
STIFF_DAMPED = isotropic(E=1.0e7, nu=0.3, density=1000.0, shear_viscosity=2000.0)
BALL_RADIUS = 0.1
FAR = (0.0, 100.0, 0.0)         # where a collider that takes no part waits
ball_path = {"centre": lambda t: FAR}   # the ball's motion, set by each test
floor_point = {"at": (0.0, 0.0, 0.0)}    # a point on the floor plane, set by each test


@pytest.fixture(scope="module", autouse=True)
def taichi():
    init_taichi("cpu", "f64")


@pytest.fixture(scope="module")
def block():
    """A 2 x 2 x 2-cube block (48 linear tets) on a floor plane (mu = 0.5), and a ball. Both are
    moved by the tests (the floor's normal is set in its field: the ball's motion makes the
    contact upload both colliders' positions from their motions every launch)."""
    scene = Scene(name="block", geometry=Box(cells=(2, 2, 2), size=(SIDE, SIDE, SIDE)), material=STIFF_DAMPED,
                  simulation=Simulation(frames=1),
                  levels=Levels(count=1, element="linear", mode="uniform"),
                  colliders=(PlaneCollider(name="floor", motion=lambda t: floor_point["at"], mu=MU),
                             SphereCollider(name="ball", radius=BALL_RADIUS, motion=lambda t: ball_path["centre"](t))))
    return Run(scene, ".", cache_dir=None, log=lambda *a: None, )


def start(run, ground_normal=(0.0, 1.0, 0.0), ground_point=(0.0, 0.0, 0.0), gravity=(0.0, -G, 0.0),
          rotation=np.eye(3), velocity=(0.0, 0.0, 0.0), ball=lambda t: FAR):
    """Reset the shared block: the ground plane through ground_point with ground_normal, the block
    rotated rigidly (no strain) by ``rotation`` about the origin, moving at ``velocity``."""
    ball_path["centre"] = ball
    floor_point["at"] = ground_point
    run.reset()
    contact = run.sim.contact
    size = contact.collider_size.to_numpy()
    size[0] = np.asarray(ground_normal) / np.linalg.norm(ground_normal)
    contact.collider_size.from_numpy(size)
    run.sim.set_gravity(list(gravity))
    rest = run.tree.vertex_rest
    run.set_positions(rest @ rotation.T)
    run.set_velocities(np.broadcast_to(np.asarray(velocity, dtype=float), rest.shape))
    run.sim.time_stepping = dataclasses.replace(run.sim.time_stepping, dt=None)
    contact.forces()   # clear the impulses


def centroid(run):
    snap = run.snapshot()
    return snap.x[snap.vertex_used].mean(axis=0)


def test_a_resting_block_pushes_on_the_ground_with_its_weight(block):
    start(block)
    frame, result = block.solve_static(tol=1e-6, max_steps=50_000)
    assert result.converged, result
    weight = float(block.sim.active.vertex_mass.to_numpy().sum()) * G
    force = frame.collider_forces["floor"]
    assert abs(force[1] + weight) <= 0.01 * weight, f"ground force {force} N, weight {weight:.4f} N"
    assert np.all(np.abs(force[[0, 2]]) <= 1e-3 * weight), f"sideways force {force}"
    y = block.snapshot().x[:, 1]
    assert y.min() >= -1e-9, f"a node {-y.min():.2e} m inside the floor"


# A voxelized ball whose drawn surface reaches about half a voxel (19 mm) below its lowest voxels
# (radius / pitch = 2: the bottom voxel layer's centres are inside, its lower face is not).
OVERHANG_RADIUS, OVERHANG_PITCH = 0.08, 0.04


@pytest.mark.parametrize("floor", ["plane", "box"])
def test_a_voxelized_ball_rests_on_its_drawn_surface_not_on_its_voxels(floor):
    """A stiff voxelized ball (quadratic, level 0) relaxed onto a floor, the ground plane or a
    box's top face (to a residual of 3e-4: this contact has a floor near 1e-4, sim.contact):
    the lowest point of its drawn (embedded) surface ends on the floor to 1 um (without the
    surface's contact it would end 19 mm inside it, where the voxels stop), while its lowest
    voxel nodes stay 19 mm above it (to 0.4 mm: the ball squashes a little where it rests), and
    the floor carries its weight to 1 %."""
    lift = 1e-3   # m, the drawn surface's lowest point above the floor at the start
    ball = Sphere(radius=OVERHANG_RADIUS, center=(0.0, OVERHANG_RADIUS + lift, 0.0), pitch=OVERHANG_PITCH)
    if floor == "plane":
        simulation, colliders = Simulation(frames=1, ground_height=0.0, ground_friction=MU), ()
    else:
        simulation = Simulation(frames=1, ground_height=None)
        colliders = (BoxCollider(name="table", motion=(0.0, -0.5, 0.0), half_size=(1.0, 0.5, 1.0), mu=MU),)
    scene = Scene(name="overhang", geometry=ball, material=STIFF_DAMPED, simulation=simulation,
                  levels=Levels(count=1, element="quadratic", mode="uniform"), colliders=colliders)
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    rest_positions, _, _ = run.surface()
    overhang = run.tree.vertex_rest[:, 1].min() - rest_positions[:, 1].min()
    assert overhang > 0.45 * OVERHANG_PITCH, f"the ball's surface reaches only {overhang:.4f} m below its voxels"
    frame, result = run.solve_static(tol=3e-4, max_steps=50_000)
    assert result.converged, result
    positions, _, _ = run.surface()
    assert abs(positions[:, 1].min()) <= 1e-6, f"the drawn surface's lowest point is at y = {positions[:, 1].min():.3g} m"
    snap = run.snapshot()
    lowest_node = snap.x[snap.vertex_used, 1].min()
    assert abs(lowest_node - overhang) <= 0.01 * OVERHANG_PITCH, (lowest_node, overhang)
    weight = float(run.sim.active.vertex_mass.to_numpy().sum()) * G
    force = next(iter(frame.collider_forces.values()))
    assert abs(force[1] + weight) <= 0.01 * weight, f"floor force {force} N, weight {weight:.4f} N"


def rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("slope", [0.4, 0.6])   # tan(angle), either side of mu = 0.5
def test_a_block_on_a_slope_sticks_below_mu_and_slides_above(block, slope):
    angle = math.atan(slope)
    rotation = rotation_z(angle)   # the block's bottom face lies on the tilted plane through the origin
    start(block, ground_normal=rotation @ [0.0, 1.0, 0.0], rotation=rotation)
    downhill = -(rotation @ [1.0, 0.0, 0.0])
    before = centroid(block)
    duration = 0.2
    block.advance_to(duration)
    slid = float((centroid(block) - before) @ downhill)
    coulomb = 0.5 * G * max(0.0, math.sin(angle) - MU * math.cos(angle)) * duration ** 2
    if slope < MU:
        assert abs(slid) < 1e-4, f"slid {slid:.2e} m on a slope it should stick to"
    else:
        assert coulomb > 0.01
        assert abs(slid - coulomb) <= 0.05 * coulomb, f"slid {slid:.5f} m, Coulomb {coulomb:.5f} m"


def test_a_sliding_block_stops_at_the_same_distance_at_two_time_steps(block):
    speed = 1.0
    distances = []
    limit = block.level_dt_limit[0]
    for dt in (0.4 * limit, 0.2 * limit):
        start(block, velocity=(speed, 0.0, 0.0))
        block.sim.time_stepping = dataclasses.replace(block.sim.time_stepping, dt=dt)
        before = centroid(block)
        block.advance_to(1.5 * speed / (MU * G))   # it stops after speed / (mu g) = 0.2 s
        distances.append(float(centroid(block)[0] - before[0]))
        assert np.abs(block.snapshot().v).max() < 1e-3, "still sliding"
    coulomb = speed ** 2 / (2 * MU * G)
    assert abs(distances[0] - distances[1]) <= 0.02 * distances[1], f"stops after {distances} m at dt and dt/2"
    assert abs(distances[1] - coulomb) <= 0.05 * coulomb, f"stops after {distances[1]:.4f} m, Coulomb {coulomb:.4f} m"


def total_energy(run):
    return run.sim.kinetic_energy() + run.sim.elastic_energy()


@pytest.fixture
def undamped(block):
    """The block's material without its viscosity, for this test only."""
    viscosity = block.sim.model.constants_D.to_numpy()
    block.sim.model.constants_D.from_numpy(0.0 * viscosity)
    yield block
    block.sim.model.constants_D.from_numpy(viscosity)


def test_a_fixed_sphere_gives_a_bouncing_body_no_energy(undamped):
    block = undamped
    # no gravity, no damping, no ground: the block falls onto the ball's top at 1 m/s
    start(block, ground_point=(0.0, -100.0, 0.0), gravity=(0.0, 0.0, 0.0), velocity=(0.0, -1.0, 0.0),
          ball=lambda t: (0.03, -BALL_RADIUS - 0.01, 0.06))
    before = total_energy(block)
    block.advance_to(0.06)
    after = total_energy(block)
    momentum_y = float((block.sim.active.vertex_mass.to_numpy() * block.snapshot().v[:, 1]).sum())
    assert momentum_y > -0.5 * float(block.sim.active.vertex_mass.to_numpy().sum()), "the block never hit the ball"
    assert after <= before * (1 + 1e-6), f"energy {before:.6f} J before, {after:.6f} J after"


def test_no_node_ends_a_step_inside_a_moving_sphere(block):
    # the ball comes down onto the block's top at 0.5 m/s and presses 2 cm in
    top = SIDE + BALL_RADIUS + 0.005
    start(block, ball=lambda t: (0.05, top - 0.5 * t, 0.05))
    worst = 0.0
    while block.time < 0.05:   # 2 cm into the block
        block.step()
        x = block.snapshot().x[block.snapshot().vertex_used]
        centre = np.asarray(ball_path["centre"](block.time))
        worst = max(worst, BALL_RADIUS - float(np.linalg.norm(x - centre, axis=1).min()))
    middle = np.argmin(np.linalg.norm(block.tree.vertex_rest - [SIDE / 2, SIDE, SIDE / 2], axis=1))
    assert block.snapshot().x[middle, 1] < SIDE - 0.01, "the ball never pressed into the block"
    assert worst <= 1e-9, f"a node {worst:.2e} m inside the ball"
    assert block.snapshot().x[:, 1].min() >= -1e-9, "pushed into the floor"


def test_the_pokes_spring_force_is_what_the_body_receives(undamped, monkeypatch):
    block = undamped
    monkeypatch.setattr(Run, "POKE_REACH", 0.5)   # on this small block: the corner and its neighbours
    start(block, ground_point=(0.0, -100.0, 0.0), gravity=(0.0, 0.0, 0.0))
    corner = int(block.pickable_vertices()[-1])
    mass = float(block.sim.active.vertex_mass.to_numpy().sum())
    block.pull(corner, block.tree.vertex_rest[corner] + [0.0, 0.001, 0.0])   # 1 mm up: a gentle pull
    force = block.sim.external_force.to_numpy()
    stiffness = mass * (2 * math.pi * Run.POKE_FREQUENCY) ** 2
    assert np.allclose(force.sum(axis=0), [0.0, 0.001 * stiffness, 0.0], rtol=1e-9, atol=1e-12), force.sum(axis=0)
    assert 1 < np.count_nonzero(force[:, 1]) < block.tree.vertex_count, "not spread over the grabbed corner's neighbours"
    block.advance_to(0.01)
    momentum = (block.sim.active.vertex_mass.to_numpy()[:, None] * block.snapshot().v).sum(axis=0)
    expected = force.sum(axis=0) * block.time
    assert np.allclose(momentum, expected, rtol=1e-9, atol=1e-12), f"momentum {momentum}, F t {expected}"
    block.pull(corner, block.tree.vertex_rest[corner] + [0.0, 100.0, 0.0])   # far away: the force is capped
    capped = np.linalg.norm(block.sim.external_force.to_numpy().sum(axis=0))
    assert np.isclose(capped, Run.POKE_FORCE_LIMIT * mass * 9.81), capped
    block.pull(None, None)
    assert not block.sim.external_force.to_numpy().any(), "let go, yet a force remains"


def test_a_point_load_adds_to_the_grounds_reaction():
    # a 5 N push down on the top face's level-0 corners, and a 2 N sideways one the friction holds
    load = PointLoad(name="press", where=lambda X: X[:, 1] >= SIDE - 1e-9, force=lambda t: (2.0, -5.0, 0.0))
    scene = Scene(name="loaded", geometry=Box(cells=(1, 1, 1), size=(SIDE, SIDE, SIDE)), material=STIFF_DAMPED,
                  simulation=Simulation(frames=1, ground_height=0.0, ground_friction=MU, loads=(load,)),
                  levels=Levels(count=1, element="linear", mode="uniform"))
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    frame, result = run.solve_static(tol=1e-6, max_steps=50_000)
    assert result.converged, result
    weight = float(run.sim.active.vertex_mass.to_numpy().sum()) * G
    expected = np.array([2.0, -5.0 - weight, 0.0])
    force = frame.collider_forces["ground"]
    assert np.allclose(force, expected, rtol=0, atol=0.01 * np.linalg.norm(expected)), f"ground force {force}, expected {expected}"


def stvk_uniaxial_stretches(E, nu, true_stress):
    """Axial and lateral stretch of St. Venant-Kirchhoff material under a uniaxial Cauchy stress
    (Pa, negative: compression), lateral faces free: sigma_axial = l_a^2 S_a / J, S_lateral = 0."""
    from scipy.optimize import fsolve
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))

    def residual(z):
        axial, lateral = z
        e_axial, e_lateral = 0.5 * (axial ** 2 - 1), 0.5 * (lateral ** 2 - 1)
        trace = e_axial + 2 * e_lateral
        S_axial, S_lateral = lam * trace + 2 * mu * e_axial, lam * trace + 2 * mu * e_lateral
        return [axial ** 2 * S_axial / (axial * lateral ** 2) - true_stress, S_lateral / E]
    return fsolve(residual, [1.0 + true_stress / E, 1.0 - nu * true_stress / E], xtol=1e-13)


def test_a_static_solve_that_turns_non_finite_does_not_report_converged():
    # A NaN in the state makes the residual NaN; the solve must end as not converged, not
    # read it as a residual of 0 (a quadratic cube on rollers under pressure at dt_safety 0.5
    # once came back "converged" with NaN positions).
    scene = Scene(name="poisoned", geometry=Box(cells=(1, 1, 1), size=(1.0, 1.0, 1.0)),
                  material=isotropic(E=1.0e5, nu=0.3, density=100.0),
                  simulation=Simulation(frames=1, gravity=(0.0, -9.81, 0.0), fixed=lambda X: X[:, 1] <= 1e-9),
                  levels=Levels(count=1, mode="uniform", uniform_level=0))
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    x = run.tree.vertex_rest.copy()
    x[np.argmax(x[:, 1])] = np.nan
    run.set_positions(x)
    _, result = run.solve_static(tol=1e-6, max_steps=200)
    assert not result.converged, result
    assert not math.isfinite(result.residual), result


@pytest.mark.parametrize("element", ["linear", "quadratic"])
def test_a_surface_pressure_compresses_a_block_as_uniaxial_stress(element):
    # 1 kPa on the top face of a 1 m cube on rollers (each cut face held normal to itself): the
    # stress is uniaxial and uniform, so both orders must give the exact StVK stretches at level 1,
    # with the pressure following the top face as it widens (a dead load would differ by 0.6 %).
    E, nu, pressure = 1.0e5, 0.3, 1.0e3
    rollers = ((lambda X: X[:, 0] <= 1e-9, "x"), (lambda X: X[:, 1] <= 1e-9, "y"), (lambda X: X[:, 2] <= 1e-9, "z"))
    scene = Scene(name="pressed", geometry=Box(cells=(1, 1, 1), size=(1.0, 1.0, 1.0)),
                  material=isotropic(E=E, nu=nu, density=100.0),
                  simulation=Simulation(frames=1, gravity=(0.0, 0.0, 0.0), fixed_components=rollers,
                                        loads=(SurfacePressure(name="top", where=lambda c: c[:, 1] >= 1 - 1e-9,
                                                               pressure=pressure),)),
                  levels=Levels(count=2, element=element, mode="uniform", uniform_level=1))
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    _, result = run.solve_static(tol=1e-7, max_steps=50_000)
    assert result.converged, result
    axial, lateral = stvk_uniaxial_stretches(E, nu, -pressure)
    X, x = run.tree.vertex_rest, run.snapshot().x
    needed = run.snapshot().vertex_needed
    for axis, stretch in ((1, axial), (0, lateral), (2, lateral)):
        nodes = needed & (X[:, axis] > 0)
        ratio = x[nodes, axis] / X[nodes, axis]
        assert np.allclose(ratio, stretch, rtol=0, atol=1e-4 * abs(stretch - 1)), \
            f"axis {axis}: stretches {ratio.min():.8f} .. {ratio.max():.8f}, StVK {stretch:.8f}"


@pytest.mark.parametrize("element", ["linear", "quadratic"])
def test_a_prescribed_displacement_compresses_a_block_uniformly(element):
    # nu = 0: StVK's lateral stress vanishes at zero lateral strain, so a cube on rollers whose top
    # face is moved down by DELTA (all its components held) is in a uniform state, the stretch
    # 1 - DELTA everywhere, and its top carries the pressure E e (1 - DELTA) of that Green strain.
    delta, E = 0.05, 1.0e5
    rollers = ((lambda X: X[:, 0] <= 1e-9, "x"), (lambda X: X[:, 1] <= 1e-9, "y"), (lambda X: X[:, 2] <= 1e-9, "z"))
    push = (lambda X: X[:, 1] >= 1 - 1e-9, lambda t: (0.0, -delta * min(t / 0.1, 1.0), 0.0))
    scene = Scene(name="driven", geometry=Box(cells=(1, 1, 1), size=(1.0, 1.0, 1.0)),
                  material=isotropic(E=E, nu=0.0, density=100.0),
                  simulation=Simulation(frames=1, gravity=(0.0, 0.0, 0.0), fixed_components=rollers, prescribed=(push,)),
                  levels=Levels(count=2, element=element, mode="uniform", uniform_level=1))
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    run.advance_to(0.05)   # half way down the ramp, dynamically
    top = run.tree.vertex_rest[:, 1] >= 1 - 1e-9
    assert np.allclose(run.snapshot().x[top, 1], 1.0 - delta * run.time / 0.1, rtol=0, atol=1e-12)
    run.sim.time = 0.1
    _, result = run.solve_static(tol=1e-8, max_steps=50_000)
    assert result.converged, result
    X, x, needed = run.tree.vertex_rest, run.snapshot().x, run.snapshot().vertex_needed
    assert np.allclose(x[needed, 1], (1 - delta) * X[needed, 1], rtol=0, atol=1e-7), \
        f"y / Y ranges over {np.ptp(x[needed & (X[:, 1] > 0), 1] / X[needed & (X[:, 1] > 0), 1]):.2e}"
    assert np.allclose(x[needed][:, [0, 2]], X[needed][:, [0, 2]], rtol=0, atol=1e-7)


def test_a_prescribed_translation_carries_the_body_without_strain():
    # The base moves at constant speed and the rest of the body starts at that speed: every node
    # must keep X + V t, and no strain appear (driven velocities consistent with their positions).
    speed = np.array([0.3, -0.1, 0.2])
    scene = Scene(name="carried", geometry=Box(cells=(1, 1, 1), size=(SIDE, SIDE, SIDE)), material=STIFF_DAMPED,
                  simulation=Simulation(frames=1, gravity=(0.0, 0.0, 0.0), initial_velocity=tuple(speed),
                                        prescribed=((lambda X: X[:, 1] <= 1e-9, lambda t: speed * t),)),
                  levels=Levels(count=1, element="linear", mode="uniform"))
    run = Run(scene, ".", cache_dir=None, log=lambda *a: None)
    run.advance_to(0.02)
    snap = run.snapshot()
    assert run.step_count > 10
    assert np.allclose(snap.x, run.tree.vertex_rest + speed * run.time, rtol=0, atol=1e-12)
    assert np.allclose(snap.v, speed, rtol=0, atol=1e-10)


# ---------------------------------------------------------------- Hertz
E, NU = 1.0e5, 0.3
R = 0.25          # m, the sphere's radius
W = 0.75          # m, the quarter block's width and depth: 13 to 21 contact radii
CELLS = 4         # graded cells per axis, the first FIRST m wide at the contact
FIRST = 0.02


def graded(cells, length, first):
    """Grid coordinates 0..length over ``cells`` cells growing geometrically from ``first``."""
    low, high = 1.0 + 1e-9, 4.0
    for _ in range(100):
        ratio = 0.5 * (low + high)
        total = first * (ratio ** cells - 1) / (ratio - 1)
        low, high = (ratio, high) if total < length else (low, ratio)
    steps = first * ratio ** np.arange(cells)
    return np.concatenate([[0.0], np.cumsum(steps)]) * length / steps.sum()


def graded_block(full):
    """The quarter block x, z in [0, W], y in [-W, 0], fine at the top corner x = z = 0; full:
    the quarter and its mirror images in x = 0 and z = 0, the same tets (exactly symmetric)."""
    g = graded(CELLS, W, FIRST)
    vertices, tets = box_mesh((CELLS, CELLS, CELLS), (CELLS, CELLS, CELLS))
    index = np.rint(vertices).astype(int)
    vertices = np.stack([g[index[:, 0]], -g[CELLS - index[:, 1]], g[index[:, 2]]], axis=1)
    if full:
        for axis in (0, 2):
            mirrored = vertices.copy()
            mirrored[:, axis] *= -1
            vertices = np.concatenate([vertices, mirrored])
            tets = np.concatenate([tets, tets + len(mirrored)])
        vertices, inverse = np.unique(np.round(vertices, 12), axis=0, return_inverse=True)
        tets = inverse.reshape(-1)[tets]
    return vertices, orient_positive(vertices, tets.astype(np.int32))


def hertz_force(depth):
    return 4.0 / 3.0 * E / (1 - NU ** 2) * math.sqrt(R) * depth ** 1.5


def indentation_run(full):
    vertices, tets = graded_block(full)
    held = () if full else ((lambda X: X[:, 0] <= 1e-9, "x"), (lambda X: X[:, 2] <= 1e-9, "z"))
    scene = Scene(name="hertz", geometry=TetMesh(vertices, tets), material=isotropic(E=E, nu=NU, density=1000.0),
                  simulation=Simulation(frames=1, gravity=(0.0, 0.0, 0.0), fixed=lambda X: X[:, 1] <= -W + 1e-9,
                                        fixed_components=held),
                  levels=Levels(count=1, element="quadratic", mode="uniform"),
                  colliders=(SphereCollider(name="tool", radius=R, motion=lambda t: (0.0, R - t, 0.0)),))
    return Run(scene, ".", cache_dir=None, log=lambda *a: None)


def pressed(run, depth):
    """The force (N, upward on the sphere) at indentation ``depth`` (m) after a static solve:
    the motion puts the sphere's bottom ``t`` below the top face, so time stands for depth."""
    run.sim.time = depth
    frame, result = run.solve_static(tol=1e-4, max_steps=40_000)
    assert result.converged, result
    return frame.collider_forces["tool"][1]


@pytest.fixture(scope="module")
def quarter():
    run = indentation_run(full=False)
    return run, {ratio: 4.0 * pressed(run, ratio * R) for ratio in (0.02, 0.05)}


def test_indentation_follows_hertz(quarter):
    _, force = quarter
    for ratio, value in force.items():
        expected = hertz_force(ratio * R)
        assert abs(value / expected - 1) <= 0.2, f"d/R {ratio}: {value:.3f} N, Hertz {expected:.3f} N"
    exponent = math.log(force[0.05] / force[0.02]) / math.log(0.05 / 0.02)
    assert abs(exponent / 1.5 - 1) <= 0.15, f"force grows as d^{exponent:.3f}, Hertz d^1.5"


def test_a_quarter_model_with_symmetry_planes_gives_the_whole_models_force(quarter):
    _, force = quarter
    whole = pressed(indentation_run(full=True), 0.05 * R)
    assert abs(force[0.05] / whole - 1) <= 0.01, f"quarter x 4: {force[0.05]:.4f} N, whole: {whole:.4f} N"
