"""A scene brought to life: tree, constants, simulator, time stepping by frames, probes, stats.

``Run`` is what main.py, the viewers, the tests and the benchmark drive. It needs
an initialised Taichi (``ti.init``) and knows nothing of windows or files.
"""
import os
import time
from dataclasses import dataclass, field, replace

import numpy as np
import taichi as ti

from precompute import precompute_levels
from sim.body import body_materials, build_tree, check_precision, group_sum
from sim.colliders import PointLoad, SurfacePressure, check_start_clear, held_components
from sim.scene import SceneError, fixed_mask
from sim.model import Constants
from sim.prescribed import prescribed_groups
from sim.simulator import Simulator, TimeStepping
from sim.switching import SwitchingOptions
from sim.surface import SurfaceBuilder, embedded_positions
from sim.timestep import MAX_STEPS, run_cost, stable_dt_per_level


@dataclass
class FrameStats:
    """What one frame did. steps: steps of the finest active level, dt s long (the last ones'
    dt when a switch changed it); step_seconds: wall time per such step (median not needed: one
    frame); cycle: the last cycle's length, s (Simulator.step); element_evaluations: element
    force evaluations, each level's at its own rate."""
    frame: int
    time: float
    steps: int
    dt: float
    step_seconds: float
    refinements: int
    coarsenings: int
    active_per_level: list
    hanging: int
    probes: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)   # sim.output.energy_and_momentum
    collider_forces: dict = field(default_factory=dict)   # {name: (3,) N}, mean over the frame
    static_residual: float | None = None   # a static solve's |residual force| / |forces acting|
    cycle: float = 0.0
    element_evaluations: int = 0

    def row(self):
        """Flat dict for stats.csv."""
        out = dict(frame=self.frame, time=f"{self.time:.6f}", steps=self.steps, dt=f"{self.dt:.3e}",
                   cycle_s=f"{self.cycle:.3e}", element_evaluations=self.element_evaluations,
                   step_ms=f"{1e3 * self.step_seconds:.4f}", refinements=self.refinements,
                   coarsenings=self.coarsenings, hanging=self.hanging)
        for level, n in enumerate(self.active_per_level):
            out[f"active_L{level}"] = n
        if self.energy:
            for name in ("kinetic", "elastic", "gravitational"):
                out[f"{name}_energy_J"] = f"{self.energy[name]:.9e}"
            for name in ("momentum", "angular_momentum"):
                for axis, value in zip("xyz", self.energy[name]):
                    out[f"{name}_{axis}"] = f"{value:.9e}"
        for name, d in self.probes.items():
            for axis, value in zip("xyz", d):
                out[f"{name}_d{axis}"] = f"{value:.6e}"
        if self.static_residual is not None:
            out["static_residual"] = f"{self.static_residual:.3e}"
        for name, force in self.collider_forces.items():
            for axis, value in zip("xyz", force):
                out[f"{name}_force_{axis}"] = f"{value:.6e}"
        return out


# In the project folder, whatever the working directory; CACHE_ENV names another folder (the
# tests point it at a temporary one, so they never read or write the project's cache).
PROJECT_CACHE_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".cache", "precompute")
CACHE_ENV = "ADAPTIVE_FEM_CACHE"
DEFAULT_CACHE = "default"


def default_cache_dir():
    """The precompute cache folder of runs that name none: $ADAPTIVE_FEM_CACHE, else the project's."""
    return os.environ.get(CACHE_ENV) or PROJECT_CACHE_DIR


# Frames in a row with many inverted tets before the run is declared lost.
INVERTED_FRAMES = 10
# A tet whose vertices move relative to each other faster than this many elastic wave
# speeds is exploding. Absolute speed is no test (a falling or thrown body may outrun the
# wave speed), and violent but stable impacts reach about 2x (a rubber ball hitting the
# ground at Mach 1); an explicit instability grows by orders of magnitude per step.
DEFORMATION_SPEED_FACTOR = 4.0


class BlowUp(RuntimeError):
    """The simulation diverged; the message says when, where and what to change."""


