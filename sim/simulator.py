"""The run time of one body: its arrays and the kernels that step it (docs/method.md).

The parts, each in its own module:
  sim.model       Model: what never changes (tree, rest shapes, constants, masses)
  sim.state       State: positions, velocities, the active cut, strains
  sim.elements    the element order (node lists, mass fractions, strain and forces)
  sim.active_set  ActiveSet: lists, CSR, hanging vertices, lumped masses
  sim.forces      the force pass
  sim.switching   LevelSwitcher: paper 5's refine and coarsen marks
  sim.contact     Contact: colliders (the ground among them) and held components
  sim.step        one step, and the kernel that takes steps
Every kernel is compiled once for every body (sim.launch binds a body's arrays to it).
``advance_to`` takes the steps between switching passes, several a launch on the CPU when
the active set is small.
"""
import math
import os
import time
from dataclasses import dataclass

import numpy as np

from sim import active_set, forces, step, switching
from sim.active_set import ActiveSet
from sim.arrays import as_real, fill, zeros
from sim.backend import current_arch_name
from sim.contact import PATH_CAPACITY, Contact
from sim.elements import LinearTet, QuadraticTet
from sim.kernel_stamp import announce_compiling
from sim.launch import Launch
from sim.model import Model
from sim.prescribed import Prescribed
from sim.pressure import Pressure
from sim.schedule import full_pass, kick_evaluations, pass_due
from sim.slots import Count, Parameter, Sum
from sim.state import State
from sim.switching import NO_SWITCH, LevelSwitcher, Switch, SwitchResult

# Element evaluations per finest step (averaged over a cycle) up to which a CPU run takes its
# steps serially, several per launch: below it a launch and the thread pool's hand-offs cost
# more than the second thread gains (bench/run.py: step_overhead). With one level, or global
# stepping, that is the active tets; multi-rate, the coarser levels kick every 2nd, 4th, ...
# step. $ADAPTIVE_FEM_SERIAL_MAX overrides it; 0: one parallel launch a step always.
SERIAL_MAX_ACTIVE = 600
SERIAL_ENV = "ADAPTIVE_FEM_SERIAL_MAX"
NEVER = 2 ** 30   # a first_pass no launch reaches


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
    """How long steps are. level_dt_limit (L,) s: each level's stable step; dt: a fixed step
    of the finest active level, s, or None for dt_safety x the limits; mode: "multirate", each
    active level l at its own step 2^(f - l) h (sim.schedule), or "global", every level at the
    finest active level's step h."""
    level_dt_limit: np.ndarray
    dt: float | None = None
    dt_safety: float = 0.4
    mode: str = "multirate"

    def dt_for(self, level):
        """The step of a body whose finest active level is ``level`` under global stepping, s."""
        return self.dt if self.dt is not None else self.dt_safety * self.level_dt_limit[level]

    def cycle_levels(self, coarsest, finest):
        """log2 of the finest steps in a cycle: f - c multi-rate, 0 global."""
        return finest - coarsest if self.mode == "multirate" else 0

    def finest_step(self, active_levels):
        """The finest active level's step h, s, for the levels with active tets (ascending):
        each level l's step 2^(f - l) h within its limit (dt_safety x, or a fixed dt's h)."""
        finest = active_levels[-1]
        if self.mode != "multirate":
            return self.dt_for(finest)
        bound = min(float(self.level_dt_limit[level]) * 2.0 ** (level - finest) for level in active_levels)
        return min(self.dt, bound) if self.dt is not None else self.dt_safety * bound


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


