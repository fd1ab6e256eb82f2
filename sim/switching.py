"""Level switching at run time (paper 5, docs/method.md): mark, apply, rebuild.

Arrays (LevelSwitcher): tet_switch (T,) Switch marks; node_strain (N,) 6, the recovered nodal
strain; own_node_strain (T, node_count) 6, each active slot's own strain at its nodes;
node_switched (N,) a node of a family switched in this pass; switch_momentum (4,) 3: linear and
angular momentum, before and after. A pass also reads the options in ``parameters`` and
counts[MAX_LEVEL], leaves its sums in ``reductions`` and its tallies in counts[REFINED],
counts[COARSENED] (sim.slots).
"""
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import taichi as ti

from sim.active_set import constrained_value, rebuild_stages, resolve_hanging
from sim.arrays import fill, zeros
from sim.backend import inline_func
from sim.schedule import full_pass
from sim.slots import Count, Parameter, Sum
from sim.tolerances import SwitchingTolerances

nd = ti.types.ndarray()
tpl = ti.template()


class Switch(IntEnum):
    """Marks in tet_switch."""
    KEEP = 0
    REFINE = 1     # the active tet hands over to its 8 children
    COARSEN = 2    # set on a parent: its 8 active children hand over to it


@dataclass(frozen=True, kw_only=True)
class SwitchingOptions(SwitchingTolerances):
    """Run-time level switching: the tolerances of sim.scene.Levels (which documents them) and
    max_level, the finest level switching may reach."""
    max_level: int

    @staticmethod
    def from_levels(levels, max_level):
        """The options of a Levels (any SwitchingTolerances) with this finest level."""
        return SwitchingOptions(max_level=max_level, **levels.tolerances())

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
        return full_pass(index, self.full_every)

    def parameters(self):
        """{sim.slots.Parameter: value} of the options the passes read (recovery_tol 0: off)."""
        return {Parameter.RECOVERY_TOL: self.recovery_tol if self.with_recovery else 0.0,
                Parameter.RECOVERY_FLOOR: self.recovery_floor, Parameter.HYSTERESIS: self.hysteresis,
                Parameter.COARSEN_TOL: self.coarsen_tol}


class SwitchResult(NamedTuple):
    """What one switching pass did: tets refined, families coarsened."""
    refined: int
    coarsened: int

    @property
    def switched(self):
        return bool(self.refined or self.coarsened)


NO_SWITCH = SwitchResult(0, 0)


class LevelSwitcher:
    """The scratch arrays of paper 5's passes over one body's active set (see the module)."""

    def __init__(self, model, element):
        T, N = model.tet_count, model.vertex_count
        self.tet_switch = zeros(T, "int")
        self.node_strain = zeros(N, element=(6,))
        self.own_node_strain = zeros((T, element.node_count), element=(6,))
        self.node_switched = zeros(N, "int")
        self.switch_momentum = zeros(4, element=(3,))

    def reset(self):
        for array in (self.tet_switch, self.node_switched, self.node_strain):
            fill(array, 0)

    def arrays(self):
        return {name: value for name, value in vars(self).items() if hasattr(value, "arr")}


# ------------------------------------------------------------ indicators
def per_element(factory):
    """``factory(element) -> body`` made into one ``ti.func`` per element class, on first use.
    Inlined, not shared: the serial step kernel already calls the element's forces as its
    one shared function (sim.backend.shared_func says why one). Call it in a kernel as
    ``ti.static(function(element))(...)``."""
    made = {}

    def function_for(element):
        if element not in made:
            made[element] = inline_func(factory(element))
        return made[element]
    return function_for


@per_element
def own_node_strains(element):
    def _own_node_strains(t: ti.i32, k: ti.i32, x: nd, tet_nodes: nd, tet_Dm_inv: nd, own_node_strain: nd):
        """Tet t's own strain at each of its nodes into own_node_strain[k, :] (k its active slot)."""
        own = element.node_strains(t, x, tet_nodes, tet_Dm_inv)
        for j in ti.static(range(element.node_count)):
            own_node_strain[k, j] = ti.Vector([own[r, j] for r in ti.static(range(6))])
    return _own_node_strains