def prepare_body(scene, scene_dir=".", cache_dir=DEFAULT_CACHE, log=print):
    """Tree, materials and precomputed coarse constants of a scene (no Taichi needed).

    cache_dir: the precompute cache folder; DEFAULT_CACHE: default_cache_dir(); None: no cache.
    The cheap checks of the scene (fixed set, materials, colliders clear of the body) run before the precompute.
    """
    tree = build_tree(scene, scene_dir, log)
    materials = body_materials(scene, tree)
    fixed = fixed_mask(scene, tree.vertex_rest)
    colliders = scene.all_colliders
    has_ground = scene.simulation.ground_height is not None   # then it is the first collider
    field_names = ["Simulation.ground_height" if has_ground and i == 0 else
                   f"{type(collider).__name__} {collider.name!r}.motion" for i, collider in enumerate(colliders)]
    size = float(np.ptp(tree.vertex_rest, axis=0).max())
    check_start_clear(colliders, tree.vertex_rest[~fixed], field_names, size)
    if tree.surface is not None:   # it keeps the nodes off colliders (sim.contact): it must start clear too
        # as fixed vertices may lie inside colliders, so may samples whose level-0 tet is all fixed
        samples = tree.surface.samples[~np.all(fixed[tree.tet_vertices[tree.surface.sample_tet[0]]], axis=1)]
        check_start_clear(colliders, samples, field_names, size, what="surface points (contact samples)")
    if cache_dir == DEFAULT_CACHE:
        cache_dir = default_cache_dir()
    pre = precompute_levels(tree, materials.fine_C, materials.fine_D, linear_tol=scene.levels.linear_tol,
                            samples=scene.levels.precompute_samples, cache_dir=cache_dir, log=log)
    return tree, materials, pre


def _level_bounds(levels):
    """(the finest level a run may use, its uniform level) from sim.scene.Levels."""
    uniform_level = levels.uniform_level if levels.uniform_level is not None else levels.finest
    if levels.mode == "uniform":
        return uniform_level, uniform_level
    return (levels.max_level if levels.max_level is not None else levels.finest), uniform_level


def _switching_options(levels, finest_allowed):
    return SwitchingOptions.from_levels(levels, finest_allowed) if levels.mode == "adaptive" else None