class Simulator:
    """One body stepped by kernels over all levels of its tree.

    tree: hierarchy.tree.Hierarchy; constants: sim.model.Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool; gravity (3,) m/s^2; damping: mass-proportional, 1/s; colliders: a sequence
    of sim.colliders' colliders (the ground is a PlaneCollider); held: (N, 3) bool displacement
    components held at rest, or None; external_force (N, 3) N, a force per vertex the host sets
    (point loads, the window's poke: set_external_force); pressures: the SurfacePressures, whose
    values the host sets (Simulator.pressure.set); prescribed: sim.prescribed.prescribed_groups()
    (vertex indices, displacement) of fixed vertices moved along paths; initial_velocity (3,)
    m/s; switching: sim.switching.SwitchingOptions, or None for a run that never switches;
    switch_interval: finest steps between switching passes, which run at cycle boundaries
    (sim.schedule); time_stepping: TimeStepping, or None for a body stepped only by ``advance``
    with steps its caller chooses, every level at that step (tests and tools).

    Steps are counted in steps of the finest active level (step_count, advance's count); a
    cycle is 2^(f - c) of them multi-rate, one under global stepping or with one level active.
    """

    def __init__(self, tree, constants, tet_density, fixed, gravity=(0.0, -9.81, 0.0), damping=0.0,
                 colliders=(), held=None, initial_velocity=(0.0, 0.0, 0.0), switching=None, switch_interval=1,
                 time_stepping=None, pressures=(), prescribed=()):
        self.tree = tree
        self.element = QuadraticTet if tree.quadratic else LinearTet   # the element order follows the tree
        self.model = Model(tree, constants, tet_density, fixed)
        self.state = State(self.model, self.element, initial_velocity)
        self.active = ActiveSet(self.model, self.element)
        self.pressure = Pressure(tree, pressures)
        self.contact = Contact(self.model, colliders, held, tree.surface)
        self.prescribed = Prescribed(self.model, self.state, prescribed)
        self.switcher = LevelSwitcher(self.model, self.element)
        N = tree.vertex_count
        self.scratch = dict(node_force=zeros((tree.tet_count, self.element.node_count), element=(3,)),
                            f=zeros(N, element=(3,)), external_force=zeros(N, element=(3,)),
                            velocity_before=zeros(N, element=(3,)),
                            parameters=zeros(len(Parameter)), reductions=zeros(len(Sum)))
        self.gravity, self.damping = np.asarray(gravity, dtype=np.float64), float(damping)
        self._switching = switching
        self.switch_interval = int(switch_interval)
        self.time_stepping = time_stepping
        self.time = 0.0
        self.step_count = 0   # finest steps
        self.substep = 0      # finest steps since the current cycle began
        self.finest_active_level = 0
        self.coarsest_active_level = 0
        self.level_counts = np.zeros(tree.level_count, dtype=np.int64)   # active tets per level
        self._kick_evaluations = [0]   # element evaluations at each finest step of a cycle (sim.schedule)
        self.active_count = 0
        self.last_dt = 0.0
        self.element_evaluations = 0   # element force evaluations of all steps taken
        self.switch_seconds = 0.0   # wall time spent in switching passes (bench/: the switching share)
        self.passes_in_launch = 0   # passes whose marks ran inside a serial launch: not in switch_seconds
        self.pass_count = 0   # scheduled passes run (sim.schedule.full_pass reads it)
        self.pass_wait = 0    # finest steps before the next scheduled pass may run
        cpu = current_arch_name() in ("x64", "arm64")
        # the serial path only on the CPU: on a GPU it would run on one thread
        self.serial_max_active = serial_max_active() if cpu else 0
        self.serial_rebuild = cpu   # a rebuild's loops handed to the CPU's thread pool cost more than their work
        announce_compiling(self.element.name)
        self.bind()
        self._upload_parameters()

    # ------------------------------------------------------------ arrays and kernels
    def arrays(self):
        """{name: ndarray} of every array of the body: what its kernels' parameters are named after."""
        named = {}
        for part in (self.model.arrays(), self.state.arrays(), self.active.arrays(), self.pressure.arrays(),
                     self.contact.arrays(), self.prescribed.arrays(), self.switcher.arrays(), self.scratch):
            clash = named.keys() & part.keys()
            assert not clash, f"arrays named twice: {clash}"
            named.update(part)
        return named

    def bind(self):
        """The body's kernels, bound to its arrays (again after an array was replaced)."""
        arrays = dict(self.arrays(), element=self.element)
        self.kernels = dict(
            advance_serial=Launch(step.advance, dict(arrays, serial=True)),
            advance_parallel=Launch(step.advance, dict(arrays, serial=False)),
            mark=Launch(switching.mark, arrays),
            apply=Launch(switching.apply, dict(arrays, serial=self.serial_rebuild)),
            rebuild=Launch(active_set.rebuild, dict(arrays, serial=self.serial_rebuild)),
            compute_forces=Launch(forces.compute_forces, arrays),
            elastic_energy=Launch(forces.elastic_energy, arrays),
            resolve_hanging=Launch(active_set.resolve_hanging_kernel, arrays),
            gather_to_masters=Launch(active_set.gather_to_masters_kernel, arrays))

    def _upload_parameters(self):
        """The scene values and switching options the kernels read (sim.slots)."""
        values = np.zeros(len(Parameter))
        values[[Parameter.GRAVITY_X, Parameter.GRAVITY_Y, Parameter.GRAVITY_Z]] = self.gravity
        values[Parameter.DAMPING] = self.damping
        if self._switching is not None:
            for slot, value in self._switching.parameters().items():
                values[slot] = value
        self.scratch["parameters"].from_numpy(as_real(values))
        counts = self.active.counts.to_numpy()
        fixed = dict(self.contact.counts())
        fixed.update({Count.PRESCRIBED: self.prescribed.prescribed_count, Count.PRESSURES: self.pressure.pressure_count,
                      Count.MAX_LEVEL: self._switching.max_level if self._switching is not None else 0})
        for slot, value in fixed.items():
            counts[slot] = value
        self.active.counts.from_numpy(counts)

    @property
    def switching(self):
        """The run's SwitchingOptions, or None (it never switches)."""
        return self._switching

    @switching.setter
    def switching(self, options):
        self._switching = options
        self._upload_parameters()

    def set_gravity(self, gravity):
        """Gravity (3,) m/s^2 from now on (tests)."""
        self.gravity = np.asarray(gravity, dtype=np.float64)
        self._upload_parameters()

    def set_external_force(self, force):
        """The external force on each vertex (N, 3) N, held until set again."""
        self.scratch["external_force"].from_numpy(as_real(force))

    @property
    def external_force(self):
        return self.scratch["external_force"]

    def set_constants(self, constants):
        """Other constants tables for this body's tets (sim.model.Constants of the same tree; tests)."""
        self.model.upload_constants(constants)
        self.model.tet_constants.from_numpy(constants.tet_constants)
        self.bind()

    # ------------------------------------------------------------ stepping
    @property
    def cycle_levels(self):
        """log2 of the finest steps in a cycle for the active set now (TimeStepping.cycle_levels;
        0 without one: every level at the step ``advance`` is given)."""
        if self.time_stepping is None:
            return 0
        return self.time_stepping.cycle_levels(self.coarsest_active_level, self.finest_active_level)

    @property
    def cycle_steps(self):
        return 2 ** self.cycle_levels

    def finest_step_limit(self):
        """The longest step of the finest active level the active set allows now, s."""
        return self.time_stepping.finest_step(np.nonzero(self.level_counts)[0])

    def level_steps(self, h):
        """{level: its step, s} of the active levels when the finest steps h."""
        finest, multirate = self.finest_active_level, self.cycle_levels > 0
        return {int(level): h * 2.0 ** (finest - level) if multirate else h for level in np.nonzero(self.level_counts)[0]}

    def step(self, dt_limit=math.inf):
        """One cycle (one step with one level active, or global stepping) no longer than
        dt_limit (s), its switching pass before it if due; returns the pass's SwitchResult."""
        switched = self._pass_if_due()
        cycle = self.cycle_steps
        h = min(self.finest_step_limit(), dt_limit / cycle)
        done, _ = self.advance(h, cycle)
        self.time += h * cycle
        self.step_count += done
        return switched

    def advance_to(self, end_time):
        """Whole cycles until ``end_time`` (s), of equal length, as few as the stable steps allow
        (not full cycles and a short last one: sim.timestep.equal_steps), with the switching
        passes at cycle boundaries (sim.schedule). Returns (finest steps taken, SwitchResult
        summed over the passes). The steps between two passes go to the device together: on
        the CPU a small active set takes them in one serial launch, passes included; else one
        launch a step. Steps of the same length from one call to the next are what keeps the
        energy bounded; a switch that changes the levels splits the time left anew."""
        from sim.timestep import equal_steps

        taken, refined, coarsened = 0, 0, 0
        limit, left = None, 0   # (finest step limit, cycle) the rest is split for, and its finest steps left
        while end_time - self.time > 1e-12 * end_time:   # relative: frames of any length take steps
            in_launch = self._passes_in_launch()   # decided before the pass: it may change the path
            switched = NO_SWITCH if in_launch else self._pass_if_due()
            refined += switched.refined
            coarsened += switched.coarsened
            if (self.finest_step_limit(), self.cycle_steps) != limit:   # the first, or the levels changed
                limit = (self.finest_step_limit(), self.cycle_steps)
                cycles, length = equal_steps(end_time - self.time, limit[0] * limit[1])
                left, dt = cycles * limit[1], length / limit[1]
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

    def _pass_due(self):
        return self.switching is not None and pass_due(self.substep, self.pass_wait)

    def _pass_if_due(self):
        if not self._pass_due():
            return NO_SWITCH
        began = time.perf_counter()   # the pass reads counts back, so it has finished here
        switched = self.switch_levels(full=full_pass(self.pass_count, self.switching.full_every))
        self.pass_count += 1
        self.pass_wait = self.switch_interval
        self.switch_seconds += time.perf_counter() - began
        return switched

    def _steps_to_next_pass(self):
        """Finest steps to the next scheduled pass not yet run (0: due now)."""
        if self.switching is None:
            return math.inf
        cycle = self.cycle_steps
        to_boundary = (cycle - self.substep) % cycle
        if self.pass_wait <= to_boundary:
            return to_boundary
        return to_boundary + cycle * math.ceil((self.pass_wait - to_boundary) / cycle)

    def _passes_in_launch(self):
        """Whether the switching passes run inside the serial steps' launch: a separate launch
        costs more than the marks of a few hundred tets."""
        return self.switching is not None and self._serial()

    def advance(self, dt, count=1, passes=False):
        """``count`` finest steps of dt (s) from the current step of the cycle: one serial launch
        for all on the CPU when the active set is small, else one launch a step. No switching
        pass unless ``passes`` (the serial path only): then the passes due among the steps run
        in the same launch, and it stops at the first that marks a switch, which is applied
        here. Returns (steps taken, SwitchResult of that pass)."""
        self.last_dt = dt   # what a frame's stats report
        paths = self.contact.path_moving or self.prescribed.count   # uploaded PATH_CAPACITY steps a launch
        cycle = self.cycle_steps
        capacity = PATH_CAPACITY - PATH_CAPACITY % cycle if cycle <= PATH_CAPACITY else PATH_CAPACITY   # whole cycles
        done = 0
        while done < count:
            batch = min(count - done, capacity) if paths else count - done
            if paths:
                self.contact.place(self.time + done * dt, dt, batch)
                self.prescribed.place(self.time + done * dt, dt, batch)
            taken, switched = self._launch(dt, batch, passes)
            done += taken
            self.contact.impulse_time += dt * taken
            if switched.switched:
                return done, switched
        return done, NO_SWITCH

    def _launch(self, dt, count, passes):
        """``count`` finest steps from the current one; returns (steps taken, SwitchResult)."""
        # multi-rate mode takes the kernels' multi-rate path even with one level (its kicks then
        # scale by 2^0): tests/test_multirate.py checks it gives global stepping's bits
        multirate = int(self.time_stepping is not None and self.time_stepping.mode == "multirate")
        if not self._serial():
            for row in range(count):
                self.kernels["advance_parallel"](dt, 1, row, self.substep, multirate, 0, NEVER, 1, 0, 1)
                self._stepped(1)
            self.pass_wait -= count
            return count, NO_SWITCH
        if not passes:
            self.kernels["advance_serial"](dt, count, 0, self.substep, multirate, 0, NEVER, 1, 0, 1)
            self._stepped(count)
            self.pass_wait -= count
            return count, NO_SWITCH
        taken, refined, coarsened, ran, wait = self.kernels["advance_serial"](
            dt, count, 0, self.substep, multirate, 0, self.pass_wait, self.switch_interval, self.pass_count,
            self.switching.full_every)
        taken, ran = int(taken), int(ran)
        self._stepped(taken)
        self.passes_in_launch += ran
        self.pass_count += ran
        self.pass_wait = int(wait)
        switched = SwitchResult(int(refined), int(coarsened))
        if switched.switched:
            began = time.perf_counter()
            self._take_counts(self.apply_switches())
            self.switch_seconds += time.perf_counter() - began
        return taken, switched

    def _stepped(self, count):
        """Count ``count`` finest steps taken from the current step of the cycle."""
        start, cycle = self.substep, len(self._kick_evaluations)
        whole, rest = divmod(count, cycle)
        ahead = [self._kick_evaluations[(start + s) % cycle] for s in range(rest)]
        self.element_evaluations += whole * sum(self._kick_evaluations) + sum(ahead)
        self.substep = (start + count) % cycle

    def _serial(self):
        per_step = sum(self._kick_evaluations) / len(self._kick_evaluations)
        return self.active_count > 0 and per_step <= self.serial_max_active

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
        Prescribed displacements stand still at their values at self.time too. Every level
        steps at the finest active level's step (global stepping); call it at a cycle boundary.
        Returns StaticResult(steps, residual ratio, converged)."""
        self.contact.place(self.time)
        self.prescribed.place(self.time)
        reductions = self.scratch["reductions"]
        sums = reductions.to_numpy()
        sums[Sum.PREVIOUS_KINETIC] = np.finfo(sums.dtype).max
        reductions.from_numpy(sums)
        steps, ratio, refined, coarsened = 0, math.inf, 0, 0
        best, best_at = math.inf, 0
        while steps < max_steps and steps - best_at < stall_steps:
            self.contact.forces()   # the forces of the last check_every steps are what is left
            for _ in range(check_every):
                switched = self._pass_if_due()
                refined += switched.refined
                coarsened += switched.coarsened
                dt = self.time_stepping.dt_for(self.finest_active_level)   # after the pass: a refinement shortens it
                kernel = self.kernels["advance_serial" if self._serial() else "advance_parallel"]
                kernel(dt, 1, 0, 0, 0, 1, NEVER, 1, 0, 1)   # every level at the finest step
                self.element_evaluations += self.active_count
                self.contact.impulse_time += dt
                self.step_count += 1
                self.pass_wait -= 1
            steps += check_every
            sums = reductions.to_numpy()
            residual, acting = sums[Sum.RESIDUAL], sums[Sum.ACTING]
            if not (math.isfinite(residual) and math.isfinite(acting)):   # diverged: a NaN must not read as 0
                return StaticResult(steps, math.inf, False, refined, coarsened)
            ratio = math.sqrt(residual / acting) if acting > 0 else 0.0
            if ratio <= tol:
                break
            if ratio < 0.9 * best:
                best, best_at = ratio, steps
        return StaticResult(steps, ratio, ratio <= tol, refined, coarsened)

    # ------------------------------------------------------------ switching
    def switch_levels(self, options=None, full=True):
        """One pass of paper 5 (with the run's options unless given); full: the recovery indicator
        and coarsening too (sim.schedule.full_pass). At a cycle boundary only: a switch within a
        cycle would cut a coarse level's step short. Returns a SwitchResult."""
        if self.substep != 0:
            raise RuntimeError(f"a switching pass within a cycle (at its finest step {self.substep})")
        if options is not None and options != self.switching:
            previous = self.switching
            self.switching = options
            try:
                return self.switch_levels(full=full)
            finally:
                self.switching = previous
        refined, coarsened = self.kernels["mark"](int(full))
        result = SwitchResult(int(refined), int(coarsened))
        if result.switched:   # only then does the host learn anything new
            self._take_counts(self.apply_switches())
        return result

    def apply_switches(self):
        """Apply the marks in tet_switch, rebuild the active set and restore momentum, in one
        launch; returns the counts (sim.slots.Count)."""
        self.active.rebuild_count += 1
        return self.kernels["apply"]()

    def warm_up(self):
        """Run every kernel of a pass and both step paths once, so that no later (timed) launch
        includes compiling or loading a kernel (bench/). It takes one parallel step: reset after."""
        if self.switching is not None:
            for full in (1, 0):
                self.kernels["mark"](full)
        fill(self.switcher.tet_switch, Switch.KEEP)
        self._take_counts(self.apply_switches())
        if self.serial_max_active > 0:   # the CPU
            self.kernels["advance_serial"](0.0, 0, 0, 0, 1, 0, NEVER, 1, 0, 1)   # no step: compiled only
        self.kernels["advance_parallel"](0.0, 1, 0, 0, 1, 0, NEVER, 1, 0, 1)   # a step of dt 0 changes no position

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
        self.substep = 0
        self.pass_count = 0
        self.pass_wait = 0
        self.element_evaluations = 0
        self.switch_seconds = 0.0
        self.passes_in_launch = 0
        self.last_dt = 0.0   # no step yet

    def set_active(self, active):
        """Activate an arbitrary cut of the tree, (T,) bool (tests and tools)."""
        self.state.tet_active.from_numpy(np.asarray(active, dtype=np.int32))
        self._rebuilt()

    def _rebuilt(self):
        self.active.rebuild_count += 1
        self._take_counts(self.kernels["rebuild"]())

    def _take_counts(self, counts):
        """What the host keeps of the counts (sim.slots.Count) a rebuild returns."""
        self.contact.forget_offsets()   # the active tets changed
        self.finest_active_level = int(counts[Count.FINEST_LEVEL])
        self.coarsest_active_level = int(counts[Count.COARSEST_LEVEL])
        self.active_count = int(counts[Count.ACTIVE])
        self.level_counts = self.active.level_active_count.to_numpy().astype(np.int64)
        self._kick_evaluations = kick_evaluations(self.level_counts.tolist(), self.coarsest_active_level,
                                                  self.finest_active_level, self.cycle_levels)

    def set_positions(self, x):
        """Positions (N, 3) m, cast to the arrays' float type; hanging vertices follow their masters."""
        self.state.x.from_numpy(as_real(x))
        self.kernels["resolve_hanging"]()

    def set_velocities(self, v):
        """Velocities (N, 3) m/s; hanging vertices follow their masters."""
        self.state.v.from_numpy(as_real(v))
        self.kernels["resolve_hanging"]()

    def compute_forces(self, from_level=0):
        """The force pass alone, of the active tets of levels from_level on: fills f and their
        tet_strain (tests and tools); returns f (N, 3)."""
        self.kernels["compute_forces"](int(self.level_counts[:from_level].sum()))
        return self.scratch["f"].to_numpy()

    def constrained_forces(self, from_level=0):
        """The force pass (of levels from_level on) with the hanging vertices' forces passed to
        their masters: minus the gradient of the energy in the degrees of freedom (tests and
        tools)."""
        self.kernels["compute_forces"](int(self.level_counts[:from_level].sum()))
        self.kernels["gather_to_masters"]()
        return self.scratch["f"].to_numpy()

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

    def tet_strain(self):
        """(T, 6) each tet's mean Voigt Green strain from the last force pass that evaluated it."""
        return self.state.tet_strain.to_numpy()[:, 0]

    def point_strains(self):
        """(T, strain_count - 1, 6) the strains at each tet's quadrature points (none: linear)."""
        return self.state.tet_strain.to_numpy()[:, 1:]

    def elastic_energy(self):
        """StVK strain energy of the active set, J (no inversion treatment)."""
        return float(self.kernels["elastic_energy"]())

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