@per_element
def recovery_error(element):
    def _recovery_error(t: ti.i32, k: ti.i32, x: nd, tet_nodes: nd, tet_Dm_inv: nd, tet_constants: nd,
                        constants_C: nd, own_node_strain: nd, node_strain: nd) -> float:
        """Tet t's squared recovery error: the mean over its nodes of the recovered strain minus
        its own there, in the energy norm of its C. k: t's active slot, whose own strains this
        pass's recovery left in own_node_strain; -1 (a parent, whose nodes are its active
        children's corners): computed here."""
        C = constants_C[tet_constants[t]]
        per = ti.static(element.node_count)
        own = ti.Matrix.zero(float, 6, per)
        if k < 0:
            own = element.node_strains(t, x, tet_nodes, tet_Dm_inv)
        nodes = tet_nodes[t]
        error = 0.0
        for j in ti.static(range(per)):
            e = ti.Vector([own[r, j] for r in ti.static(range(6))])
            if k >= 0:
                e = own_node_strain[k, j]
            d = node_strain[nodes[j]] - e
            error += d.dot(C @ d) / per
        return error
    return _recovery_error


@ti.func
def recover_nodal_strain(element: tpl, full, x: tpl, tet_nodes: tpl, tet_Dm_inv: tpl, tet_rest_volume: tpl,
                         tet_constants: tpl, constants_C: tpl, constants_stiffness: tpl, tet_strain: tpl,
                         active_list: tpl, counts: tpl, needed_list: tpl, vertex_node_start: tpl, vertex_nodes: tpl,
                         own_node_strain: tpl, node_strain: tpl, reductions: tpl):
    """Volume-weighted nodal average of the active tets' own strain fields at each node
    (Zienkiewicz-Zhu style: a tet's strain at its node, corner or edge midpoint, since it varies
    inside a quadratic tet), and the scale errors are measured against: the energy RMS strain
    of the active set, sqrt(sum V e.C e / sum V lambda_max(C)). An RMS, not the largest strain:
    a stress singularity (a clamped corner) would otherwise raise everyone's threshold and
    leave the rest of the body under-refined. Only when ``full`` (the loops run over nothing
    else, and stay parallel)."""
    per = ti.static(element.node_count)
    active = counts[Count.ACTIVE] if full else 0
    if full:
        reductions[Sum.ENERGY] = 0.0
        reductions[Sum.STIFFNESS] = 0.0
    ti.loop_config(serialize=True)   # a fixed summation order: runs repeat bitwise
    for k in range(active):
        t = active_list[k]
        row = tet_constants[t]
        e = tet_strain[t, 0]
        reductions[Sum.ENERGY] += tet_rest_volume[t] * e.dot(constants_C[row] @ e)
        reductions[Sum.STIFFNESS] += tet_rest_volume[t] * constants_stiffness[row]
    if full:
        reductions[Sum.STRAIN_SCALE] = ti.sqrt(reductions[Sum.ENERGY] / reductions[Sum.STIFFNESS])
    for k in range(active):   # each active tet's own strain at its nodes, once
        ti.static(own_node_strains(element))(active_list[k], k, x, tet_nodes, tet_Dm_inv, own_node_strain)
    for n in range(counts[Count.NEEDED] if full else 0):
        i = needed_list[n]
        strain = ti.Vector.zero(float, 6)
        weight = 0.0
        for e in range(vertex_node_start[i], vertex_node_start[i + 1]):
            k, j = vertex_nodes[e] // per, vertex_nodes[e] % per
            volume = tet_rest_volume[active_list[k]]
            strain += volume * own_node_strain[k, j]
            weight += volume
        node_strain[i] = strain / ti.max(weight, 1e-30)   # divided once here, read by every tet


@ti.func
def _inside(e, row, fraction, constants_range: tpl):
    """Every Voigt component of e lies within ``fraction`` of the admissible range."""
    ok = 1
    lower, upper = constants_range[row, 0], constants_range[row, 1]
    for c in ti.static(range(6)):
        if e[c] > fraction * upper[c] or e[c] < fraction * lower[c]:
            ok = 0
    return ok


