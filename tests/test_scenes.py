"""Every scene in scenes/ runs headless and behaves physically (docs/scenes.md).

Each scene file found by glob is loaded the way main.py loads it and stepped for a few
frames with ``Run`` (no viewer). Every frame of every scene must have finite positions,
det F > 0 in every active tet (computed here from the positions, in float64) and its
fixed vertices at rest. Then each scene gets a physical check keyed by its name; a new
scene without one still gets the check for its kind (free fall for a free body, a sag
along gravity for a held one), so adding a file to scenes/ is enough to have it tested.

Runs are short (a few frames, see SMOKE; about a minute for all six scenes on two cores) and
use the scenes' own levels, so the precomputed constants are the ones main.py computes (cached
in the session's temporary folder, see conftest.py, never in the project's .cache).
"""
import dataclasses
import os
import time

import numpy as np
import pytest

from sim.backend import init_taichi
from sim.loading import load_scene, scene_files
from sim.runner import Run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE_FILES = scene_files()

# frames: enough for the scene's physical check; levels: Levels fields replaced to keep it short.
SMOKE = {
    "cantilever": dict(frames=2),     # refines near the wall from frame 1: steps of 0.12 ms
    "stiff_soft_block": dict(frames=2),
    "anisotropic_block": dict(frames=6),
    "anisotropic_block_rotated": dict(frames=6),
    "rubber_ball": dict(frames=8),    # first contact in frame 4 (thrown down from 0.2 m), rebound by frame 7
    "mesh_drop": dict(frames=3),      # still falling: contact comes in frame 5
    "indentation": dict(frames=8),    # the sphere touches in frame 3, presses 1 cm in by frame 8
    "ball_against_wall": dict(frames=8, levels=dict(count=2)),   # at the wall in frame 4, back by frame 7; 2 levels:
                                      # a whole 3-level ball refines on impact (26k tets, 40 s for 8 frames)
}
DEFAULT_SMOKE = dict(frames=3)

# Positions are f32 (main.py's default): a fixed vertex may only differ from its rest position
# by rounding (hanging midpoints are recomputed as (a + b) / 2 in f32; ulp at 1 m is 1.2e-7 m).
FIXED_TOL = 1e-6       # m
GROUND_TOL = 1e-6      # m; the integrator clamps simulated vertices to the ground exactly
# A hanging node is no contact degree of freedom but a point of a coarser element's face (its
# quadratic trace): where that face touches the ground it may bow through it between its nodes.
# Measured: 0.12 mm on the rubber ball's impact, with level-0 edges of about 0.1 m.
HANGING_GROUND_TOL = 0.01   # of the mean level-0 edge length
# A voxelized body rests on its drawn surface (sim.contact): voxel corners outside the mesh sink
# into the ground, the drawn surface by what the contact's one-step lag lets it (measured: 0.003
# mm on the rubber ball's impact at 2.2 m/s, 0.005 mm into ball_against_wall's wall, 0.15 mm in
# mesh_drop's 3-level impact; level-0 edges of 8-10 cm).
SURFACE_GROUND_TOL = 0.005   # of the mean level-0 edge length


def scene_name(path):
    return os.path.splitext(os.path.basename(path))[0]


@dataclasses.dataclass
class Frame:
    """The state after one frame, copied to numpy (float64)."""
    time: float
    dt: float                # the largest step of the frame, s
    x: np.ndarray            # (N, 3) m
    needed: np.ndarray       # (N,) bool: used or hanging, the vertices that carry the body
    dof: np.ndarray          # (N,) bool: used and not hanging, the vertices that carry mass
    mass: np.ndarray         # (N,) kg, lumped on the active set
    active: np.ndarray       # (T,) bool
    strain: np.ndarray       # (T,) Green strain magnitude
    surface_x: np.ndarray    # (M, 3) m, the visible surface's vertices
    surface_y_min: float     # lowest point of the visible surface, m
    probes: dict


@dataclasses.dataclass
class Trajectory:
    name: str
    scene: object
    run: Run
    rest: Frame              # the state before the first step
    frames: list
    setup_seconds: float
    run_seconds: float

    def com(self, frame):
        """Centre of mass (3,) of the active set, m."""
        return (frame.mass[frame.dof, None] * frame.x[frame.dof]).sum(axis=0) / frame.mass[frame.dof].sum()


def snapshot(run, dt):
    snap = run.snapshot()
    used, hanging = snap.vertex_used, snap.vertex_hanging
    positions, _, _ = run.surface()
    return Frame(time=run.time, dt=dt, x=snap.x.astype(np.float64), needed=used | hanging,
                 dof=used & ~hanging, mass=run.sim.active.vertex_mass.to_numpy().astype(np.float64),
                 active=snap.tet_active, strain=run.tet_strain_magnitude(), surface_x=positions.astype(np.float64),
                 surface_y_min=float(np.min(positions[:, 1])), probes=run.probe_displacements())