class Run:
    """One scene, ready to step. mode and levels come from scene.levels. The body can be pulled
    by a spring on one vertex (``pull``: the interactive window's mouse)."""

    def __init__(self, scene, scene_dir=".", cache_dir=DEFAULT_CACHE, log=print):
        self.scene = scene
        self.log = log
        levels = scene.levels
        self.tree, materials, self.precompute = prepare_body(scene, scene_dir, cache_dir, log)
        tree, pre = self.tree, self.precompute
        fixed = fixed_mask(scene, tree.vertex_rest)
        self.constants = Constants.from_per_tet(pre.tet_C, pre.tet_D, pre.strain_lower, pre.strain_upper)
        self.level_dt_limit, elastic_limit = stable_dt_per_level(tree, pre.tet_C, pre.tet_D, materials.tet_density)
        if self.level_dt_limit[-1] < 0.5 * elastic_limit[-1]:
            log(f"note: viscosity cuts the stable time step {elastic_limit[-1] / self.level_dt_limit[-1]:.0f}x "
                f"(to {self.level_dt_limit[-1]:.2g} s); lower the material's viscosity for faster runs")
        self.finest_allowed, self.uniform_level = _level_bounds(levels)
        sim_options = scene.simulation
        if sim_options.dt is not None:
            limit = self.level_dt_limit[self.finest_allowed]
            if sim_options.dt > limit:
                raise SceneError(f"Simulation.dt: {sim_options.dt:.3g} s exceeds the stable limit "
                                 f"{limit:.3g} s of level {self.finest_allowed}; use dt <= {limit:.3g} or dt=None")
        check_precision(tree, materials, pre.tet_C)   # before the step count: a body too small for f32 has a tiny dt too
        time_stepping = TimeStepping(self.level_dt_limit, sim_options.dt, sim_options.dt_safety, levels.time_stepping)
        start_level = min(levels.start_level if levels.mode == "adaptive" else self.uniform_level, self.finest_allowed)
        self.cost = run_cost(sim_options.frames, sim_options.frame_time, time_stepping.dt_for(start_level),
                             time_stepping.dt_for(self.finest_allowed), tree.level_tet_count[start_level],
                             tree.level_tet_count[self.finest_allowed], levels.element)
        if self.cost.steps_high > MAX_STEPS:
            raise SceneError(
                f"Simulation.frames: {sim_options.frames} frames ({self.cost.simulated:.4g} s simulated) at the "
                f"{time_stepping.dt_for(self.finest_allowed):.3g} s time step of level {self.finest_allowed} take "
                f"{self.cost.steps_high:.3g} steps, over the limit of {MAX_STEPS:.0e}: simulate fewer frames, or use "
                f"fewer Levels, a coarser mesh or a softer material")
        switching = _switching_options(levels, self.finest_allowed)
        point_loads = [load for load in sim_options.loads if isinstance(load, PointLoad)]
        pressures = [load for load in sim_options.loads if isinstance(load, SurfacePressure)]
        self.sim = Simulator(tree, self.constants, materials.tet_density, fixed,
                             gravity=sim_options.gravity, damping=sim_options.velocity_damping,
                             colliders=scene.all_colliders,
                             held=held_components(sim_options.fixed_components, tree.vertex_rest),
                             initial_velocity=sim_options.initial_velocity,
                             switching=switching, switch_interval=levels.switch_interval,
                             time_stepping=time_stepping, pressures=pressures,
                             prescribed=prescribed_groups(sim_options.prescribed, tree.vertex_rest))
        level0 = tree.vertex_rest[:tree.level_vertex_start[1]]
        self.loads = [(load, load.vertices(level0)) for load in point_loads]
        self.pressures = pressures
        self._poke_force = np.zeros((tree.vertex_count, 3))
        self.fixed = fixed
        self.wave_speed = materials.max_wave_speed
        self.inverted_frames = 0
        self.tet_material = self._tet_material(materials.fine_material)
        self.surface_builder = SurfaceBuilder(tree)
        self.probe_vertices = self._probe_vertices()
        self.reset()

    # ------------------------------------------------------------ set-up helpers
    def _tet_material(self, fine_material):
        """(T,) material index per tet of every level: the majority of its finest descendants."""
        tree = self.tree
        out = np.empty(tree.tet_count, dtype=np.int32)
        for level in range(tree.level_count):
            group = 8 ** (tree.finest_level - level)
            s, c = tree.level_tet_start[level], tree.level_tet_count[level]
            out[s:s + c] = np.rint(group_sum(fine_material.astype(np.float64), group) / group)
        return out

    def _probe_vertices(self):
        level0 = self.tree.vertex_rest[:self.tree.level_vertex_start[1]]
        probes = {}
        for name, predicate in self.scene.probes.items():
            mask = np.asarray(predicate(level0), dtype=bool).reshape(-1)
            if mask.shape != (len(level0),) or not mask.any():
                raise SceneError(f"Scene.probes[{name!r}]: selects no level-0 vertex")
            probes[name] = np.flatnonzero(mask)
        return probes

    def use_levels(self, levels):
        """Other level options on this run's body and kernels, with nothing built again, and a
        reset (bench/run.py steps a sweep on one Run: a build and its kernels' loading take
        longer than many of its runs): another uniform level, start level, finest level, time
        stepping or switching tolerances. What the body and its kernels were built from (count,
        element, mode, linear_tol, precompute_samples) stays; run.cost stays the built scene's."""
        built = self.scene.levels
        kept = [name for name in ("count", "element", "mode", "linear_tol", "precompute_samples")
                if getattr(levels, name) != getattr(built, name)]
        if kept:
            raise ValueError(f"Run.use_levels: {', '.join(kept)} must stay as built "
                             f"({', '.join(f'{name}={getattr(built, name)!r}' for name in kept)})")
        self.scene = replace(self.scene, levels=levels)
        self.finest_allowed, self.uniform_level = _level_bounds(levels)
        self.sim.switching = _switching_options(levels, self.finest_allowed)
        self.sim.switch_interval = int(levels.switch_interval)
        self.sim.time_stepping = replace(self.sim.time_stepping, mode=levels.time_stepping)
        self.reset()

    # ------------------------------------------------------------ stepping
    @property
    def adaptive(self):
        return self.scene.levels.mode == "adaptive"

    def reset(self):
        start = self.scene.levels.start_level if self.adaptive else self.uniform_level
        self.sim.reset(min(start, self.finest_allowed))
        self._poke_force[:] = 0.0
        self._upload_external_forces()
        self.frame = 0
        self.inverted_frames = 0
        self._snapshot = None

    @property
    def time(self):
        """Simulated time, s."""
        return self.sim.time

    @property
    def step_count(self):
        return self.sim.step_count

    @property
    def finest_active(self):
        return self.sim.finest_active_level

    def current_dt(self):
        """The longest cycle the active set allows now, s: the finest active level's step (the
        scene's dt, or dt_safety x the stable limits) times the cycle's steps (Simulator.step)."""
        return self.sim.finest_step_limit() * self.sim.cycle_steps

    def step(self, dt_limit=float("inf")):
        """One cycle (Simulator.step) no longer than dt_limit (s); returns its SwitchResult."""
        self._snapshot = None
        return self.sim.step(dt_limit)

    def advance_to(self, end_time):
        """Steps until ``end_time`` (s) as frames do (Simulator.advance_to); returns (steps, SwitchResult)."""
        self._snapshot = None
        return self.sim.advance_to(end_time)

    def advance_frame(self):
        """Steps until one frame_time has passed; the step shrinks if a finer level appears."""
        frame_end = (self.frame + 1) * self.scene.simulation.frame_time
        if self.loads or self.pressures:
            self._upload_external_forces()   # the loads at the frame's start, held over its steps
        ti.sync()
        self._evaluations_before = self.sim.element_evaluations
        start = time.perf_counter()
        steps, switched = self.advance_to(frame_end)
        refinements, coarsenings = switched.refined, switched.coarsened
        ti.sync()
        seconds = time.perf_counter() - start
        self.frame += 1
        return self._frame_stats(steps, seconds, refinements, coarsenings)

    def _frame_stats(self, steps, seconds, refinements, coarsenings):
        stats = self.sim.stats()
        return FrameStats(self.frame, self.time, steps, self.sim.last_dt, seconds / max(steps, 1),
                          refinements, coarsenings, stats["active_per_level"], stats["hanging"],
                          self.probe_displacements(), self.energy_and_momentum(), self.sim.contact.forces(),
                          cycle=self.sim.last_dt * self.sim.cycle_steps,
                          element_evaluations=self.sim.element_evaluations - self._evaluations_before)

    def solve_static(self, tol=None, max_steps=None):
        """Relax to the equilibrium under gravity, loads and the colliders as they stand at the
        current time (Simulator.solve_static), as one frame: returns (FrameStats, StaticResult).
        tol: Simulation.static_tol unless given; max_steps: sim.timestep.MAX_STEPS unless given.
        The frame's collider forces are those of the last steps, the equilibrium's."""
        self._snapshot = None
        tol = self.scene.simulation.static_tol if tol is None else tol
        if self.loads or self.pressures:
            self._upload_external_forces()
        ti.sync()
        self._evaluations_before = self.sim.element_evaluations
        start = time.perf_counter()
        result = self.sim.solve_static(tol, int(MAX_STEPS if max_steps is None else max_steps))
        ti.sync()
        self.frame += 1
        frame = self._frame_stats(result.steps, time.perf_counter() - start, result.refined, result.coarsened)
        frame.static_residual = result.residual
        return frame, result

    def energy_and_momentum(self):
        """The frame's energies and momenta (sim.output.energy_and_momentum), from the snapshot."""
        # imported here: sim.output brings the renderers' modules, which a Run does not need
        # (importing them with sim.runner, as tests/conftest.py does, broke later GGUI renders)
        from sim.output import energy_and_momentum

        return energy_and_momentum(self, self.sim.active.vertex_mass.to_numpy())

    def snapshot(self):
        """The state as of now, read from the device once per frame (sim.simulator.Snapshot)."""
        if self._snapshot is None:
            self._snapshot = self.sim.snapshot()
        return self._snapshot

    def set_positions(self, x):
        """Positions (N, 3) m (tests and tools); hanging vertices follow."""
        self.sim.set_positions(x)
        self._snapshot = None

    def set_velocities(self, v):
        self.sim.set_velocities(v)
        self._snapshot = None

    def check_health(self, stats):
        """Raise BlowUp with a one-line diagnosis when the run has diverged.

        Diverged means: a non-finite position or velocity; the vertices of an active tet
        moving relative to each other (rigid translation removed) faster than
        DEFORMATION_SPEED_FACTOR x the material's largest elastic wave speed (an
        explicit instability; a fast fall or a hard impact is not); or a tenth of the
        active tets inverted for INVERTED_FRAMES frames in a row (the inversion
        treatment could not recover).
        """
        snap = self.snapshot()
        x, v, used = snap.x, snap.v, snap.vertex_used
        problem = None
        if not np.all(np.isfinite(x[used])) or not np.all(np.isfinite(v[used])):
            problem = "non-finite positions or velocities"
        elif (speed := self.deformation_speed(v)) > DEFORMATION_SPEED_FACTOR * self.wave_speed:
            problem = (f"the vertices of a tet move apart at {speed:.3g} m/s, over {DEFORMATION_SPEED_FACTOR:g}x "
                       f"the elastic wave speed {self.wave_speed:.3g} m/s")
        else:
            inverted = self.inverted_fraction(x)
            self.inverted_frames = self.inverted_frames + 1 if inverted > 0.1 else 0
            if self.inverted_frames >= INVERTED_FRAMES:
                problem = f"{100 * inverted:.0f}% of the active tets stayed inverted for {INVERTED_FRAMES} frames"
        if problem:
            level = self.finest_active
            limit = self.level_dt_limit[level]
            cause = ("dt within 20 % of the stable limit, a bound that nonlinear strains can exceed"
                     if stats.dt > 0.8 * limit else "dt over the stable limit or an unbounded load")
            raise BlowUp(
                f"frame {stats.frame} (t = {stats.time:.4g} s): {problem} (finest active level {level}, "
                f"dt {stats.dt:.3g} s, stable limit {limit:.3g} s); likely cause: {cause}; lower Simulation.dt or "
                f"dt_safety (default 0.4), soften the load, or add viscosity")

    def deformation_speed(self, v=None):
        """Largest speed of an active tet's node relative to the mean velocity of its nodes, m/s."""
        v = self.snapshot().v if v is None else v
        active = np.flatnonzero(self.snapshot().tet_active)
        nodes = v[(self.tree.tet_nodes if self.tree.quadratic else self.tree.tet_vertices)[active]]
        relative = nodes - nodes.mean(axis=1, keepdims=True)
        return float(np.sqrt(np.max(np.sum(relative ** 2, axis=2), initial=0.0)))

    def inverted_fraction(self, x=None):
        """Fraction of the active tets with det F <= 0."""
        x = self.snapshot().x if x is None else x
        active = np.flatnonzero(self.snapshot().tet_active)
        corners = x[self.tree.tet_vertices[active]]
        Ds = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 0]], axis=2)
        return float(np.mean(np.linalg.det(Ds) <= 0)) if len(active) else 0.0

    def probe_displacements(self):
        """Mean displacement (3,) of each probe's level-0 vertices, m."""
        if not self.probe_vertices:
            return {}
        x = self.snapshot().x
        rest = self.tree.vertex_rest
        return {name: (x[ids] - rest[ids]).mean(axis=0) for name, ids in self.probe_vertices.items()}

    # ------------------------------------------------------------ the poke
    POKE_FREQUENCY = 1.0   # Hz: the spring's, with the whole body's mass on it, critically damped
    POKE_FORCE_LIMIT = 3.0   # the spring's force at most this many times the body's weight under 1 g
    POKE_REACH = 0.2   # of the body's diagonal: the spring holds the free vertices this near the grabbed one

    def pickable_vertices(self):
        """Indices of the vertices a poke may grab: level-0 corners in use (never hanging, kept at every level)."""
        snap = self.snapshot()
        return np.flatnonzero((self.tree.vertex_level == 0) & snap.vertex_used & ~self.fixed)

    def pull(self, vertex, target):
        """Until the next call, a spring from ``vertex`` to ``target`` (3,) m pulls the body (None:
        let go). It holds the free vertices within POKE_REACH of the body's size (a point force
        on one node would tear its elements), spread by mass; its stiffness gives the whole
        body a POKE_FREQUENCY oscillation on it, its damping is critical, and its force is
        capped at POKE_FORCE_LIMIT x the body's weight."""
        force = self._poke_force
        force[:] = 0.0
        if vertex is not None:
            snap = self.snapshot()
            mass = self.sim.active.vertex_mass.to_numpy().astype(np.float64)
            rest = self.tree.vertex_rest
            reach = self.POKE_REACH * np.linalg.norm(np.ptp(rest, axis=0))
            held = (snap.vertex_used & ~snap.vertex_hanging & ~self.fixed
                    & (np.linalg.norm(rest - rest[vertex], axis=1) <= reach))
            held[vertex] = True
            share = mass * held / (mass * held).sum()
            body = float(mass.sum())
            stiffness = body * (2 * np.pi * self.POKE_FREQUENCY) ** 2
            velocity = share @ snap.v
            pull = stiffness * (np.asarray(target, dtype=np.float64) - snap.x[vertex]) \
                - 2 * np.sqrt(stiffness * body) * velocity
            limit = self.POKE_FORCE_LIMIT * body * 9.81
            length = np.linalg.norm(pull)
            if length > limit:
                pull *= limit / length
            force[:] = share[:, None] * pull[None, :]
        self._upload_external_forces()

    def _upload_external_forces(self):
        """The point loads at the current time plus the poke's spring, as the step's external
        forces, and the surface pressures at the current time."""
        if self.pressures:
            self.sim.pressure.set([pressure.at(self.time) for pressure in self.pressures])
        force = self._poke_force.copy()
        for load, vertices in self.loads:
            force[vertices] += load.at(self.time) / len(vertices)
        self.sim.set_external_force(force)

    # ------------------------------------------------------------ what a viewer needs
    def surface(self, embedded=True):
        """(positions (V, 3), triangles (K, 3), tet (K,) or per-vertex tet) of the visible surface.

        Voxelized bodies show their embedded original surface (unless embedded=False); others the
        closed surface of the active set. Returns (positions, triangles, tet_per_vertex).
        """
        snap = self.snapshot()
        x, active = snap.x, snap.tet_active
        if embedded and self.tree.surface is not None:
            positions, tet = embedded_positions(self.tree, active, x)
            return positions, self.tree.surface.faces, tet
        tris, source = self.surface_builder.triangles(active, snap.vertex_needed)
        # one vertex per triangle corner so each face carries its own tet's colour
        return x[tris.reshape(-1)], np.arange(3 * len(tris)).reshape(-1, 3), np.repeat(source, 3)

    def surface_edges(self):
        """(E, 2, 3) segments, m, of the element edges on the active set's surface: an edge whose
        midpoint node is in use (a quadratic element's, or a finer neighbour's) is drawn through it."""
        snap = self.snapshot()
        return snap.x[self.surface_builder.edge_segments(snap.tet_active, snap.vertex_needed)]

    def tet_strain_magnitude(self):
        """(T,) Frobenius norm of each tet's Green strain tensor (last force pass)."""
        e = self.sim.tet_strain()
        return np.sqrt(np.sum(e[:, :3] ** 2, axis=1) + 0.5 * np.sum(e[:, 3:] ** 2, axis=1))