@ti.func
def _recovery_ok(element: tpl, t, k, threshold, x: tpl, tet_nodes: tpl, tet_Dm_inv: tpl, tet_level: tpl,
                 tet_constants: tpl, constants_C: tpl, constants_stiffness: tpl, own_node_strain: tpl,
                 node_strain: tpl):
    """Tet t's recovery error estimate (recovery_error) is at most ``threshold`` (a strain), the
    error divided by lambda_max(C), in the units of the energy RMS strain.

    Extensive, as Zienkiewicz and Zhu's element error is: the squared error times the tet's
    volume is compared with the squared threshold times its level-0 ancestor's volume (a child
    has 1/8 of its parent's), so each level-l tet may carry 8^-l of a level-0 tet's share of
    the error. Measured per unit volume instead, the error at the clamped edges' singularity
    never shrinks under refinement and drives those tets to the finest level."""
    error = ti.static(recovery_error(element))(t, k, x, tet_nodes, tet_Dm_inv, tet_constants, constants_C,
                                              own_node_strain, node_strain)
    share = 8.0 ** tet_level[t]   # the level-0 ancestor's volume over t's
    return error <= threshold * threshold * constants_stiffness[tet_constants[t]] * share


# ------------------------------------------------------------ marks
@ti.func
def marks(element: tpl, full, x: tpl, tet_nodes: tpl, tet_Dm_inv: tpl, tet_rest_volume: tpl, tet_level: tpl,
          tet_parent: tpl, tet_first_child: tpl, tet_constants: tpl, constants_C: tpl, constants_stiffness: tpl,
          constants_range: tpl, vertex_master: tpl, vertex_master_weight: tpl, tet_active: tpl,
          tet_strain: tpl, active_list: tpl, counts: tpl, needed_list: tpl, vertex_node_start: tpl,
          vertex_nodes: tpl, own_node_strain: tpl, node_strain: tpl, tet_switch: tpl, parameters: tpl,
          reductions: tpl):
    """One pass of paper 5. A full pass: the recovery indicator's nodal strains when it is on
    (recovery_tol > 0), then refinements, then coarsenings (each loop waits for the one before).
    Otherwise the refinements by the level selection condition alone
    (SwitchingOptions.full_pass)."""
    max_level = counts[Count.MAX_LEVEL]
    recovery_tol, recovery_floor = parameters[Parameter.RECOVERY_TOL], parameters[Parameter.RECOVERY_FLOOR]
    hysteresis, coarsen_tol = parameters[Parameter.HYSTERESIS], parameters[Parameter.COARSEN_TOL]
    with_recovery = full and recovery_tol > 0.0
    recover_nodal_strain(element, with_recovery, x, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_constants,
                         constants_C, constants_stiffness, tet_strain, active_list, counts, needed_list,
                         vertex_node_start, vertex_nodes, own_node_strain, node_strain, reductions)
    counts[Count.REFINED] = 0
    counts[Count.COARSENED] = 0
    # Paper 5: refine an active tet whose level selection condition fails (at every strain
    # point). With the recovery indicator on, also where its recovery error estimate exceeds
    # recovery_tol times the body's energy RMS strain (at least recovery_floor): a coarse tet
    # that bends has a small mean strain but a large variation.
    for k in range(counts[Count.ACTIVE]):
        t = active_list[k]
        tet_switch[t] = Switch.KEEP
        if tet_level[t] < max_level:
            row = tet_constants[t]
            refine = 0
            for q in ti.static(range(element.strain_count)):
                refine = refine | (1 - _inside(tet_strain[t, q], row, 1.0, constants_range))
            if with_recovery and not refine:
                threshold = recovery_tol * ti.max(reductions[Sum.STRAIN_SCALE], recovery_floor)
                refine = 1 - _recovery_ok(element, t, k, threshold, x, tet_nodes, tet_Dm_inv, tet_level, tet_constants,
                                          constants_C, constants_stiffness, own_node_strain, node_strain)
            if refine:
                tet_switch[t] = Switch.REFINE
                ti.atomic_add(counts[Count.REFINED], 1)
    # Paper 5: make the parent active when (i) its own strain satisfies its condition (within
    # the hysteresis fraction), (ii) all 8 children are active and none refines, (iii) the
    # children agree with the parent (the element's children_agree). With the recovery
    # indicator on, the parent must also pass it (within the hysteresis fraction), or it would
    # be refined again at once. Each test only where the cheaper ones before it passed.
    agreement = ti.select(recovery_tol > 0.0, recovery_tol, 0.1) * ti.max(reductions[Sum.STRAIN_SCALE], recovery_floor)
    for k in range(counts[Count.ACTIVE] if full else 0):
        t = active_list[k]
        p = tet_parent[t]
        if p >= 0 and tet_first_child[p] == t:  # the first child speaks for the family
            c0 = tet_first_child[p]
            family = 1
            for j in range(8):
                if not tet_active[c0 + j] or tet_switch[c0 + j] == Switch.REFINE:
                    family = 0
            if family:
                e_parent = element.mean_strain(p, x, tet_nodes, tet_Dm_inv)
                ok = _inside(e_parent, tet_constants[p], hysteresis, constants_range)
                if with_recovery and ok:
                    threshold = hysteresis * recovery_tol * ti.max(reductions[Sum.STRAIN_SCALE], recovery_floor)
                    ok = _recovery_ok(element, p, -1, threshold, x, tet_nodes, tet_Dm_inv, tet_level, tet_constants,
                                      constants_C, constants_stiffness, own_node_strain, node_strain)
                if ok:
                    ok = element.children_agree(p, e_parent, agreement, coarsen_tol, x, tet_first_child, tet_nodes,
                                                tet_rest_volume, vertex_master, vertex_master_weight, tet_strain,
                                                tet_constants, constants_range)
                if ok:
                    tet_switch[p] = Switch.COARSEN
                    ti.atomic_add(counts[Count.COARSENED], 1)


