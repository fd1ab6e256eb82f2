"""The active set (docs/method.md): which tets are active, which vertices they use, which
vertices hang, the compact lists a step loops over, and the lumped masses.

Everything is rebuilt in one kernel after a switch; a step then costs O(active). Arrays
(ActiveSet, besides the model's and the state's):
  tet_covered (T,) a strict ancestor is active; vertex_used (N,) a node of an active tet;
  vertex_hanging (N,) constrained by its masters; vertex_mass (N,) kg, the active set's lumped
  masses with the hanging shares passed to their masters;
  active_list (T,) the active tets in index order (so by level), counts[ACTIVE] long;
  needed_list, free_list (N,) the vertices maintained (used or hanging) and the degrees of
  freedom that move, in index order; hanging_list (N,) the hanging vertices of vertex level L
  from level_vertex_start[L], hanging_count[L] long;
  vertex_node_start (N + 1,), vertex_nodes (node_count T,): a CSR of the (active slot k, node j)
  pairs on each vertex, entries k * node_count + j in slot order, so sums per vertex are
  gathered without float atomics and in a fixed order;
  level_active_count (L,) active tets per level; counts (sim.slots.Count), of which a rebuild
  writes the active set's.
"""
import taichi as ti

from sim.arrays import zeros
from sim.slots import Count

nd = ti.types.ndarray()
tpl = ti.template()
COUNT_SLOTS = len(Count)


class ActiveSet:
    """The arrays of the active set of one body (see the module); ``rebuild_count`` counts the
    rebuilds (reset and switches)."""

    def __init__(self, model, element):
        T, N = model.tet_count, model.vertex_count
        self.tet_covered = zeros(T, "int")
        self.vertex_used = zeros(N, "int")
        self.vertex_hanging = zeros(N, "int")
        self.vertex_mass = zeros(N)
        self.active_list = zeros(T, "int")
        self.vertex_node_start = zeros(N + 1, "int")
        self.vertex_nodes = zeros(element.node_count * T, "int")
        self.needed_list = zeros(N, "int")
        self.free_list = zeros(N, "int")
        self.hanging_list = zeros(N, "int")
        self.hanging_count = zeros(model.vertex_level_count, "int")
        self.level_active_count = zeros(model.level_count, "int")
        self.counts = zeros(COUNT_SLOTS, "int")   # sim.slots.Count; the Simulator sets the body's fixed ones
        self.rebuild_count = 0

    def arrays(self):
        return {name: value for name, value in vars(self).items() if hasattr(value, "arr")}


# ------------------------------------------------------------ hanging vertices
@ti.func
def constrained_value(i, q: tpl, vertex_master: tpl, vertex_master_weight: tpl):
    """The value of q at a hanging vertex i from its masters (sim.model.vertex_constraints)."""
    masters, weights = vertex_master[i], vertex_master_weight[i]
    value = ti.Vector.zero(float, 3)
    for j in ti.static(range(masters.n)):
        value += weights[j] * q[masters[j]]
    return value


@ti.func
def resolve_hanging(x: tpl, v: tpl, hanging_list: tpl, hanging_count: tpl, level_vertex_start: tpl,
                    vertex_master: tpl, vertex_master_weight: tpl):
    """Hanging positions and velocities from their masters, coarse to fine (a master may hang
    itself; its masters are coarser, so chains compose). Serial: hanging vertices are few, and
    a level's loop handed to the thread pool costs more than its work."""
    ti.loop_config(serialize=True)
    for L in range(1, hanging_count.shape[0]):
        for k in range(hanging_count[L]):
            i = hanging_list[level_vertex_start[L] + k]
            x[i] = constrained_value(i, x, vertex_master, vertex_master_weight)
            v[i] = constrained_value(i, v, vertex_master, vertex_master_weight)


@ti.func
def gather_to_masters(q: tpl, hanging_list: tpl, hanging_count: tpl, level_vertex_start: tpl, vertex_master: tpl,
                      vertex_master_weight: tpl):
    """Pass what landed on hanging vertices (forces) to their masters with the constraint's
    weights (its transpose), fine to coarse. Serial: masters are shared, and the sums repeat."""
    ti.loop_config(serialize=True)
    for L_rev in range(hanging_count.shape[0] - 1):
        L = hanging_count.shape[0] - 1 - L_rev
        for k in range(hanging_count[L]):
            i = hanging_list[level_vertex_start[L] + k]
            masters, weights = vertex_master[i], vertex_master_weight[i]
            for j in ti.static(range(masters.n)):
                q[masters[j]] += weights[j] * q[i]
            q[i] *= 0.0


