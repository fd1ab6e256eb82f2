"""The run time of one body: the model, the state and the kernels that step it (DESIGN.md 6).

The parts, each in its own module:
  sim.model       Model: what never changes (tree, rest shapes, constants, masses)
  sim.state       State: positions, velocities, the active cut, strains
  sim.elements    the element order (node lists, mass fractions, strain and forces)
  sim.active_set  ActiveSet: lists, CSR, hanging vertices, lumped masses
  sim.forces      ElementForces: the force pass
  sim.switching   LevelSwitcher: paper 5's refine and coarsen marks
  sim.contact     Contact: colliders (the ground among them) and held components
``Simulator._step`` reads as the table of contents of one step; ``advance_to`` takes the steps
between switching passes, several a launch on the CPU when the active set is small.
"""
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

from sim.active_set import ActiveSet, Count
from sim.contact import PATH_CAPACITY, Contact
from sim.elements import LinearTet, QuadraticTet
from sim.forces import ElementForces
from sim.model import Model
from sim.prescribed import Prescribed
from sim.pressure import PressureForces
from sim.state import State
from sim.switching import NO_SWITCH, LevelSwitcher, SwitchResult, Tally
from sim.timestep import equal_steps

# Active tets up to which a CPU run takes its steps serially, several per launch: below it a
# launch (~60 us) and a thread-pool hand-off per loop (~15 us) cost more than the second thread
# gains (measured here: 24 tets 14 us a step serial vs 127 us parallel, 1536 tets 1000 vs 626 us).
# $ADAPTIVE_FEM_SERIAL_MAX overrides it; 0: a launch a step always (the tests, which then compile
# one variant of each kernel; tests/test_bitwise.py checks that both give the same bits).
SERIAL_MAX_ACTIVE = 600
SERIAL_ENV = "ADAPTIVE_FEM_SERIAL_MAX"


def serial_max_active():
    """SERIAL_MAX_ACTIVE, or $ADAPTIVE_FEM_SERIAL_MAX when set."""
    value = os.environ.get(SERIAL_ENV)
    if value is None:
        return SERIAL_MAX_ACTIVE
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"${SERIAL_ENV}: a whole number of tets expected, got {value!r}") from None


@dataclass(frozen=True)
class TimeStepping:
    """How long a step is. dt: a fixed step, s; None picks dt_safety x level_dt_limit[L]
    for the finest active level L (DESIGN 8: coarse runs take longer steps)."""
    level_dt_limit: np.ndarray
    dt: float | None = None
    dt_safety: float = 0.4

    def dt_for(self, finest_level):
        return self.dt if self.dt is not None else self.dt_safety * self.level_dt_limit[finest_level]


@dataclass
class Snapshot:
    """The state read from the device once, shared by probes, health checks, surface and export.

    x, v: (N, 3) m, m/s; tet_active: (T,) bool; vertex_used, vertex_hanging: (N,) bool.
    """
    x: np.ndarray
    v: np.ndarray
    tet_active: np.ndarray
    vertex_used: np.ndarray
    vertex_hanging: np.ndarray

    @property
    def vertex_needed(self):
        """Vertices whose positions are maintained (used or hanging)."""
        return self.vertex_used | self.vertex_hanging


# Steps a static solve goes on without lowering its residual by a tenth before it gives up.
STALL_STEPS = 5000


@dataclass(frozen=True)
class StaticResult:
    """How a static solve ended: steps taken; residual: |residual force| / |forces acting|;
    refined, coarsened: tets switched by its passes."""
    steps: int
    residual: float
    converged: bool
    refined: int = 0
    coarsened: int = 0