def simulate(path):
    name = scene_name(path)
    options = SMOKE.get(name, DEFAULT_SMOKE)
    scene = load_scene(path)
    scene = dataclasses.replace(
        scene, simulation=dataclasses.replace(scene.simulation, frames=options["frames"]),
        levels=dataclasses.replace(scene.levels, **options.get("levels", {})))
    start = time.perf_counter()
    run = Run(scene, os.path.dirname(path), log=lambda *args: None)  # the session's temporary cache
    setup = time.perf_counter() - start
    rest = snapshot(run, 0.0)
    frames = []
    start = time.perf_counter()
    for _ in range(scene.simulation.frames):
        dt = run.current_dt()  # the frame's steps are no longer (equal steps, sim.timestep.equal_steps)
        stats = run.advance_frame()
        frames.append(snapshot(run, max(dt, stats.dt)))
    return Trajectory(name, scene, run, rest, frames, setup, time.perf_counter() - start)


@pytest.fixture(scope="module")
def trajectories():
    """name -> Trajectory, simulated on first use (one Taichi session for the module)."""
    init_taichi("cpu", "f32")
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = simulate(os.path.join(ROOT, "scenes", f"{name}.py"))
            t = cache[name]
            print(f"{name}: set-up {t.setup_seconds:.1f} s, {len(t.frames)} frames {t.run_seconds:.1f} s")
        return cache[name]

    return get


# ------------------------------------------------------------------ every scene
def test_scenes_are_found():
    names = [scene_name(p) for p in SCENE_FILES]
    for required in ("cantilever", "anisotropic_block", "anisotropic_block_rotated", "stiff_soft_block",
                     "rubber_ball"):
        assert required in names, f"docs/scenes.md requires scenes/{required}.py"


def det_F(tree, x, active):
    """(A,) det F = det(Ds) / det(Dm) of the active tets (rest tets are positively oriented)."""
    tets = tree.tet_vertices[active]
    def edge_det(p):
        return np.linalg.det(np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=-1))
    return edge_det(x[tets]) / edge_det(tree.vertex_rest[tets])


def level0_edge_length(tree):
    corners = tree.vertex_rest[tree.level_tets(0)]
    return float(np.linalg.norm(corners[:, [1, 2, 3, 2, 3, 3]] - corners[:, [0, 0, 0, 1, 1, 2]], axis=2).mean())


@pytest.mark.parametrize("path", SCENE_FILES, ids=scene_name)
def test_scene_stays_healthy(trajectories, path):
    t = trajectories(scene_name(path))
    tree, fixed = t.run.tree, t.run.fixed
    assert t.frames, "no frame simulated"
    for k, frame in enumerate(t.frames, start=1):
        bad = ~np.all(np.isfinite(frame.x[frame.needed]), axis=1)
        assert not bad.any(), f"frame {k}: {bad.sum()} vertices with non-finite positions"
        J = det_F(tree, frame.x, frame.active)
        assert np.all(J > 0), (f"frame {k}: {np.sum(J <= 0)} of {len(J)} active tets inverted "
                               f"(min det F {J.min():.3g})")
        held = fixed & frame.needed
        if fixed.any():
            assert held.any(), f"frame {k}: no fixed vertex is part of the active set"
            moved = np.abs(frame.x[held] - tree.vertex_rest[held]).max()
            assert moved <= FIXED_TOL, f"frame {k}: a fixed vertex moved by {moved:.3g} m"
        ground = t.scene.simulation.ground_height
        if ground is not None and tree.surface is not None:
            sag = SURFACE_GROUND_TOL * level0_edge_length(tree)
            assert frame.surface_y_min >= ground - sag, (
                f"frame {k}: the drawn surface sank to y = {frame.surface_y_min:.4g} m below the ground")
        elif ground is not None:
            lowest = frame.x[frame.dof, 1].min()
            assert lowest >= ground - GROUND_TOL, f"frame {k}: a vertex sank to y = {lowest:.4g} m below the ground"
            hanging = frame.needed & ~frame.dof
            if hanging.any():
                sag = HANGING_GROUND_TOL * level0_edge_length(tree)
                lowest = frame.x[hanging, 1].min()
                assert lowest >= ground - sag, f"frame {k}: a hanging node sank to y = {lowest:.4g} m below the ground"


# ------------------------------------------------------------------ physical checks
def expected_drop(gravity, damping, t, v0=(0.0, 0.0, 0.0)):
    """(3,) displacement of a free body's centre of mass after t seconds from velocity v0, m:
    v0 t + g t^2 / 2, or with mass-proportional damping c:
    v0 (1 - exp(-c t)) / c + g / c (t - (1 - exp(-c t)) / c)."""
    g, v0 = np.asarray(gravity, dtype=np.float64), np.asarray(v0, dtype=np.float64)
    if damping == 0:
        return v0 * t + 0.5 * g * t * t
    decay = (1.0 - np.exp(-damping * t)) / damping
    return v0 * decay + g / damping * (t - decay)