@ti.func
def gather_to_parent_edges(q: tpl, hanging_list: tpl, hanging_count: tpl, level_vertex_start: tpl,
                           vertex_parent_edge: tpl):
    """Pass what landed on hanging vertices to their parent edge's ends, half each, fine to
    coarse: the lumped masses of both orders (weights that are non-negative and sum to 1, so
    mass and linear momentum are kept)."""
    ti.loop_config(serialize=True)
    for L_rev in range(hanging_count.shape[0] - 1):
        L = hanging_count.shape[0] - 1 - L_rev
        for k in range(hanging_count[L]):
            i = hanging_list[level_vertex_start[L] + k]
            a, b = vertex_parent_edge[i][0], vertex_parent_edge[i][1]
            q[a] += 0.5 * q[i]
            q[b] += 0.5 * q[i]
            q[i] *= 0.0


# ------------------------------------------------------------ rebuild stages
@ti.func
def _list_active_and_used(element: tpl, tet_active: tpl, tet_level: tpl, tet_nodes: tpl, vertex_used: tpl,
                          vertex_hanging: tpl, vertex_mass: tpl, active_list: tpl, level_active_count: tpl,
                          counts: tpl):
    # Serial on purpose: the active list in index order makes every later sum (forces,
    # masses) run in the same order, so runs repeat bitwise.
    for i in range(vertex_used.shape[0]):
        vertex_used[i] = 0
        vertex_hanging[i] = 0
        vertex_mass[i] = 0.0
    for L in range(level_active_count.shape[0]):
        level_active_count[L] = 0
    counts[Count.ACTIVE] = 0
    counts[Count.FINEST_LEVEL] = 0
    counts[Count.COARSEST_LEVEL] = level_active_count.shape[0] - 1
    ti.loop_config(serialize=True)
    for t in range(tet_active.shape[0]):
        if tet_active[t]:
            k = counts[Count.ACTIVE]
            counts[Count.ACTIVE] = k + 1
            active_list[k] = t
            level = tet_level[t]
            level_active_count[level] += 1
            counts[Count.FINEST_LEVEL] = ti.max(counts[Count.FINEST_LEVEL], level)
            counts[Count.COARSEST_LEVEL] = ti.min(counts[Count.COARSEST_LEVEL], level)
            for j in ti.static(range(element.node_count)):
                vertex_used[tet_nodes[t][j]] = 1


@ti.func
def _list_vertex_nodes(element: tpl, tet_nodes: tpl, active_list: tpl, counts: tpl, vertex_node_start: tpl,
                       vertex_nodes: tpl):
    """For every vertex, the nodes of active tets that sit on it (a CSR list), in slot order."""
    per = ti.static(element.node_count)
    n = vertex_node_start.shape[0] - 1
    for i in range(n + 1):
        vertex_node_start[i] = 0
    for k in range(counts[Count.ACTIVE]):
        for j in ti.static(range(per)):
            ti.atomic_add(vertex_node_start[tet_nodes[active_list[k]][j] + 1], 1)
    ti.loop_config(serialize=True)
    for i in range(n):  # prefix sum
        vertex_node_start[i + 1] += vertex_node_start[i]
    ti.loop_config(serialize=True)
    for k in range(counts[Count.ACTIVE]):  # fill in slot order: deterministic
        for j in ti.static(range(per)):
            i = tet_nodes[active_list[k]][j]
            vertex_nodes[vertex_node_start[i]] = per * k + j
            vertex_node_start[i] += 1
    ti.loop_config(serialize=True)
    for r in range(n):  # the fill advanced every start to the next vertex's: shift back
        i = n - 1 - r
        vertex_node_start[i + 1] = vertex_node_start[i]
    vertex_node_start[0] = 0


@ti.func
def _mark_covered(tet_active: tpl, tet_parent: tpl, tet_covered: tpl):
    for t in range(tet_covered.shape[0]):
        covered = 0
        p = tet_parent[t]
        while p >= 0:
            if tet_active[p]:
                covered = 1
            p = tet_parent[p]
        tet_covered[t] = covered


