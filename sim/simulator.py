"""The run time of one body: the model, the state and the kernels that step it (DESIGN.md 6).

The parts, each in its own module:
  sim.model       Model: what never changes (tree, rest shapes, constants, masses)
  sim.state       State: positions, velocities, the active cut, strains
  sim.elements    the element order (node lists, mass fractions, strain and forces)
  sim.active_set  ActiveSet: lists, CSR, hanging vertices, lumped masses
  sim.forces      ElementForces: the force pass
  sim.switching   LevelSwitcher: paper 5's refine and coarsen marks
  sim.contact     GroundPlane: contact and boundary conditions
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
from sim.contact import GroundPlane
from sim.elements import LinearTet, QuadraticTet
from sim.forces import ElementForces
from sim.model import Model
from sim.state import State
from sim.switching import NO_SWITCH, LevelSwitcher, SwitchResult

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


@ti.data_oriented
class Simulator:
    """One body stepped by kernels over all levels of its tree.

    tree: hierarchy.tree.Hierarchy; constants: sim.model.Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool; gravity (3,) m/s^2; damping: mass-proportional, 1/s; ground_height: m
    or None; ground_friction in [0, 1]; initial_velocity (3,) m/s; switching:
    sim.switching.SwitchingOptions, or None for a run that never switches; switch_interval:
    steps between switching passes; time_stepping: TimeStepping (needed by ``step`` only).
    """

    def __init__(self, tree, constants, tet_density, fixed, gravity=(0.0, -9.81, 0.0), damping=0.0,
                 ground_height=None, ground_friction=0.5, initial_velocity=(0.0, 0.0, 0.0),
                 switching=None, switch_interval=1, time_stepping=None):
        self.tree = tree
        self.model = Model(tree, constants, tet_density, fixed)
        self.state = State(self.model, initial_velocity)
        # The element order follows the tree: a quadratic tree has the edge nodes.
        self.element = (QuadraticTet if tree.quadratic else LinearTet)(self.model, self.state)
        self.active = ActiveSet(self.model, self.state, self.element)
        self.forces = ElementForces(self.model, self.active, self.element)
        self.switcher = LevelSwitcher(self.model, self.state, self.active, self.element)
        self.ground = GroundPlane(ground_height, ground_friction)
        self.damping = float(damping)
        self.gravity = ti.Vector.field(3, float, ())             # m/s^2, a field so tests can change it
        self.gravity[None] = list(gravity)
        self.switching = switching
        self.switch_interval = int(switch_interval)
        self.time_stepping = time_stepping
        self.time = 0.0
        self.step_count = 0
        self.finest_active_level = 0
        self.switch_seconds = 0.0   # wall time spent in switching passes (bench/: the switching share)
        self.active_count = 0
        # the serial path only on the CPU: on a GPU it would run on one thread
        self.serial_max_active = serial_max_active() if ti.lang.impl.current_cfg().arch == ti.cpu else 0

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
        """Steps until ``end_time`` (s), the last one shortened to land on it, with a switching
        pass before every switch_interval-th step, as ``step`` would. Returns (steps taken,
        SwitchResult summed over the passes).

        The steps with one dt between two passes go to the device together: on the CPU a
        small active set takes them in one serial launch (advance_serial), since a launch
        costs more than a step of a few hundred elements; otherwise one launch a step."""
        taken, refined, coarsened = 0, 0, 0
        while self.time < end_time - 1e-12:
            switched = self._pass_if_due()
            refined += switched.refined
            coarsened += switched.coarsened
            dt = self.time_stepping.dt_for(self.finest_active_level)   # after the pass: a refinement shortens it
            # Full steps up to the next pass or the end (the clock adds up as step by step).
            full, clock, room = 0, self.time, self._steps_to_next_pass()
            while full < room and end_time - clock >= dt:
                clock += dt
                full += 1
            if full == 0:   # what is left is shorter than a step
                full, dt = 1, end_time - self.time
                clock = self.time + dt
            self.advance(dt, full)
            self.time = clock
            self.step_count += full
            taken += full
        return taken, SwitchResult(refined, coarsened)

    def _pass_if_due(self):
        if self.switching is None or self.step_count % self.switch_interval != 0:
            return NO_SWITCH
        began = time.perf_counter()   # the pass reads counts back, so it has finished here
        switched = self.switch_levels()
        self.switch_seconds += time.perf_counter() - began
        return switched

    def _steps_to_next_pass(self):
        if self.switching is None:
            return math.inf
        return self.switch_interval - self.step_count % self.switch_interval

    def advance(self, dt, count=1):
        """``count`` steps of symplectic Euler of the active set with one dt (s), no switching
        pass: one serial launch for all of them on the CPU when the active set is small,
        else one parallel launch a step (advance_parallel)."""
        if self._serial():
            self.advance_serial(dt, count)
        else:
            for _ in range(count):
                self.advance_parallel(dt)

    def _serial(self):
        return 0 < self.active_count <= self.serial_max_active

    @ti.kernel
    def advance_parallel(self, dt: float):
        """One step in one kernel launch (each launch costs ~60 us here, and each of its
        loops a thread-pool hand-off). Hanging vertices are put back on their masters last,
        so positions read between steps are crack-free."""
        self._step(dt)

    @ti.kernel
    def advance_serial(self, dt: float, count: ti.i32):
        """``count`` steps of ``advance_parallel`` in one launch, on one thread: the same
        arithmetic in the same order (tests/test_bitwise.py), without the per-launch cost."""
        ti.loop_config(serialize=True)
        for _ in range(count):
            self._step(dt)

    @ti.func
    def _step(self, dt):
        self.forces.compute()                        # strain, stress, nodal forces of active tets
        self.active.gather_to_masters(self.forces.f)  # forces on hanging vertices go to their masters
        self._integrate(dt)                          # free vertices, then contact
        self.active.resolve_hanging()                # hanging vertices follow their masters

    @ti.func
    def _integrate(self, dt):
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            v = self.state.v[i] + dt * (self.forces.f[i] / self.active.vertex_mass[i] + self.gravity[None])
            v /= 1.0 + dt * self.damping
            x = self.state.x[i] + dt * v
            x, v = self.ground.project(x, v)
            self.state.v[i] = v
            self.state.x[i] = x

    def switch_levels(self, options=None):
        """One pass of paper 5 (with the run's options unless given); returns a SwitchResult."""
        result = self.switcher.switch_levels(options or self.switching, serial=self._serial())
        if result.switched:   # only then does the host learn anything new
            self._read_counts()
        return result

    # ------------------------------------------------------------ setting the state
    def reset(self, level):
        """Rest shape, initial velocity, every tet of ``level`` active, clocks at zero."""
        self.state.reset(level)
        self.switcher.reset()
        self._rebuilt()
        self.time = 0.0
        self.step_count = 0
        self.switch_seconds = 0.0

    def set_active(self, active):
        """Activate an arbitrary cut of the tree, (T,) bool (tests and tools)."""
        self.state.tet_active.from_numpy(np.asarray(active, dtype=np.int32))
        self._rebuilt()

    def _rebuilt(self):
        self.active.rebuild()
        self._read_counts()

    def _read_counts(self):
        counts = self.active.counts.to_numpy()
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
