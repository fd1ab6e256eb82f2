"""Level switching at run time (paper 5, DESIGN.md 6.3): mark, apply, rebuild."""
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import taichi as ti

from sim.active_set import Count
from sim.model import UNBOUNDED
from sim.scene import Levels

_DEFAULTS = Levels()   # the one home of the defaults


class Switch(IntEnum):
    """Marks in LevelSwitcher.tet_switch."""
    KEEP = 0
    REFINE = 1     # the active tet hands over to its 8 children
    COARSEN = 2    # set on a parent: its 8 active children hand over to it


class Tally(IntEnum):
    """Slots of LevelSwitcher.tally."""
    REFINED = 0
    COARSENED = 1


@dataclass(frozen=True)
class SwitchingOptions:
    """Run-time level switching; meanings and defaults are those of sim.scene.Levels.
    max_level: the finest level switching may reach."""
    max_level: int
    hysteresis: float = _DEFAULTS.hysteresis
    coarsen_tol: float = _DEFAULTS.coarsen_tol
    recovery_tol: float | None = _DEFAULTS.recovery_tol
    recovery_floor: float = _DEFAULTS.recovery_floor
    recovery_every: int = _DEFAULTS.recovery_every

    @staticmethod
    def from_levels(levels, max_level):
        return SwitchingOptions(max_level=max_level, hysteresis=levels.hysteresis, coarsen_tol=levels.coarsen_tol,
                                recovery_tol=levels.recovery_tol, recovery_floor=levels.recovery_floor,
                                recovery_every=levels.recovery_every)

    @property
    def with_recovery(self):
        return self.recovery_tol is not None and self.recovery_tol > 0

    @property
    def full_every(self):
        """Every how many scheduled passes one is full: the recovery indicator and coarsening as
        well as the level selection condition. Without the indicator every pass is full
        (coarsening then needs nothing a light pass skips)."""
        return self.recovery_every if self.with_recovery else 1

    def full_pass(self, index):
        """Whether the ``index``-th scheduled pass of a run (from 0) is a full one."""
        return index % self.full_every == 0


class SwitchResult(NamedTuple):
    """What one switching pass did: tets refined, families coarsened."""
    refined: int
    coarsened: int

    @property
    def switched(self):
        return bool(self.refined or self.coarsened)


NO_SWITCH = SwitchResult(0, 0)