@ti.kernel
def mark(element: ti.template(), full: ti.i32, x: nd, tet_nodes: nd, tet_Dm_inv: nd, tet_rest_volume: nd,
         tet_level: nd, tet_parent: nd, tet_first_child: nd, tet_constants: nd, constants_C: nd,
         constants_stiffness: nd, constants_range: nd, vertex_master: nd,
         vertex_master_weight: nd, tet_active: nd, tet_strain: nd, active_list: nd, counts: nd, needed_list: nd,
         vertex_node_start: nd, vertex_nodes: nd, own_node_strain: nd, node_strain: nd, tet_switch: nd,
         parameters: nd, reductions: nd) -> ti.types.vector(2, ti.i32):
    """The marks of one pass in one launch (sim.step takes them inside its serial steps on the
    CPU instead). Returns the tallies (refined, coarsened)."""
    marks(element, full, x, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_level, tet_parent, tet_first_child,
          tet_constants, constants_C, constants_stiffness, constants_range, vertex_master,
          vertex_master_weight, tet_active, tet_strain, active_list, counts, needed_list, vertex_node_start,
          vertex_nodes, own_node_strain, node_strain, tet_switch, parameters, reductions)
    return ti.Vector([counts[Count.REFINED], counts[Count.COARSENED]])


# ------------------------------------------------------------ apply
@ti.func
def _apply_switches(element: tpl, x: tpl, v: tpl, tet_nodes: tpl, tet_parent: tpl, tet_first_child: tpl,
                    vertex_master: tpl, vertex_master_weight: tpl, tet_active: tpl, active_list: tpl, counts: tpl,
                    vertex_used: tpl, tet_switch: tpl, node_switched: tpl):
    """Refined tets hand over to their children, whose new nodes (those no active tet used)
    take the parent's interpolant (linear: edge midpoints; quadratic: the parent's quadratic
    field, so the displacement field does not change); coarsened families hand over to their
    parent; the nodes of switched families are marked."""
    for k in range(counts[Count.ACTIVE]):
        t = active_list[k]
        if tet_switch[t] == Switch.REFINE:
            tet_active[t] = 0
            c0 = tet_first_child[t]
            for j in range(8):
                tet_active[c0 + j] = 1
                for n in ti.static(range(element.node_count)):
                    i = tet_nodes[c0 + j][n]
                    node_switched[i] = 1
                    if not vertex_used[i]:
                        x[i] = constrained_value(i, x, vertex_master, vertex_master_weight)
                        v[i] = constrained_value(i, v, vertex_master, vertex_master_weight)
        tet_switch[t] = Switch.KEEP
    for k in range(counts[Count.ACTIVE]):
        t = active_list[k]
        p = tet_parent[t]
        if p >= 0 and tet_switch[p] == Switch.COARSEN:
            tet_active[t] = 0
            tet_active[p] = 1
            for n in ti.static(range(element.node_count)):   # the child's nodes hold the parent's
                node_switched[tet_nodes[t][n]] = 1
    for k in range(counts[Count.ACTIVE]):   # coarsen marks sit on parents, which the loops above do not visit
        p = tet_parent[active_list[k]]
        if p >= 0:
            tet_switch[p] = Switch.KEEP