def frames_before_contact(t):
    """The frames before any simulated vertex touched the ground (all of them without one)."""
    ground = t.scene.simulation.ground_height
    before = []
    for frame in t.frames:
        if ground is not None and frame.x[frame.needed, 1].min() <= ground + GROUND_TOL:
            break
        before.append(frame)
    return before


def check_free_fall(t, min_frames=3):
    """Internal forces sum to zero, so before contact the centre of mass falls exactly as a point
    mass does. Symplectic Euler runs ahead of g t^2 / 2 by g t dt / 2 (x_n = g dt^2 n (n + 1) / 2),
    so that is the tolerance, plus 1e-4 m for f32 rounding over a few hundred position updates."""
    simulation = t.scene.simulation
    assert not t.run.fixed.any(), f"{t.name}: the free-fall check needs a free body"
    before = frames_before_contact(t)
    assert len(before) >= min_frames, f"{t.name}: only {len(before)} frames before contact"
    com0 = t.com(t.rest)
    g = np.linalg.norm(simulation.gravity)
    for k, frame in enumerate(before, start=1):
        got = t.com(frame) - com0
        want = expected_drop(simulation.gravity, simulation.velocity_damping, frame.time, simulation.initial_velocity)
        tol = 0.5 * g * frame.time * frame.dt + 1e-4
        assert np.abs(got - want).max() <= tol, (
            f"{t.name} frame {k} (t = {frame.time:.3f} s): centre of mass moved {got} m, "
            f"free fall predicts {want} m (tolerance {tol:.2g} m)")
    return before


def probe_y(t, probe):
    """(frames,) y displacement of a probe, m."""
    return np.array([frame.probes[probe][1] for frame in t.frames])


def check_sags_along_gravity(t):
    """A held body under gravity moves along gravity: its centre of mass descends."""
    g = np.asarray(t.scene.simulation.gravity, dtype=np.float64)
    moved = t.com(t.frames[-1]) - t.com(t.rest)
    assert moved @ g > 0, f"{t.name}: the centre of mass moved {moved} m, not along gravity {g}"


def check_cantilever(t):
    """The tip moves down, and further than the centre of mass: the wall holds the root."""
    check_sags_along_gravity(t)
    tip = probe_y(t, "tip")
    assert np.all(np.diff(tip) < 0) and tip[-1] < -1e-3, f"cantilever tip y displacement per frame {tip} m"
    com_drop = t.com(t.frames[-1])[1] - t.com(t.rest)[1]
    assert tip[-1] < com_drop, f"tip moved {tip[-1]:.4f} m but the centre of mass {com_drop:.4f} m"


def check_rubber_ball(t):
    """Free fall until contact, then the ground stops it (never below: checked every frame
    in test_scene_stays_healthy) and it bounces back up."""
    before = check_free_fall(t, min_frames=3)  # 0.2 m = 1 m/s t + g t^2 / 2: contact at 0.12 s, frame 4
    assert len(before) < len(t.frames), "the ball never reached the ground; run more frames"
    heights = np.array([t.com(frame)[1] for frame in t.frames])
    lowest = int(np.argmin(heights))
    assert lowest < len(t.frames) - 1 and heights[-1] - heights[lowest] > 0.01, (
        f"no rebound: centre of mass heights per frame {np.round(heights, 4)} m")
    # The drawn surface, not the voxels, is what meets the ground (sim.contact): it touches it
    # (within the tolerance that test_scene_stays_healthy allows it below).
    ground = t.scene.simulation.ground_height
    deepest = min(frame.surface_y_min for frame in t.frames)
    print(f"rubber_ball: the drawn surface's lowest point {1e3 * (deepest - ground):.3f} mm from the ground")
    assert deepest <= ground + SURFACE_GROUND_TOL * level0_edge_length(t.run.tree), (
        f"the drawn surface never came down to the ground: lowest y = {deepest:.4f} m")


def check_mesh_drop(t):
    check_free_fall(t, min_frames=len(t.frames))


def region_strain(t, frame):
    """Mean strain magnitude of the active tets per material index, by rest centroid."""
    tree = t.run.tree
    centroids = tree.vertex_rest[tree.tet_vertices[frame.active]].mean(axis=1)
    index = np.asarray(t.scene.material.region(centroids)).astype(int).reshape(-1)
    strain = frame.strain[frame.active]
    return np.array([strain[index == k].mean() for k in range(len(t.scene.materials))])