@ti.data_oriented
class LevelSwitcher:
    """One pass of paper 5 over the active set. Scratch: tet_switch (T,) Switch marks;
    node_strain (N, 6) the recovered nodal strain and node_weight (N,) its weight (the incident
    active tets' volume, 0 where none);
    strain_scale, the active set's energy RMS strain (see recover_nodal_strain); tally (Tally slots)."""

    def __init__(self, model, state, active, element):
        self.model, self.state, self.active, self.element = model, state, active, element
        T, N = model.tet_count, model.vertex_count
        self.tet_switch = ti.field(ti.i32, T)
        self.node_strain = ti.Vector.field(6, float, N)
        self.node_weight = ti.field(float, N)
        self.strain_scale = ti.field(float, ())
        self.energy_sums = ti.field(float, 2)   # sum V e.C e and sum V lambda_max(C) over the active tets
        self.tally = ti.field(ti.i32, len(Tally))
        self.node_switched = ti.field(ti.i32, N)               # a node of a switched family this pass
        self.momentum = ti.Vector.field(3, float, 4)           # linear, angular: before, then after
        self.own_node_strain = None   # allocate_own_node_strain

    def allocate_own_node_strain(self):
        """Scratch of the recovery indicator for quadratic elements: own_node_strain (T, 10) each
        active slot's own strain at its 10 nodes, computed once a pass from 4 corner gradients
        and read by the nodal recovery and the tets' estimates (each would else evaluate it
        again, with a gather of the tet's 10 nodes: 20 times a tet a pass). Simulator allocates
        it after all its other fields: the offline cache keys a kernel by the layout of the
        field trees it reads, so a field among the others would make every kernel compile again."""
        if self.model.quadratic:
            self.own_node_strain = ti.Vector.field(6, float, (self.model.tet_count, 10))

    def reset(self):
        self.tet_switch.fill(0)
        self.node_switched.fill(0)
        self.node_strain.fill(0.0)
        self.node_weight.fill(0.0)

    def switch_levels(self, options, serial=False, full=True):
        """Mark refinements and coarsenings, apply them and rebuild the active set.
        serial: the marks on one thread (a small active set: see Simulator.advance); full: with
        the recovery indicator and coarsening (else the level selection condition alone).
        Returns a SwitchResult, read back with the marks' launch, and the active set's counts
        after the apply (None when nothing switched)."""
        refined, coarsened = self._mark(options, serial, full)
        result = SwitchResult(int(refined), int(coarsened))
        return result, (self.apply() if result.switched else None)

    def compile(self, options):
        """Run every kernel of a pass once with nothing switched, so that no later (timed) pass
        includes JIT compilation; the state is left as it was, up to round-off."""
        for serial in (False, True):
            for full in {True, options.full_pass(1)}:   # the light variant only where runs take it
                self._mark(options, serial, full)
        self.tet_switch.fill(Switch.KEEP)
        self.apply()

    def _mark(self, options, serial, full):
        return self.mark(serial, full, *self.mark_arguments(options))

    @staticmethod
    def mark_arguments(options):
        """The marks' kernel arguments from SwitchingOptions: (with_recovery, max_level,
        recovery_tol (0: off), recovery_floor, hysteresis, coarsen_tol)."""
        recovery = options.recovery_tol if options.with_recovery else 0.0
        return (options.with_recovery, options.max_level, recovery, options.recovery_floor, options.hysteresis,
                options.coarsen_tol)

    @ti.kernel
    def mark(self, serial: ti.template(), full: ti.template(), with_recovery: ti.template(), max_level: ti.i32,
             recovery_tol: float, recovery_floor: float, hysteresis: float,
             coarsen_tol: float) -> ti.types.vector(2, ti.i32):
        """The marks of one pass in one launch (each launch costs about as much as the
        marking itself on small bodies): see ``marks``. Returns the tallies (refined, coarsened)."""
        if ti.static(serial):
            ti.loop_config(serialize=True)
            for _ in range(1):   # the loops inside run on this one thread, with no hand-offs
                self.marks(full, with_recovery, max_level, recovery_tol, recovery_floor, hysteresis, coarsen_tol)
        else:
            self.marks(full, with_recovery, max_level, recovery_tol, recovery_floor, hysteresis, coarsen_tol)
        return ti.Vector([self.tally[Tally.REFINED], self.tally[Tally.COARSENED]])

    @ti.func
    def marks(self, full: ti.template(), with_recovery: ti.template(), max_level, recovery_tol, recovery_floor,
              hysteresis, coarsen_tol):
        """A full pass: the recovery indicator's nodal strains when it is on, then refinements,
        then coarsenings (each loop waits for the one before). Otherwise the refinements by the
        level selection condition alone (SwitchingOptions.full_pass). full is static: a
        condition around them would make the loops inner ones, run on one thread."""
        if ti.static(full and with_recovery):
            self._recover_nodal_strain()
        self._mark_refinements(ti.static(full and with_recovery), max_level, recovery_tol, recovery_floor)
        if ti.static(full):
            self._mark_coarsenings(hysteresis, coarsen_tol, recovery_tol, recovery_floor)

    def apply(self):
        """Apply the marks (tet_switch), rebuild the active set and restore momentum, in one
        launch; returns the active set's counts (Count slots)."""
        self.active.rebuild_count += 1
        return self.apply_kernel()

    @ti.kernel
    def apply_kernel(self) -> ti.types.vector(len(Count), ti.i32):
        if ti.static(self.active.serial_rebuild):   # on one thread on the CPU, as ActiveSet.rebuild
            ti.loop_config(serialize=True)
            for _ in range(1):
                self._apply_stages()
        else:
            self._apply_stages()
        return self.active.counts_vector()

    @ti.func
    def _apply_stages(self):
        self._measure_momentum(0)
        self._apply_switches()
        self._clear_coarsen_marks()
        self.active.rebuild_stages()
        self._measure_momentum(1)
        self._restore_momentum()
        for i in range(self.node_switched.shape[0]):
            self.node_switched[i] = 0
        self.active.resolve_hanging()

    # ------------------------------------------------------------ momentum across a switch
    @ti.func
    def _measure_momentum(self, after: ti.template()):
        """Linear and angular momentum (about the origin) of the degrees of freedom."""
        p = ti.Vector.zero(float, 3)
        l = ti.Vector.zero(float, 3)
        ti.loop_config(serialize=True)  # a fixed order: runs repeat bitwise
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            mv = self.active.vertex_mass[i] * self.state.v[i]
            p += mv
            l += self.state.x[i].cross(mv)
        self.momentum[2 * after] = p
        self.momentum[2 * after + 1] = l

    @ti.func
    def _rigid_set(self, only_switched):
        """Mass, centre of mass and inertia about it of the free nodes (only the switched ones,
        or all); two passes, so that f32 sums of positions far from the centre do not cancel."""
        mass = 0.0
        first = ti.Vector.zero(float, 3)
        ti.loop_config(serialize=True)  # a fixed order: runs repeat bitwise
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            if self.node_switched[i] or not only_switched:
                mass += self.active.vertex_mass[i]
                first += self.active.vertex_mass[i] * self.state.x[i]
        c = first / ti.max(mass, 1e-30)
        inertia = ti.Matrix.zero(float, 3, 3)
        ti.loop_config(serialize=True)
        for k in range(self.active.counts[Count.FREE]):
            i = self.active.free_list[k]
            if self.node_switched[i] or not only_switched:
                r = self.state.x[i] - c
                inertia += self.active.vertex_mass[i] * (r.dot(r) * ti.Matrix.identity(float, 3) - r.outer_product(r))
        return mass, c, inertia

    @ti.func
    def _well_posed(self, mass, inertia):
        """A set of nodes that can take a rotation: some mass, and not (nearly) on one line
        (a collinear set has a zero principal moment; det / tr^3 is 1/27 for a round one)."""
        return mass > 0.0 and inertia.determinant() > 1e-4 * inertia.trace() ** 3

    @ti.func
    def _restore_momentum(self):
        """Lumped masses change when elements switch (a parent's node masses differ from what
        its children give them), so interpolated velocities alone move linear and angular
        momentum. Put both back with a rigid-body velocity a + w x (x - c) on the free nodes
        of the switched families (DESIGN 3.1), or on all free nodes where those few are
        (nearly) collinear: a from the linear, w from the angular defect."""
        mass, c, inertia = self._rigid_set(1)
        only_switched = 1
        if not self._well_posed(mass, inertia):
            mass, c, inertia = self._rigid_set(0)
            only_switched = 0
        if self._well_posed(mass, inertia):
            dp = self.momentum[0] - self.momentum[2]
            dl = self.momentum[1] - self.momentum[3]
            a = dp / mass
            w = inertia.inverse() @ (dl - c.cross(dp))
            ti.loop_config(serialize=True)
            for k in range(self.active.counts[Count.FREE]):
                i = self.active.free_list[k]
                if self.node_switched[i] or not only_switched:
                    self.state.v[i] += a + w.cross(self.state.x[i] - c)

    # ------------------------------------------------------------ indicators
    @ti.kernel
    def recover_nodal_strain(self):
        self._recover_nodal_strain()

    @ti.func
    def _recover_nodal_strain(self):
        """Volume-weighted nodal average of the active tets' strains at each node (Zienkiewicz-Zhu
        style): their constant strains (linear), their own strain fields at that node, corner
        or edge midpoint (quadratic: the strain varies inside, so a tet's mean is no nodal value);
        and the scale errors are measured against: the energy RMS strain of the active set,
        sqrt(sum V e.C e / sum V lambda_max(C)). An RMS, not the largest strain: a stress
        singularity (a clamped corner) would otherwise raise everyone's threshold and leave
        the rest of the body under-refined (measured: tighter tolerances gave larger errors)."""
        per = ti.static(self.element.node_count)
        self.energy_sums[0] = 0.0
        self.energy_sums[1] = 0.0
        ti.loop_config(serialize=True)   # a fixed summation order: runs repeat bitwise
        for k in range(self.active.counts[Count.ACTIVE]):
            t = self.active.active_list[k]
            row = self.model.tet_constants[t]
            e = self.state.tet_strain[t]
            self.energy_sums[0] += self.model.tet_rest_volume[t] * e.dot(self.model.constants_C[row] @ e)
            self.energy_sums[1] += self.model.tet_rest_volume[t] * self.model.constants_stiffness[row]
        self.strain_scale[None] = ti.sqrt(self.energy_sums[0] / self.energy_sums[1])
        if ti.static(self.model.quadratic):   # each active tet's own strain at its 10 nodes, once
            for k in range(self.active.counts[Count.ACTIVE]):
                F0, F1, F2, F3 = self.element.corner_gradients(self.active.active_list[k])
                for j in range(10):
                    self.own_node_strain[k, j] = self.element.corner_strain(F0, F1, F2, F3, j)
        for n in range(self.active.counts[Count.NEEDED]):
            i = self.active.needed_list[n]
            strain = ti.Vector.zero(float, 6)
            weight = 0.0
            for e in range(self.active.vertex_node_start[i], self.active.vertex_node_start[i + 1]):
                t = self.active.active_list[self.active.vertex_nodes[e] // per]
                if ti.static(self.model.quadratic):
                    # the incident tets' own strain fields at this node (corner or edge node)
                    k, j = self.active.vertex_nodes[e] // per, self.active.vertex_nodes[e] % per
                    strain += self.model.tet_rest_volume[t] * self.own_node_strain[k, j]
                    weight += self.model.tet_rest_volume[t]
                else:
                    strain += self.model.tet_rest_volume[t] * self.state.tet_strain[t]
                    weight += self.model.tet_rest_volume[t]
            self.node_strain[i] = strain / ti.max(weight, 1e-30)   # divided once here, read by every tet
            self.node_weight[i] = weight

    @ti.func
    def _range_half_width(self, row):
        return 0.5 * (self.model.constants_upper[row] - self.model.constants_lower[row])

    @ti.func
    def _inside(self, e, row, fraction):
        """Every Voigt component of e lies within ``fraction`` of the admissible range."""
        ok = 1
        for c in ti.static(range(6)):
            if e[c] > fraction * self.model.constants_upper[row][c] or e[c] < fraction * self.model.constants_lower[row][c]:
                ok = 0
        return ok

    @ti.func
    def _recovery_ok(self, t, e, threshold, k):
        """The tet's recovery error estimate is at most ``threshold`` (a strain): the RMS over
        its nodes of the recovered strain minus its own there (its constant strain e at the
        corners, linear; its own field at its 10 nodes, quadratic), in the energy norm of its
        C divided by lambda_max(C), the same units as strain_scale. k: t's active slot, whose
        own strains this pass's recovery left in own_node_strain; -1 (a parent): computed here.

        Extensive, as Zienkiewicz and Zhu's element error is: the squared error times the tet's
        volume is compared with the squared threshold times its level-0 ancestor's volume (a
        child has 1/8 of its parent's), so each level-l tet may carry 8^-l of a level-0 tet's
        share of the error. Measured per unit volume instead, the error at the clamped edges'
        singularity never shrinks under refinement and drove those tets to the finest level,
        whose time step then set the whole body's (bench/results.md, issue 15)."""
        row = self.model.tet_constants[t]
        C = self.model.constants_C[row]
        per = ti.static(self.element.node_count)
        error = 0.0
        nodes = self.element.tet_nodes[t]
        F0, F1, F2, F3 = [ti.Matrix.zero(float, 3, 3) for _ in ti.static(range(4))]
        if ti.static(self.model.quadratic):
            if k < 0:   # not an active slot (a parent): one gather for all 10 nodes, F is linear inside
                F0, F1, F2, F3 = self.element.corner_gradients(t)
        for j in range(per):   # a runtime loop: one copy of the strain code to compile, not ten
            i = 0
            for m in ti.static(range(per)):   # nodes[j] without dynamic indexing
                if m == j:
                    i = nodes[m]
            if self.node_weight[i] > 0.0:
                own = e   # linear: the tet's constant strain; quadratic: its own field at node j
                if ti.static(self.model.quadratic):
                    if k >= 0:   # active slot k: the pass's own_node_strain
                        own = self.own_node_strain[k, j]
                    else:
                        own = self.element.corner_strain(F0, F1, F2, F3, j)
                d = self.node_strain[i] - own
                error += d.dot(C @ d) / per
        share = 8.0 ** self.model.tet_level[t]   # the level-0 ancestor's volume over t's
        return error <= threshold * threshold * self.model.constants_stiffness[row] * share

    # ------------------------------------------------------------ marks
    @ti.kernel
    def mark_refinements(self, max_level: ti.i32, recovery_tol: float, recovery_floor: float):
        self._mark_refinements(True, max_level, recovery_tol, recovery_floor)

    @ti.func
    def _mark_refinements(self, with_recovery: ti.template(), max_level, recovery_tol, recovery_floor):
        """Paper 5: refine an active tet whose level selection condition fails. With the
        recovery indicator on (with_recovery and recovery_tol > 0), also refine where its recovery error
        estimate (_recovery_ok) exceeds recovery_tol times the body's energy RMS strain (at
        least recovery_floor): a coarse tet that bends has a small mean strain but a large
        variation (DESIGN 6.3)."""
        self.tally[Tally.REFINED] = 0
        self.tally[Tally.COARSENED] = 0
        for k in range(self.active.counts[Count.ACTIVE]):
            t = self.active.active_list[k]
            self.tet_switch[t] = Switch.KEEP
            if self.model.tet_level[t] < max_level:
                row = self.model.tet_constants[t]
                e = self.state.tet_strain[t]
                refine = 1 - self._inside(e, row, 1.0)
                if ti.static(self.model.quadratic):  # the condition holds at every quadrature point
                    for q in ti.static(range(4)):
                        refine = refine | (1 - self._inside(self.element.point_strain[t, q], row, 1.0))
                if ti.static(with_recovery):
                    if recovery_tol > 0.0 and not refine:
                        threshold = recovery_tol * ti.max(self.strain_scale[None], recovery_floor)
                        refine = 1 - self._recovery_ok(t, e, threshold, k)
                if refine:
                    self.tet_switch[t] = Switch.REFINE
                    ti.atomic_add(self.tally[Tally.REFINED], 1)

    @ti.kernel
    def mark_coarsenings(self, hysteresis: float, coarsen_tol: float, recovery_tol: float,
                         recovery_floor: float):
        self._mark_coarsenings(hysteresis, coarsen_tol, recovery_tol, recovery_floor)

    @ti.func
    def _mark_coarsenings(self, hysteresis, coarsen_tol, recovery_tol, recovery_floor):
        """Paper 5: make the parent active when (i) its own strain satisfies its condition
        (within the hysteresis fraction), (ii) all 8 children are active and none refines,
        (iii) every child's strain agrees with the parent's within coarsen_tol of the range
        (of _agreement_scale where the range is unbounded; quadratic: _children_follow_parent).
        With the recovery indicator on, the parent must also pass it (within the hysteresis
        fraction) at its corners, or it would be refined again at once."""
        for k in range(self.active.counts[Count.ACTIVE]):
            t = self.active.active_list[k]
            p = self.model.tet_parent[t]
            if p >= 0 and self.model.tet_first_child[p] == t:  # the first child speaks for the family
                c0 = self.model.tet_first_child[p]
                family = 1
                for j in range(8):
                    if not self.state.tet_active[c0 + j] or self.tet_switch[c0 + j] == Switch.REFINE:
                        family = 0
                if family:
                    row = self.model.tet_constants[p]
                    e_parent = self.element.strain(p)
                    ok = self._inside(e_parent, row, hysteresis)
                    w = self._range_half_width(row)
                    # each test only where the cheaper ones before it passed (in a refined region the
                    # parent's own estimate fails, and the children's 48 edge nodes go unread)
                    if recovery_tol > 0.0 and ok:
                        threshold = hysteresis * recovery_tol * ti.max(self.strain_scale[None], recovery_floor)
                        ok = self._recovery_ok(p, e_parent, threshold, -1)
                    if ti.static(self.model.quadratic):
                        if ok:
                            ok = self._children_follow_parent(p, coarsen_tol, recovery_tol, recovery_floor)
                    else:
                        # an unbounded range (a tet its coarse element reproduces) says nothing
                        # about agreement: measure it against the indicator's strain scale then
                        fallback = self._agreement_scale(recovery_tol, recovery_floor)
                        for j in range(8):
                            d = self.state.tet_strain[c0 + j] - e_parent
                            for c in ti.static(range(6)):
                                scale = ti.select(w[c] < 0.5 * UNBOUNDED, w[c], fallback)
                                if ti.abs(d[c]) > coarsen_tol * scale:
                                    ok = 0
                    if ok:
                        self.tet_switch[p] = Switch.COARSEN
                        ti.atomic_add(self.tally[Tally.COARSENED], 1)

    @ti.func
    def _agreement_scale(self, recovery_tol, recovery_floor):
        """The strain by which children may disagree with their parent and still coarsen, when
        no finite admissible range sets it: the recovery tolerance (0.1 when off) times the
        body's energy RMS strain (at least recovery_floor)."""
        tol = ti.select(recovery_tol > 0.0, recovery_tol, 0.1)
        return tol * ti.max(self.strain_scale[None], recovery_floor)

    @ti.func
    def _children_follow_parent(self, p, coarsen_tol, recovery_tol, recovery_floor):
        """Paper 5 (iii) for quadratic elements: coarsening drops the children's edge nodes, so
        it is allowed when they deviate from the parent's quadratic interpolant by at most
        coarsen_tol x (the recovery tolerance, 0.1 when off) x the body's energy RMS strain
        (at least recovery_floor), as a fraction of the parent's size (DESIGN 3.1)."""
        allowed = coarsen_tol * self._agreement_scale(recovery_tol, recovery_floor) * \
            ti.pow(self.model.tet_rest_volume[p], 1.0 / 3.0)
        ok = 1
        c0 = self.model.tet_first_child[p]
        for j in range(8):
            for n in ti.static(range(4, 10)):
                i = self.element.tet_nodes[c0 + j][n]
                if (self.state.x[i] - self.active.constrained_value(i, self.state.x)).norm() > allowed:
                    ok = 0
        return ok

    # ------------------------------------------------------------ apply
    @ti.kernel
    def apply_switches(self):
        self._apply_switches()

    @ti.func
    def _apply_switches(self):
        """Refined tets hand over to their children, whose new nodes take the parent's
        interpolant (linear: edge midpoints; quadratic: the parent's quadratic field, so the
        displacement field does not change); coarsened families hand over to their parent."""
        for k in range(self.active.counts[Count.ACTIVE]):
            t = self.active.active_list[k]
            if self.tet_switch[t] == Switch.REFINE:
                self.state.tet_active[t] = 0
                c0 = self.model.tet_first_child[t]
                for j in range(8):
                    self.state.tet_active[c0 + j] = 1
                    for n in ti.static(range(self.element.node_count)):
                        self.node_switched[self.element.tet_nodes[c0 + j][n]] = 1
                    if ti.static(self.model.quadratic):   # new: the children's edge nodes
                        for n in ti.static(range(4, 10)):
                            i = self.element.tet_nodes[c0 + j][n]
                            if not self.active.vertex_used[i]:
                                self.state.x[i] = self.active.constrained_value(i, self.state.x)
                                self.state.v[i] = self.active.constrained_value(i, self.state.v)
                    else:
                        for n in ti.static(range(4)):
                            i = self.model.tet_vertices[c0 + j][n]
                            if self.model.vertex_level[i] == self.model.tet_level[t] + 1 and not self.active.vertex_used[i]:
                                self.state.x[i] = self.active.parent_edge_midpoint(i, self.state.x)
                                self.state.v[i] = self.active.parent_edge_midpoint(i, self.state.v)
            self.tet_switch[t] = Switch.KEEP
        for k in range(self.active.counts[Count.ACTIVE]):
            t = self.active.active_list[k]
            p = self.model.tet_parent[t]
            if p >= 0 and self.tet_switch[p] == Switch.COARSEN:
                self.state.tet_active[t] = 0
                self.state.tet_active[p] = 1
                for n in ti.static(range(self.element.node_count)):   # the child's nodes hold the parent's
                    self.node_switched[self.element.tet_nodes[t][n]] = 1

    @ti.kernel
    def clear_coarsen_marks(self):
        self._clear_coarsen_marks()

    @ti.func
    def _clear_coarsen_marks(self):
        """Coarsen marks sit on parents, which apply_switches does not visit: clear them."""
        for k in range(self.active.counts[Count.ACTIVE]):
            p = self.model.tet_parent[self.active.active_list[k]]
            if p >= 0:
                self.tet_switch[p] = Switch.KEEP