@ti.func
def _measure_momentum(after, x: tpl, v: tpl, vertex_mass: tpl, free_list: tpl, counts: tpl, switch_momentum: tpl):
    """Linear and angular momentum (about the origin) of the degrees of freedom."""
    p = ti.Vector.zero(float, 3)
    l = ti.Vector.zero(float, 3)
    ti.loop_config(serialize=True)  # a fixed order: runs repeat bitwise
    for k in range(counts[Count.FREE]):
        i = free_list[k]
        mv = vertex_mass[i] * v[i]
        p += mv
        l += x[i].cross(mv)
    switch_momentum[2 * after] = p
    switch_momentum[2 * after + 1] = l


@ti.func
def _rigid_set(only_switched, x: tpl, vertex_mass: tpl, free_list: tpl, counts: tpl, node_switched: tpl):
    """Mass, centre of mass and inertia about it of the free nodes (only the switched ones, or
    all); two passes, so that f32 sums of positions far from the centre do not cancel."""
    mass = 0.0
    first = ti.Vector.zero(float, 3)
    ti.loop_config(serialize=True)  # a fixed order: runs repeat bitwise
    for k in range(counts[Count.FREE]):
        i = free_list[k]
        if node_switched[i] or not only_switched:
            mass += vertex_mass[i]
            first += vertex_mass[i] * x[i]
    c = first / ti.max(mass, 1e-30)
    inertia = ti.Matrix.zero(float, 3, 3)
    ti.loop_config(serialize=True)
    for k in range(counts[Count.FREE]):
        i = free_list[k]
        if node_switched[i] or not only_switched:
            r = x[i] - c
            inertia += vertex_mass[i] * (r.dot(r) * ti.Matrix.identity(float, 3) - r.outer_product(r))
    return mass, c, inertia


@ti.func
def _well_posed(mass, inertia):
    """A set of nodes that can take a rotation: some mass, and not (nearly) on one line
    (a collinear set has a zero principal moment; det / tr^3 is 1/27 for a round one)."""
    return mass > 0.0 and inertia.determinant() > 1e-4 * inertia.trace() ** 3


@ti.func
def _restore_momentum(x: tpl, v: tpl, vertex_mass: tpl, free_list: tpl, counts: tpl, node_switched: tpl,
                      switch_momentum: tpl):
    """Lumped masses change when elements switch (a parent's node masses differ from what its
    children give them), so interpolated velocities alone move linear and angular momentum.
    Put both back with a rigid-body velocity a + w x (x - c) on the free nodes of the switched
    families, or on all free nodes where those few are (nearly) collinear: a from the linear,
    w from the angular defect."""
    mass, c, inertia = _rigid_set(1, x, vertex_mass, free_list, counts, node_switched)
    only_switched = 1
    if not _well_posed(mass, inertia):
        mass, c, inertia = _rigid_set(0, x, vertex_mass, free_list, counts, node_switched)
        only_switched = 0
    if _well_posed(mass, inertia):
        dp = switch_momentum[0] - switch_momentum[2]
        dl = switch_momentum[1] - switch_momentum[3]
        a = dp / mass
        w = inertia.inverse() @ (dl - c.cross(dp))
        ti.loop_config(serialize=True)
        for k in range(counts[Count.FREE]):
            i = free_list[k]
            if node_switched[i] or not only_switched:
                v[i] += a + w.cross(x[i] - c)


