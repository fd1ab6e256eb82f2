"""The active set (DESIGN.md 6.1, 6.2): which tets are active, which vertices they use, which
vertices hang, the compact lists a step loops over, and the lumped masses.

Everything is rebuilt in one kernel after a switch; a step then costs O(active).
"""
from enum import IntEnum

import taichi as ti


class Count(IntEnum):
    """Slots of ActiveSet.counts (one small field, read in one go)."""
    ACTIVE = 0          # active tets
    NEEDED = 1          # vertices whose positions are maintained: used or hanging
    FREE = 2            # degrees of freedom that move: used, not hanging, not fixed
    FINEST_LEVEL = 3    # finest level with an active tet


@ti.data_oriented
class ActiveSet:
    """Lists and flags derived from state.tet_active; ``rebuild`` makes them consistent.

    Per tet: tet_covered (a strict ancestor is active). Per vertex: vertex_used (a node of
    an active tet), vertex_hanging (constrained to its parent edge), vertex_mass (lumped
    mass of the active set, kg, hanging shares passed to the masters). Lists in index
    order: active_list (tets), needed_list, free_list, hanging_list (per level L from
    model.level_vertex_start[L], hanging_count[L] long). vertex_node_start/vertex_nodes:
    a CSR of the (active slot k, node j) pairs on each vertex, entries k * node_count + j,
    so sums per vertex are gathered without float atomics and in a fixed order.
    """

    def __init__(self, model, state, element):
        self.model, self.state, self.element = model, state, element
        T, N, L = model.tet_count, model.vertex_count, model.vertex_level_count
        self.tet_covered = ti.field(ti.i32, T)
        self.vertex_used = ti.field(ti.i32, N)
        self.vertex_hanging = ti.field(ti.i32, N)
        self.vertex_mass = ti.field(float, N)
        self.active_list = ti.field(ti.i32, T)
        self.vertex_node_start = ti.field(ti.i32, N + 1)
        self.vertex_nodes = ti.field(ti.i32, self.element.node_count * T)
        self.needed_list = ti.field(ti.i32, N)
        self.free_list = ti.field(ti.i32, N)
        self.hanging_list = ti.field(ti.i32, N)
        self.hanging_count = ti.field(ti.i32, L)                      # per vertex level
        self.level_active_count = ti.field(ti.i32, model.level_count)  # per tet level
        self.counts = ti.field(ti.i32, len(Count))
        self.rebuild_count = 0   # how many times the set was rebuilt (reset and switches)
        # On the CPU the rebuild (and a switch's apply) runs on one thread: each of its loops handed
        # to the thread pool cost 0.1-0.2 ms here, more than its work (the results are the same)
        self.serial_rebuild = ti.lang.impl.current_cfg().arch == ti.cpu

    def rebuild(self):
        """Active list, used/hanging vertices, vertex lists and lumped masses (DESIGN 6.1, 6.2), in
        one launch; returns the counts (Count slots) as the kernel's value, with no field read."""
        self.rebuild_count += 1
        return self.rebuild_kernel()

    @ti.kernel
    def rebuild_kernel(self) -> ti.types.vector(len(Count), ti.i32):
        if ti.static(self.serial_rebuild):   # see serial_rebuild
            ti.loop_config(serialize=True)
            for _ in range(1):
                self.rebuild_stages()
        else:
            self.rebuild_stages()
        return self.counts_vector()

    @ti.func
    def rebuild_stages(self):
        self._list_active_and_used()
        self._list_vertex_nodes()
        self._mark_covered()
        self._mark_hanging()
        self._hanging_endpoints()
        self._list_vertices()
        self._lump_masses()
        self.gather_to_parent_edges(self.vertex_mass)
        self.resolve_hanging()

    @ti.func
    def counts_vector(self):
        return ti.Vector([self.counts[c] for c in ti.static(range(len(Count)))])

    # ------------------------------------------------------------ rebuild stages
    @ti.func
    def _list_active_and_used(self):
        # Serial on purpose: the active list in index order makes every later sum
        # (forces, masses) run in the same order, so runs repeat bitwise.
        active = ti.static(self.state.tet_active)
        for i in range(self.vertex_used.shape[0]):
            self.vertex_used[i] = 0
            self.vertex_hanging[i] = 0
            self.vertex_mass[i] = 0.0
        for L in range(self.level_active_count.shape[0]):
            self.level_active_count[L] = 0
        self.counts[Count.ACTIVE] = 0
        self.counts[Count.FINEST_LEVEL] = 0
        ti.loop_config(serialize=True)
        for t in range(active.shape[0]):
            if active[t]:
                k = self.counts[Count.ACTIVE]
                self.counts[Count.ACTIVE] = k + 1
                self.active_list[k] = t
                self.level_active_count[self.model.tet_level[t]] += 1
                self.counts[Count.FINEST_LEVEL] = ti.max(self.counts[Count.FINEST_LEVEL], self.model.tet_level[t])
                for j in ti.static(range(self.element.node_count)):
                    self.vertex_used[self.element.tet_nodes[t][j]] = 1

    @ti.func
    def _list_vertex_nodes(self):
        """For every vertex, the nodes of active tets that sit on it (a CSR list)."""
        nodes, per = ti.static(self.element.tet_nodes, self.element.node_count)
        n = self.vertex_used.shape[0]
        for i in range(n + 1):
            self.vertex_node_start[i] = 0
        for k in range(self.counts[Count.ACTIVE]):
            for j in ti.static(range(per)):
                ti.atomic_add(self.vertex_node_start[nodes[self.active_list[k]][j] + 1], 1)
        ti.loop_config(serialize=True)
        for i in range(n):  # prefix sum
            self.vertex_node_start[i + 1] += self.vertex_node_start[i]
        ti.loop_config(serialize=True)
        for k in range(self.counts[Count.ACTIVE]):  # fill in slot order: deterministic
            for j in ti.static(range(per)):
                i = nodes[self.active_list[k]][j]
                self.vertex_nodes[self.vertex_node_start[i]] = per * k + j
                self.vertex_node_start[i] += 1
        ti.loop_config(serialize=True)
        for r in range(n):  # the fill advanced every start to the next vertex's: shift back
            i = n - 1 - r
            self.vertex_node_start[i + 1] = self.vertex_node_start[i]
        self.vertex_node_start[0] = 0

    @ti.func
    def _mark_covered(self):
        active = ti.static(self.state.tet_active)
        for t in range(self.tet_covered.shape[0]):
            covered = 0
            p = self.model.tet_parent[t]
            while p >= 0:
                if active[p]:
                    covered = 1
                p = self.model.tet_parent[p]
            self.tet_covered[t] = covered

    @ti.func
    def _mark_hanging(self):
        # A used vertex is hanging when it lies on an active coarser tet without being one
        # of its nodes; then some covered tet (inside that coarser tet) has it as a node.
        # Linear: the covered tet's corners of its own level. Quadratic: its edge nodes
        # (one level finer than the tet), and its corners of its own level unless its
        # parent is the active tet (they are that parent's edge nodes).
        model = self.model
        for t in range(self.tet_covered.shape[0]):
            if self.tet_covered[t]:
                own_level_corners_hang = 1
                if ti.static(self.element.node_count == 10):
                    own_level_corners_hang = 1 - self.state.tet_active[model.tet_parent[t]]
                for j in ti.static(range(4)):
                    i = model.tet_vertices[t][j]
                    if model.vertex_level[i] == model.tet_level[t] and self.vertex_used[i] and own_level_corners_hang:
                        self.vertex_hanging[i] = 1
                if ti.static(self.element.node_count == 10):
                    for j in ti.static(range(4, 10)):
                        i = self.element.tet_nodes[t][j]
                        if self.vertex_used[i]:
                            self.vertex_hanging[i] = 1

    @ti.func
    def _hanging_endpoints(self):
        # Linear: the endpoints of a hanging vertex's parent edge must be known too; an
        # endpoint that no active tet uses lies on the same coarse face, so it hangs as well.
        # Finest first, so chains resolve within one pass. (Quadratic masters are always
        # nodes of active tets or hanging themselves: the fine side covers the coarse face.)
        for L_rev in ti.static(range(self.model.level_count - 1 if not self.model.quadratic else 0)):
            L = self.model.level_count - 1 - L_rev
            for i in range(self.model.level_vertex_start[L], self.model.level_vertex_start[L + 1]):
                if self.vertex_hanging[i]:
                    for j in ti.static(range(2)):
                        e = self.model.vertex_parent_edge[i][j]
                        if not self.vertex_used[e]:
                            self.vertex_hanging[e] = 1

    @ti.func
    def _list_vertices(self):
        self.counts[Count.NEEDED] = 0
        self.counts[Count.FREE] = 0
        for L in range(self.hanging_count.shape[0]):
            self.hanging_count[L] = 0
        ti.loop_config(serialize=True)  # lists in index order: the hanging gathers then repeat bitwise
        for i in range(self.vertex_used.shape[0]):
            if self.vertex_used[i] or self.vertex_hanging[i]:
                k = ti.atomic_add(self.counts[Count.NEEDED], 1)
                self.needed_list[k] = i
            if self.vertex_hanging[i]:
                L = self.model.vertex_level[i]
                k = ti.atomic_add(self.hanging_count[L], 1)
                self.hanging_list[self.model.level_vertex_start[L] + k] = i
            elif self.vertex_used[i] and not self.model.vertex_fixed[i]:
                k = ti.atomic_add(self.counts[Count.FREE], 1)
                self.free_list[k] = i

    @ti.func
    def _lump_masses(self):
        """Lumped mass: each active tet's rho V shared among its nodes by the element's fractions."""
        per = ti.static(self.element.node_count)
        for n in range(self.counts[Count.NEEDED]):
            i = self.needed_list[n]
            mass = 0.0
            for e in range(self.vertex_node_start[i], self.vertex_node_start[i + 1]):
                entry = self.vertex_nodes[e]
                mass += self.element.mass_fraction(entry % per) * self.model.tet_mass[self.active_list[entry // per]]
            self.vertex_mass[i] = mass

    # ------------------------------------------------------------ loops over the lists
    @ti.func
    def sum_over_nodes(self, i, node_values: ti.template()):
        """Sum of node_values[k, j] over the (active slot k, node j) pairs on vertex i."""
        per = ti.static(self.element.node_count)
        total = ti.Vector.zero(float, 3)
        for e in range(self.vertex_node_start[i], self.vertex_node_start[i + 1]):
            total += node_values[self.vertex_nodes[e] // per, self.vertex_nodes[e] % per]
        return total

    # ------------------------------------------------------------ hanging vertices (DESIGN 6.2)
    @ti.func
    def parent_edge_midpoint(self, i, q: ti.template()):
        """The value of q at vertex i interpolated from its parent edge (a midpoint)."""
        e = self.model.vertex_parent_edge[i]
        return 0.5 * (q[e[0]] + q[e[1]])

    @ti.func
    def constrained_value(self, i, q: ti.template()):
        """The value of q at a hanging vertex i from its masters: the parent edge's midpoint
        (linear), the coarse element's quadratic trace (quadratic, DESIGN 6.2)."""
        if ti.static(self.model.quadratic):
            masters, weights = self.model.vertex_master[i], self.model.vertex_master_weight[i]
            value = ti.Vector.zero(float, 3)
            for j in ti.static(range(10)):
                value += weights[j] * q[masters[j]]
            return value
        else:
            return self.parent_edge_midpoint(i, q)

    @ti.func
    def resolve_hanging(self):
        """Hanging positions and velocities from their masters, coarse to fine (a master may
        hang itself; its masters are coarser, so chains compose)."""
        x, v = ti.static(self.state.x, self.state.v)
        for L in ti.static(range(1, self.model.vertex_level_count)):
            # Serial: hanging vertices are few, and waking the CPU thread pool for each
            # level's loop costs ~0.1 ms here, more than the work.
            ti.loop_config(serialize=True)
            for k in range(self.hanging_count[L]):
                i = self.hanging_list[self.model.level_vertex_start[L] + k]
                x[i] = self.constrained_value(i, x)
                v[i] = self.constrained_value(i, v)

    @ti.kernel
    def resolve_hanging_kernel(self):
        self.resolve_hanging()

    @ti.func
    def gather_to_masters(self, q: ti.template()):
        """Pass forces on hanging vertices to their masters with the constraint's weights (its
        transpose), fine to coarse."""
        if ti.static(self.model.quadratic):
            for L_rev in ti.static(range(self.model.vertex_level_count - 1)):
                L = self.model.vertex_level_count - 1 - L_rev
                ti.loop_config(serialize=True)  # masters are shared; serial keeps sums repeatable
                for k in range(self.hanging_count[L]):
                    i = self.hanging_list[self.model.level_vertex_start[L] + k]
                    masters, weights = self.model.vertex_master[i], self.model.vertex_master_weight[i]
                    for j in ti.static(range(10)):
                        q[masters[j]] += weights[j] * q[i]
                    q[i] *= 0.0
        else:
            self.gather_to_parent_edges(q)

    @ti.func
    def gather_to_parent_edges(self, q: ti.template()):
        """Pass what landed on hanging vertices to their parent edge's ends, half each, fine to
        coarse: the forces of linear elements, and the lumped masses of both orders (weights
        that are non-negative and sum to 1, so mass and linear momentum are kept)."""
        for L_rev in ti.static(range(self.model.vertex_level_count - 1)):
            L = self.model.vertex_level_count - 1 - L_rev
            ti.loop_config(serialize=True)  # hanging vertices share edge ends; serial keeps sums repeatable
            for k in range(self.hanging_count[L]):
                i = self.hanging_list[self.model.level_vertex_start[L] + k]
                a, b = self.model.vertex_parent_edge[i][0], self.model.vertex_parent_edge[i][1]
                q[a] += 0.5 * q[i]
                q[b] += 0.5 * q[i]
                q[i] *= 0.0

    @ti.kernel
    def gather_to_masters_kernel(self, q: ti.template()):
        self.gather_to_masters(q)