def check_stiff_soft_block(t):
    """The stiff part strains less than the soft part although it holds the larger bending moment.
    Static beam theory: strain ~ M / E with M ~ (L - x)^2, so 20x stiffer at the wall gives a mean
    strain ratio of about 0.35 (0.35 after 2 frames, 0.5 after 1 while the wave crosses the soft
    half). The test asks for < 0.7: the same material throughout would give ~7, swapped ones ~140."""
    stiffness = [np.linalg.eigvalsh(m.C).max() for m in t.scene.materials]
    stiff, soft = int(np.argmax(stiffness)), int(np.argmin(stiffness))
    strain = region_strain(t, t.frames[-1])
    assert strain[soft] > 0, "the soft part does not strain at all"
    assert strain[stiff] < 0.7 * strain[soft], (
        f"mean strain: stiff part {strain[stiff]:.3g}, soft part {strain[soft]:.3g}")


def check_anisotropic_block(t):
    check_sags_along_gravity(t)
    assert probe_y(t, "tip").min() < -1e-3, "the anisotropic block's tip did not sag"


def check_indentation(t):
    """The sphere presses the top face down by about its depth, and no node is inside it."""
    tool = t.scene.colliders[0]
    last = t.frames[-1]
    centre = tool.position(last.time)
    depth = -(centre[1] - tool.radius)   # of the sphere's bottom below the top face, m
    assert depth > 0.005, f"the sphere is only {depth:.4f} m in by frame {len(t.frames)}"
    pressed = probe_y(t, "under_tool")[-1]
    assert -depth - 1e-6 <= pressed < -0.2 * depth, f"the top under the sphere moved {pressed:.4f} m, the sphere is {depth:.4f} m in"
    inside = tool.depth(last.x[last.dof], last.time).max()
    assert inside <= 1e-6, f"a node {inside:.2e} m inside the sphere"


def check_ball_against_wall(t):
    """The ball flies at the wall, meets it with its drawn surface, which goes no further in
    than SURFACE_GROUND_TOL (the voxels it is embedded in may, where they reach past it), and
    comes back."""
    wall = t.scene.colliders[0]
    sag = SURFACE_GROUND_TOL * level0_edge_length(t.run.tree)
    deepest = max(wall.depth(frame.surface_x, frame.time).max() for frame in t.frames)   # > 0: inside
    print(f"ball_against_wall: the drawn surface {1e3 * deepest:.3f} mm into the wall at most")
    assert -sag <= deepest <= sag, f"the drawn surface went {deepest:.2e} m into the wall (negative: never reached it)"
    x = np.array([t.com(frame)[0] for frame in t.frames])
    turn = int(np.argmax(x))
    assert 0 < turn < len(x) - 1 and x[-1] < x[turn] - 1e-3, f"no bounce off the wall: centre of mass x {np.round(x, 4)} m"


PHYSICS = {
    "ball_against_wall": check_ball_against_wall,
    "cantilever": check_cantilever,
    "indentation": check_indentation,
    "rubber_ball": check_rubber_ball,
    "mesh_drop": check_mesh_drop,
    "stiff_soft_block": check_stiff_soft_block,
    "anisotropic_block": check_anisotropic_block,
    "anisotropic_block_rotated": check_anisotropic_block,
}


@pytest.mark.parametrize("path", SCENE_FILES, ids=scene_name)
def test_scene_physics(trajectories, path):
    t = trajectories(scene_name(path))
    check = PHYSICS.get(t.name)
    if check is None:  # a new scene: the check for its kind until it gets its own
        check = check_sags_along_gravity if t.run.fixed.any() else check_free_fall
    check(t)


def axial_modulus(material, axis=0):
    """Young's modulus along ``axis`` (Pa): 1 / S_aa with S = C^-1 the compliance."""
    return 1.0 / np.linalg.inv(material.C)[axis, axis]


def test_rotated_fibres_sag_more(trajectories):
    """Paper Fig. 3: turning the fibres across the beam makes it bend against its soft direction.
    Beam theory: static tip sag ~ 1 / E along the beam, 10x here. In 6 frames the stiff beam
    has already swung back (its largest sag is at frame 4, first bending period ~0.25 s) while
    the soft one still falls, so the largest sags differ by less than 10x (~4x observed); the
    test asks for 2x."""
    original, rotated = trajectories("anisotropic_block"), trajectories("anisotropic_block_rotated")
    E_original, E_rotated = axial_modulus(original.scene.material), axial_modulus(rotated.scene.material)
    assert E_rotated < 0.5 * E_original, f"beam-axis moduli {E_original:.3g} and {E_rotated:.3g} Pa"
    sag_original, sag_rotated = -probe_y(original, "tip").min(), -probe_y(rotated, "tip").min()
    assert sag_original > 0
    assert sag_rotated > 2.0 * sag_original, (
        f"largest tip sag: fibres along the beam {sag_original:.4f} m, rotated {sag_rotated:.4f} m")