@ti.func
def apply_stages(element: tpl, x: tpl, v: tpl, tet_active: tpl, tet_level: tpl, tet_parent: tpl,
                 tet_first_child: tpl, tet_nodes: tpl, tet_mass: tpl, tet_covered: tpl, vertex_level: tpl,
                 vertex_fixed: tpl, vertex_parent_edge: tpl, vertex_master: tpl, vertex_master_weight: tpl,
                 level_vertex_start: tpl, vertex_used: tpl, vertex_hanging: tpl, vertex_mass: tpl, active_list: tpl,
                 level_active_count: tpl, counts: tpl, vertex_node_start: tpl, vertex_nodes: tpl, needed_list: tpl,
                 free_list: tpl, hanging_list: tpl, hanging_count: tpl, tet_switch: tpl, node_switched: tpl,
                 switch_momentum: tpl):
    _measure_momentum(0, x, v, vertex_mass, free_list, counts, switch_momentum)
    _apply_switches(element, x, v, tet_nodes, tet_parent, tet_first_child, vertex_master, vertex_master_weight,
                    tet_active, active_list, counts, vertex_used, tet_switch, node_switched)
    rebuild_stages(element, tet_active, tet_level, tet_parent, tet_nodes, tet_mass, tet_covered, vertex_level,
                   vertex_fixed, vertex_parent_edge, vertex_master, vertex_master_weight, level_vertex_start,
                   vertex_used, vertex_hanging, vertex_mass, active_list, level_active_count, counts,
                   vertex_node_start, vertex_nodes, needed_list, free_list, hanging_list, hanging_count, x, v)
    _measure_momentum(1, x, v, vertex_mass, free_list, counts, switch_momentum)
    _restore_momentum(x, v, vertex_mass, free_list, counts, node_switched, switch_momentum)
    for i in range(node_switched.shape[0]):
        node_switched[i] = 0
    resolve_hanging(x, v, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.kernel
def apply(serial: ti.template(), element: ti.template(), x: nd, v: nd, tet_active: nd, tet_level: nd,
          tet_parent: nd, tet_first_child: nd, tet_nodes: nd, tet_mass: nd, tet_covered: nd, vertex_level: nd,
          vertex_fixed: nd, vertex_parent_edge: nd, vertex_master: nd, vertex_master_weight: nd,
          level_vertex_start: nd, vertex_used: nd, vertex_hanging: nd, vertex_mass: nd, active_list: nd,
          level_active_count: nd, counts: nd, vertex_node_start: nd, vertex_nodes: nd, needed_list: nd,
          free_list: nd, hanging_list: nd, hanging_count: nd, tet_switch: nd, node_switched: nd,
          switch_momentum: nd) -> ti.types.vector(len(Count), ti.i32):
    """Apply the marks, rebuild the active set and restore momentum, in one launch (serial: on
    one thread, as sim.active_set.rebuild); returns the active set's counts (Count slots)."""
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for _ in range(1):
            apply_stages(element, x, v, tet_active, tet_level, tet_parent, tet_first_child, tet_nodes, tet_mass,
                         tet_covered, vertex_level, vertex_fixed, vertex_parent_edge, vertex_master,
                         vertex_master_weight, level_vertex_start, vertex_used, vertex_hanging, vertex_mass,
                         active_list, level_active_count, counts, vertex_node_start, vertex_nodes, needed_list,
                         free_list, hanging_list, hanging_count, tet_switch, node_switched, switch_momentum)
    else:
        apply_stages(element, x, v, tet_active, tet_level, tet_parent, tet_first_child, tet_nodes, tet_mass,
                     tet_covered, vertex_level, vertex_fixed, vertex_parent_edge, vertex_master, vertex_master_weight,
                     level_vertex_start, vertex_used, vertex_hanging, vertex_mass, active_list, level_active_count,
                     counts, vertex_node_start, vertex_nodes, needed_list, free_list, hanging_list, hanging_count,
                     tet_switch, node_switched, switch_momentum)
    return ti.Vector([counts[c] for c in ti.static(range(len(Count)))])