@ti.func
def _mark_hanging(element: tpl, tet_covered: tpl, tet_active: tpl, tet_parent: tpl, tet_level: tpl, tet_nodes: tpl,
                  vertex_level: tpl, vertex_used: tpl, vertex_hanging: tpl):
    # A used vertex hangs when it lies on an active coarser tet without being one of its
    # nodes; then some covered tet (inside that coarser tet) has it as a node: the covered
    # tet's corners of its own level, and the edge nodes of elements that have them (one level
    # finer than the tet). A corner of its own level is the parent's edge node, not hanging,
    # when the parent itself is the active tet and has edge nodes.
    for t in range(tet_covered.shape[0]):
        if tet_covered[t]:
            own_level_corners_hang = 1
            if ti.static(element.node_count > 4):
                own_level_corners_hang = 1 - tet_active[tet_parent[t]]
            for j in ti.static(range(4)):
                i = tet_nodes[t][j]
                if vertex_level[i] == tet_level[t] and vertex_used[i] and own_level_corners_hang:
                    vertex_hanging[i] = 1
            for j in ti.static(range(4, element.node_count)):
                i = tet_nodes[t][j]
                if vertex_used[i]:
                    vertex_hanging[i] = 1


@ti.func
def _hanging_endpoints(element: tpl, level_vertex_start: tpl, vertex_parent_edge: tpl, vertex_used: tpl,
                       vertex_hanging: tpl):
    # Corner-only elements: the ends of a hanging vertex's parent edge must be known too; an
    # end no active tet uses lies on the same coarse face, so it hangs as well. Finest first,
    # so chains resolve in one pass. (With edge nodes the masters are always nodes of active
    # tets or hanging themselves: the fine side covers the coarse face.)
    if ti.static(element.node_count == 4):
        ti.loop_config(serialize=True)
        for L_rev in range(level_vertex_start.shape[0] - 2):
            L = level_vertex_start.shape[0] - 2 - L_rev
            for i in range(level_vertex_start[L], level_vertex_start[L + 1]):
                if vertex_hanging[i]:
                    for j in ti.static(range(2)):
                        e = vertex_parent_edge[i][j]
                        if not vertex_used[e]:
                            vertex_hanging[e] = 1


@ti.func
def _list_vertices(vertex_used: tpl, vertex_hanging: tpl, vertex_fixed: tpl, vertex_level: tpl,
                   level_vertex_start: tpl, needed_list: tpl, free_list: tpl, hanging_list: tpl, hanging_count: tpl,
                   counts: tpl):
    counts[Count.NEEDED] = 0
    counts[Count.FREE] = 0
    for L in range(hanging_count.shape[0]):
        hanging_count[L] = 0
    ti.loop_config(serialize=True)  # lists in index order: the hanging gathers then repeat bitwise
    for i in range(vertex_used.shape[0]):
        if vertex_used[i] or vertex_hanging[i]:
            k = counts[Count.NEEDED]
            counts[Count.NEEDED] = k + 1
            needed_list[k] = i
        if vertex_hanging[i]:
            L = vertex_level[i]
            k = hanging_count[L]
            hanging_count[L] = k + 1
            hanging_list[level_vertex_start[L] + k] = i
        elif vertex_used[i] and not vertex_fixed[i]:
            k = counts[Count.FREE]
            counts[Count.FREE] = k + 1
            free_list[k] = i