@ti.data_oriented
class Simulator:
    """One body stepped by kernels over all levels of its tree.

    tree: hierarchy.tree.Hierarchy; constants: sim.model.Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool; gravity (3,) m/s^2; damping: mass-proportional, 1/s; colliders: a sequence
    of sim.colliders' colliders (the ground is a PlaneCollider); held: (N, 3) bool displacement
    components held at rest, or None; loads: whether external_force (N, 3) N, a force per vertex
    the host sets (point loads, the window's poke), is applied; pressure_faces (T, 4) int, the
    index of the surface pressure on each tet face or -1, of pressure_count (sim.pressure), whose
    values the host sets (Simulator.pressure.set); prescribed: sim.prescribed.prescribed_groups()
    (vertex indices, displacement) of fixed vertices moved along paths; initial_velocity (3,) m/s; switching:
    sim.switching.SwitchingOptions, or None for a run that never switches; switch_interval:
    steps between switching passes; time_stepping: TimeStepping (needed by ``step`` only).
    """

    def __init__(self, tree, constants, tet_density, fixed, gravity=(0.0, -9.81, 0.0), damping=0.0,
                 colliders=(), held=None, initial_velocity=(0.0, 0.0, 0.0),
                 switching=None, switch_interval=1, time_stepping=None, loads=False, pressure_faces=None,
                 pressure_count=0, prescribed=()):
        self.tree = tree
        self.model = Model(tree, constants, tet_density, fixed)
        self.state = State(self.model, initial_velocity)
        # The element order follows the tree: a quadratic tree has the edge nodes.
        self.element = (QuadraticTet if tree.quadratic else LinearTet)(self.model, self.state)
        self.active = ActiveSet(self.model, self.state, self.element)
        # pressure_faces (T, 4): sim.pressure's index per tet face, of pressure_count pressures
        self.pressure = (PressureForces(self.model, self.state, self.element, pressure_faces, pressure_count)
                         if pressure_count else None)
        self.forces = ElementForces(self.model, self.active, self.element, self.pressure)
        self.switcher = LevelSwitcher(self.model, self.state, self.active, self.element)
        self.contact = Contact(self.model, colliders, held)
        self.prescribed = Prescribed(self.model, self.state, prescribed)
        # a field, not a Python float the kernels would compile in: scenes differing in it share kernels
        self.damping = ti.field(float, ())
        self.damping[None] = float(damping)
        self.loads = bool(loads)
        self.external_force = ti.Vector.field(3, float, self.model.vertex_count if self.loads else 1)
        self.gravity = ti.Vector.field(3, float, ())             # m/s^2, a field so tests can change it
        self.gravity[None] = list(gravity)
        self.switching = switching
        self.switch_interval = int(switch_interval)
        self.time_stepping = time_stepping
        self.time = 0.0
        self.step_count = 0
        self.finest_active_level = 0
        self.switch_seconds = 0.0   # wall time spent in switching passes (bench/: the switching share)
        self.passes_in_launch = 0   # passes whose marks ran inside a serial launch: not in switch_seconds
        self._last_pass_step = -1   # the step count of the last pass, so none runs twice
        # the static solve's scratch: velocities before a step; sums of residual^2, acting^2, kinetic energy
        self.velocity_before = ti.Vector.field(3, float, self.model.vertex_count)
        self.relax_sums = ti.field(float, 3)
        self.previous_kinetic = ti.field(float, ())
        self.active_count = 0
        # the serial path only on the CPU: on a GPU it would run on one thread
        self.serial_max_active = serial_max_active() if ti.lang.impl.current_cfg().arch == ti.cpu else 0
        self.switcher.allocate_own_node_strain()   # last of all fields (see there), with the offsets
        self.contact.allocate_surface_offsets(self.element, self.state, tree.surface)

    # ------------------------------------------------------------ stepping
    def step(self, dt_limit=math.inf):
        """One time step no longer than dt_limit (s); returns the SwitchResult of its pass."""
        switched = self._pass_if_due()
        dt = min(self.time_stepping.dt_for(self.finest_active_level), dt_limit)
        self.advance(dt, 1)
        self.time += dt
        self.step_count += 1
        return switched

    def advance_to(self, end_time):
        """Steps until ``end_time`` (s) in equal steps, as few as the stable dt allows (not full
        steps and a short last one: sim.timestep.equal_steps), with a switching pass before
        every switch_interval-th step, as ``step`` would. Returns (steps taken, SwitchResult
        summed over the passes). The steps with one dt between two passes go to the device
        together: on the CPU a small active set takes them in one serial launch (advance_serial),
        since a launch costs more than a step of a few hundred elements; else one launch a step.
        Steps of the same dt from one call to the next are what keeps the energy bounded."""
        taken, refined, coarsened = 0, 0, 0
        limit, left = None, 0   # the dt limit the rest of the interval is split for, and its steps left
        while end_time - self.time > 1e-12 * end_time:   # relative: frames of any length take steps
            in_launch = self._passes_in_launch()   # decided before the pass: it may change the path
            switched = NO_SWITCH if in_launch else self._pass_if_due()
            refined += switched.refined
            coarsened += switched.coarsened
            if self.time_stepping.dt_for(self.finest_active_level) != limit:   # the first, or a level changed
                limit = self.time_stepping.dt_for(self.finest_active_level)
                left, dt = equal_steps(end_time - self.time, limit)
            full, switched = self.advance(dt, left if in_launch else min(left, self._steps_to_next_pass()),
                                          passes=in_launch)
            refined += switched.refined
            coarsened += switched.coarsened
            clock = self.time
            for _ in range(full):   # the clock adds up as step by step
                clock += dt
            left -= full
            self.time = end_time if left == 0 else clock
            self.step_count += full
            taken += full
        return taken, SwitchResult(refined, coarsened)

    def _pass_due(self, step_count):
        """A switching pass is due before step ``step_count`` and has not run yet."""
        return (self.switching is not None and step_count % self.switch_interval == 0
                and step_count != self._last_pass_step)

    def _pass_if_due(self):
        if not self._pass_due(self.step_count):
            return NO_SWITCH
        began = time.perf_counter()   # the pass reads counts back, so it has finished here
        switched = self.switch_levels(full=self.switching.full_pass(self.step_count // self.switch_interval))
        self._last_pass_step = self.step_count
        self.switch_seconds += time.perf_counter() - began
        return switched

    def _steps_to_next_pass(self, step_count=None):
        """Steps from ``step_count`` (the current one unless given) to the next pass not yet run."""
        step_count = self.step_count if step_count is None else step_count
        if self.switching is None:
            return math.inf
        if self._pass_due(step_count):
            return 0
        return self.switch_interval - step_count % self.switch_interval

    def _passes_in_launch(self):
        """Whether the switching passes run inside the serial steps' launch (advance_serial_switching):
        a separate launch costs ~60 us, more than the marks of a few hundred tets."""
        return self.switching is not None and self._serial()

    def advance(self, dt, count=1, passes=False):
        """``count`` steps of symplectic Euler with one dt (s): one serial launch for all on the
        CPU when the active set is small, else one launch a step (advance_parallel). No
        switching pass unless ``passes`` (the serial path only): then the passes due among the
        steps run in the same launch, and it stops at the first that marks a switch, which is
        applied here. Returns (steps taken, SwitchResult of that pass)."""
        self.last_dt = dt   # what a frame's stats report
        paths = self.contact.moving or self.prescribed.count   # uploaded PATH_CAPACITY steps a launch
        done = 0
        while done < count:
            batch = min(count - done, PATH_CAPACITY) if paths else count - done
            if paths:
                self.contact.place(self.time + done * dt, dt, batch)
                self.prescribed.place(self.time + done * dt, dt, batch)
            taken, switched = self._launch(dt, batch, passes, self.step_count + done)
            done += taken
            self.contact.impulse_time += dt * taken
            if switched.switched:
                return done, switched
        return done, NO_SWITCH

    def _launch(self, dt, count, passes, step_count):
        """``count`` steps from step ``step_count`` on; returns (steps taken, SwitchResult)."""
        if not self._serial():
            for step in range(count):
                self.advance_parallel(dt, step)
            return count, NO_SWITCH
        if not passes:
            self.advance_serial(dt, count)
            return count, NO_SWITCH
        taken, refined, coarsened, ran = self.advance_serial_switching(
            dt, count, self._steps_to_next_pass(step_count), self.switch_interval, *self.pass_schedule(step_count),
            *self.switcher.mark_arguments(self.switching))
        self.passes_in_launch += ran
        switched = SwitchResult(int(refined), int(coarsened))
        if switched.switched:
            began = time.perf_counter()
            self._last_pass_step = step_count + taken
            self._take_counts(self.switcher.apply())
            self.switch_seconds += time.perf_counter() - began
        return int(taken), switched

    def _serial(self):
        return 0 < self.active_count <= self.serial_max_active

    def pass_schedule(self, step_count):
        """advance_serial_switching's (phase, full_every) for a launch from step ``step_count``: the
        pass before its step s is the ((phase + s) // switch_interval)-th of the run, up to a
        multiple of full_every (SwitchingOptions.full_pass), as a host pass at that step would be."""
        every = self.switching.full_every
        return step_count % (self.switch_interval * every), every

    @ti.kernel
    def advance_parallel(self, dt: float, step: ti.i32):
        """One step in one kernel launch (each launch costs ~60 us here, and each of its
        loops a thread-pool hand-off). Hanging vertices are put back on their masters last,
        so positions read between steps are crack-free. step: its index in the colliders' path."""
        self._step(dt, step)

    @ti.kernel
    def advance_serial(self, dt: float, count: ti.i32):
        """``count`` steps of ``advance_parallel`` in one launch, on one thread: the same
        arithmetic in the same order (tests/test_bitwise.py), without the per-launch cost."""
        ti.loop_config(serialize=True)
        for step in range(count):
            self._step(dt, step)

    @ti.kernel
    def advance_serial_switching(self, dt: float, count: ti.i32, first_pass: ti.i32, interval: ti.i32,
                                 phase: ti.i32, full_every: ti.i32, with_recovery: ti.template(), max_level: ti.i32, recovery_tol: float,
                                 recovery_floor: float, hysteresis: float,
                                 coarsen_tol: float) -> ti.types.vector(4, ti.i32):
        """``advance_serial`` with the switching passes due among its steps in the same launch: a
        pass's marks before step s when s >= first_pass and (s - first_pass) % interval == 0,
        the same arithmetic as LevelSwitcher.mark, full or not as pass_schedule says. It stops before the step of the first pass
        that marks a switch, for the host to apply. Returns (steps taken, refined, coarsened
        by that pass, passes run)."""
        taken, refined, coarsened, ran = count, 0, 0, 0
        ti.loop_config(serialize=True)
        for step in range(count):
            if step >= first_pass and (step - first_pass) % interval == 0:
                if ((phase + step) // interval) % full_every == 0:
                    self.switcher.marks(True, with_recovery, max_level, recovery_tol, recovery_floor, hysteresis,
                                        coarsen_tol)
                else:
                    self.switcher.marks(False, with_recovery, max_level, recovery_tol, recovery_floor, hysteresis,
                                        coarsen_tol)
                ran += 1
                refined = self.switcher.tally[Tally.REFINED]
                coarsened = self.switcher.tally[Tally.COARSENED]
                if refined + coarsened > 0:
                    taken = step
                    break
            self._step(dt, step)
        return ti.Vector([taken, refined, coarsened, ran])

    @ti.func
    def _step(self, dt, step):
        self.forces.compute()                        # strain, stress, nodal forces of active tets
        self.active.gather_to_masters(self.forces.f)  # forces on hanging vertices go to their masters
        if ti.static(self.contact.has_offsets):
            self.contact.update_offsets(step)        # an embedded surface keeps its nodes off colliders
        self._integrate(dt, step)                    # free vertices, then contact
        if ti.static(self.prescribed.count > 0):
            self.prescribed.apply(step)              # moved vertices where their paths are
        self.active.resolve_hanging()                # hanging vertices follow their masters

    @ti.func
    def _integrate(self, dt, step):
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            mass = self.active.vertex_mass[i]
            f = self.forces.f[i]
            if ti.static(self.loads):
                f += self.external_force[i]
            v = self.state.v[i] + dt * (f / mass + self.gravity[None])
            v /= 1.0 + dt * self.damping[None]
            x = self.state.x[i] + dt * v
            x, v = self.contact.apply(i, mass, x, v, self.state.x[i], dt, step)
            self.state.v[i] = v
            self.state.x[i] = x

    # ------------------------------------------------------------ statics
    def solve_static(self, tol, max_steps, stall_steps=STALL_STEPS, check_every=16):
        """Relax to the equilibrium with the colliders where they are at self.time, standing
        still: dynamic relaxation, the time steps of the dynamics with kinetic damping (every
        velocity zeroed when the kinetic energy passes a peak), switching passes as due.
        Converged when |residual force| <= tol x |forces acting| (2-norms over the free
        vertices; residual: elastic + gravity + contact force; acting: elastic and gravity).
        It gives up after max_steps, or stall_steps without a tenth off the residual (in f32
        rounding puts a floor of about 1e-2 under it for small strains: use f64 for tight tols).
        The contact impulses of the last check_every steps remain to be read as forces.
        Prescribed displacements stand still at their values at self.time too.
        Returns StaticResult(steps, residual ratio, converged)."""
        self.contact.place(self.time)
        self.prescribed.place(self.time)
        self.previous_kinetic[None] = math.inf
        steps, ratio, refined, coarsened = 0, math.inf, 0, 0
        best, best_at = math.inf, 0
        while steps < max_steps and steps - best_at < stall_steps:
            self.contact.forces()   # the forces of the last check_every steps are what is left
            for _ in range(check_every):
                switched = self._pass_if_due()
                refined += switched.refined
                coarsened += switched.coarsened
                dt = self.time_stepping.dt_for(self.finest_active_level)   # after the pass: a refinement shortens it
                self.relax_step(dt)
                self.contact.impulse_time += dt
                self.step_count += 1
            steps += check_every
            residual, acting, _ = self.relax_sums.to_numpy()
            ratio = math.sqrt(residual / acting) if acting > 0 else 0.0
            if ratio <= tol:
                break
            if ratio < 0.9 * best:
                best, best_at = ratio, steps
        return StaticResult(steps, ratio, ratio <= tol, refined, coarsened)

    @ti.kernel
    def relax_step(self, dt: float):
        """One step of the dynamics, its residual force and kinetic energy summed in
        relax_sums, then kinetic damping: past a peak of kinetic energy, all velocities zero."""
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            self.velocity_before[i] = self.state.v[i]
        self._step(dt, 0)
        self.relax_sums.fill(0.0)
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            mass = self.active.vertex_mass[i]
            v = self.state.v[i]
            residual = mass * (v - self.velocity_before[i]) / dt
            weight = mass * self.gravity[None]
            self.relax_sums[0] += residual.dot(residual)
            self.relax_sums[1] += self.forces.f[i].dot(self.forces.f[i]) + weight.dot(weight)
            self.relax_sums[2] += 0.5 * mass * v.dot(v)
        past_peak = self.relax_sums[2] < self.previous_kinetic[None]
        self.previous_kinetic[None] = 0.0 if past_peak else self.relax_sums[2]
        for k in range(self.active.counts[Count.FREE]):
            if past_peak:
                self.state.v[self.active.free_list[k]] = ti.Vector([0.0, 0.0, 0.0])
        self.active.resolve_hanging()

    def switch_levels(self, options=None, full=True):
        """One pass of paper 5 (with the run's options unless given); full: the recovery indicator
        and coarsening too (SwitchingOptions.full_pass). Returns a SwitchResult."""
        result, counts = self.switcher.switch_levels(options or self.switching, serial=self._serial(), full=full)
        if result.switched:   # only then does the host learn anything new
            self._take_counts(counts)
        return result

    # ------------------------------------------------------------ setting the state
    def reset(self, level):
        """Rest shape, initial velocity, every tet of ``level`` active, clocks at zero."""
        self.state.reset(level)
        self.switcher.reset()
        self.contact.reset()
        self.prescribed.reset()
        self._rebuilt()
        self.time = 0.0
        self.step_count = 0
        self._last_pass_step = -1
        self.switch_seconds = 0.0
        self.passes_in_launch = 0
        self.last_dt = 0.0   # no step yet

    def set_active(self, active):
        """Activate an arbitrary cut of the tree, (T,) bool (tests and tools)."""
        self.state.tet_active.from_numpy(np.asarray(active, dtype=np.int32))
        self._rebuilt()

    def _rebuilt(self):
        self._take_counts(self.active.rebuild())

    def _take_counts(self, counts):
        """What the host keeps of the active set's counts (Count slots), as a rebuild returns them."""
        self.contact.forget_offsets()   # the active tets changed
        self.finest_active_level = int(counts[Count.FINEST_LEVEL])
        self.active_count = int(counts[Count.ACTIVE])

    def set_positions(self, x):
        """Positions (N, 3) m, cast to the fields' float type; hanging vertices follow their masters."""
        self.state.x.from_numpy(self.model.as_real(x))
        self.active.resolve_hanging_kernel()

    def set_velocities(self, v):
        """Velocities (N, 3) m/s; hanging vertices follow their masters."""
        self.state.v.from_numpy(self.model.as_real(v))
        self.active.resolve_hanging_kernel()

    def compute_forces(self):
        """The force pass alone: fills forces.f and state.tet_strain (tests and tools)."""
        self.forces.compute_kernel()
        return self.forces.f.to_numpy()

    def constrained_forces(self):
        """The force pass with the hanging vertices' forces passed to their masters: minus
        the gradient of the energy in the degrees of freedom (tests and tools)."""
        self.forces.compute_kernel()
        self.active.gather_to_masters_kernel(self.forces.f)
        return self.forces.f.to_numpy()

    @property
    def rebuild_count(self):
        return self.active.rebuild_count

    # ------------------------------------------------------------ reading the state
    def snapshot(self):
        """One read of everything a frame needs from the device."""
        return Snapshot(self.state.x.to_numpy(), self.state.v.to_numpy(),
                        self.state.tet_active.to_numpy().astype(bool),
                        self.active.vertex_used.to_numpy().astype(bool),
                        self.active.vertex_hanging.to_numpy().astype(bool))

    def elastic_energy(self):
        """StVK strain energy of the active set, J (no inversion treatment)."""
        return self.forces.elastic_energy()

    def kinetic_energy(self):
        m = self.active.vertex_mass.to_numpy()
        v = self.state.v.to_numpy()
        return float(0.5 * np.sum(m * np.sum(v * v, axis=1)))

    def stats(self):
        counts = self.active.counts.to_numpy()
        return dict(active=int(counts[Count.ACTIVE]), free=int(counts[Count.FREE]),
                    finest_active_level=int(counts[Count.FINEST_LEVEL]),
                    active_per_level=self.active.level_active_count.to_numpy().tolist(),
                    hanging=int(self.active.hanging_count.to_numpy().sum()))