@ti.func
def _lump_masses(element: tpl, tet_mass: tpl, active_list: tpl, needed_list: tpl, counts: tpl,
                 vertex_node_start: tpl, vertex_nodes: tpl, vertex_mass: tpl):
    """Lumped mass: each active tet's rho V shared among its nodes by the element's fractions."""
    per = ti.static(element.node_count)
    for n in range(counts[Count.NEEDED]):
        i = needed_list[n]
        mass = 0.0
        for e in range(vertex_node_start[i], vertex_node_start[i + 1]):
            entry = vertex_nodes[e]
            mass += element.mass_fraction(entry % per) * tet_mass[active_list[entry // per]]
        vertex_mass[i] = mass


@ti.func
def rebuild_stages(element: tpl, tet_active: tpl, tet_level: tpl, tet_parent: tpl, tet_nodes: tpl, tet_mass: tpl,
                   tet_covered: tpl, vertex_level: tpl, vertex_fixed: tpl, vertex_parent_edge: tpl,
                   vertex_master: tpl, vertex_master_weight: tpl, level_vertex_start: tpl, vertex_used: tpl,
                   vertex_hanging: tpl, vertex_mass: tpl, active_list: tpl, level_active_count: tpl, counts: tpl,
                   vertex_node_start: tpl, vertex_nodes: tpl, needed_list: tpl, free_list: tpl, hanging_list: tpl,
                   hanging_count: tpl, x: tpl, v: tpl):
    """Active list, used/hanging vertices, vertex lists and lumped masses, then the hanging
    vertices put on their masters."""
    _list_active_and_used(element, tet_active, tet_level, tet_nodes, vertex_used, vertex_hanging, vertex_mass,
                          active_list, level_active_count, counts)
    _list_vertex_nodes(element, tet_nodes, active_list, counts, vertex_node_start, vertex_nodes)
    _mark_covered(tet_active, tet_parent, tet_covered)
    _mark_hanging(element, tet_covered, tet_active, tet_parent, tet_level, tet_nodes, vertex_level, vertex_used,
                  vertex_hanging)
    _hanging_endpoints(element, level_vertex_start, vertex_parent_edge, vertex_used, vertex_hanging)
    _list_vertices(vertex_used, vertex_hanging, vertex_fixed, vertex_level, level_vertex_start, needed_list,
                   free_list, hanging_list, hanging_count, counts)
    _lump_masses(element, tet_mass, active_list, needed_list, counts, vertex_node_start, vertex_nodes, vertex_mass)
    gather_to_parent_edges(vertex_mass, hanging_list, hanging_count, level_vertex_start, vertex_parent_edge)
    resolve_hanging(x, v, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.func
def counts_vector(counts: tpl):
    return ti.Vector([counts[c] for c in ti.static(range(COUNT_SLOTS))])


# ------------------------------------------------------------ kernels
@ti.kernel
def rebuild(serial: ti.template(), element: ti.template(), tet_active: nd, tet_level: nd, tet_parent: nd,
            tet_nodes: nd, tet_mass: nd, tet_covered: nd, vertex_level: nd, vertex_fixed: nd,
            vertex_parent_edge: nd, vertex_master: nd, vertex_master_weight: nd, level_vertex_start: nd,
            vertex_used: nd, vertex_hanging: nd, vertex_mass: nd, active_list: nd, level_active_count: nd,
            counts: nd, vertex_node_start: nd, vertex_nodes: nd, needed_list: nd, free_list: nd, hanging_list: nd,
            hanging_count: nd, x: nd, v: nd) -> ti.types.vector(COUNT_SLOTS, ti.i32):
    """The active set from tet_active, in one launch; returns the counts (Count slots).
    serial: on one thread (the CPU: each loop handed to the thread pool costs more than its work)."""
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for _ in range(1):
            rebuild_stages(element, tet_active, tet_level, tet_parent, tet_nodes, tet_mass, tet_covered, vertex_level,
                           vertex_fixed, vertex_parent_edge, vertex_master, vertex_master_weight, level_vertex_start,
                           vertex_used, vertex_hanging, vertex_mass, active_list, level_active_count, counts,
                           vertex_node_start, vertex_nodes, needed_list, free_list, hanging_list, hanging_count, x, v)
    else:
        rebuild_stages(element, tet_active, tet_level, tet_parent, tet_nodes, tet_mass, tet_covered, vertex_level,
                       vertex_fixed, vertex_parent_edge, vertex_master, vertex_master_weight, level_vertex_start,
                       vertex_used, vertex_hanging, vertex_mass, active_list, level_active_count, counts,
                       vertex_node_start, vertex_nodes, needed_list, free_list, hanging_list, hanging_count, x, v)
    return counts_vector(counts)


@ti.kernel
def resolve_hanging_kernel(x: nd, v: nd, hanging_list: nd, hanging_count: nd, level_vertex_start: nd,
                           vertex_master: nd, vertex_master_weight: nd):
    resolve_hanging(x, v, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.kernel
def gather_to_masters_kernel(f: nd, hanging_list: nd, hanging_count: nd, level_vertex_start: nd, vertex_master: nd,
                             vertex_master_weight: nd):
    gather_to_masters(f, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)
