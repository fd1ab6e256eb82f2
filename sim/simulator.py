"""The run time: Taichi fields over every level of the tree and one pipeline of kernels.

Static data (the Model part: rest shapes, constants, the tree) and changing
data (the State part: positions, velocities, active set, hanging vertices) live
in flat fields over all levels; Python only sequences kernels (DESIGN.md 6.4).

A step:  switch levels (adaptive) -> element forces over the active tets -> pass
hanging forces back -> integrate the free vertices -> resolve hanging vertices.
"""
from dataclasses import dataclass

import numpy as np
import taichi as ti

from sim.elements import (deformation_gradient, green_strain, stable_pk1, strain_voigt,
                          viscous_pk2)


@dataclass
class Constants:
    """Deduplicated per-tet constants: tet_constants (T,) indexes rows of the tables.

    C, D: (K, 6, 6) Voigt stiffness (Pa) and viscosity (Pa s); lower, upper: (K, 6)
    admissible Green strain range (the level selection condition, paper 4.1).
    """
    tet_constants: np.ndarray
    C: np.ndarray
    D: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @staticmethod
    def from_per_tet(C, D, lower, upper):
        rows = np.concatenate([C.reshape(len(C), -1), D.reshape(len(D), -1), lower, upper], axis=1)
        _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        return Constants(inverse.astype(np.int32).reshape(-1), C[first], D[first], lower[first], upper[first])


@dataclass
class SwitchingOptions:
    """Run-time level switching (paper 5, DESIGN.md 6.3); see sim.scene.Levels for meanings."""
    max_level: int
    hysteresis: float = 0.7
    coarsen_tol: float = 0.25
    recovery_tol: float | None = None
    recovery_floor: float = 1e-3


# A strain range wider than this counts as unbounded (the finest level has no condition).
UNBOUNDED = 1e30


@ti.data_oriented
class Simulator:
    """All levels of one body in Taichi fields, stepped by kernels.

    tree: hierarchy.tree.Hierarchy; constants: Constants; tet_density: (T,) kg/m^3;
    fixed: (N,) bool; gravity (3,) m/s^2; damping: mass-proportional, 1/s;
    ground_height: m or None; ground_friction in [0, 1].
    """

    def __init__(self, tree, constants, tet_density, fixed, gravity=(0.0, -9.81, 0.0), damping=0.0,
                 ground_height=None, ground_friction=0.5, initial_velocity=(0.0, 0.0, 0.0)):
        self.tree = tree
        self.level_count = tree.level_count
        T, N, K = tree.tet_count, tree.vertex_count, len(constants.C)
        self.damping = float(damping)
        self.has_ground = ground_height is not None
        self.ground_height = float(ground_height) if self.has_ground else 0.0
        self.ground_friction = float(ground_friction)
        self.initial_velocity = np.asarray(initial_velocity, dtype=np.float64)

        # ---- model: what never changes
        self.tet_vertices = ti.Vector.field(4, ti.i32, T)       # vertex indices, positively oriented
        self.tet_level = ti.field(ti.i32, T)
        self.tet_parent = ti.field(ti.i32, T)                    # -1 at level 0
        self.tet_first_child = ti.field(ti.i32, T)               # -1 at the finest level
        self.tet_rest_volume = ti.field(float, T)                # m^3
        self.tet_Dm_inv = ti.Matrix.field(3, 3, float, T)        # 1/m
        self.tet_mass = ti.field(float, T)                       # kg, rho V
        self.tet_constants = ti.field(ti.i32, T)                 # row of the constants tables
        self.constants_C = ti.Matrix.field(6, 6, float, K)       # Pa
        self.constants_D = ti.Matrix.field(6, 6, float, K)       # Pa s
        self.constants_lower = ti.Vector.field(6, float, K)      # admissible Green strain, Voigt
        self.constants_upper = ti.Vector.field(6, float, K)
        self.constants_stiffness = ti.field(float, K)            # Pa, largest eigenvalue of C
        self.vertex_rest = ti.Vector.field(3, float, N)          # m
        self.vertex_parent_edge = ti.Vector.field(2, ti.i32, N)  # -1 at level 0
        self.vertex_level = ti.field(ti.i32, N)
        self.vertex_fixed = ti.field(ti.i32, N)
        self.level_vertex_start = ti.field(ti.i32, self.level_count + 1)

        # ---- state: what a step changes
        self.x = ti.Vector.field(3, float, N)                    # positions, m
        self.v = ti.Vector.field(3, float, N)                    # velocities, m/s
        self.f = ti.Vector.field(3, float, N)                    # forces, N
        self.vertex_mass = ti.field(float, N)                    # lumped mass of the active set, kg
        self.tet_strain = ti.Vector.field(6, float, T)           # Green strain of active tets, Voigt
        self.tet_active = ti.field(ti.i32, T)
        self.tet_covered = ti.field(ti.i32, T)                   # a strict ancestor is active
        self.tet_switch = ti.field(ti.i32, T)                    # 1 refine, 2 coarsen into this tet
        self.vertex_used = ti.field(ti.i32, N)                   # a vertex of some active tet
        self.vertex_hanging = ti.field(ti.i32, N)                # constrained to its parent edge (DESIGN 6.2)
        self.active_list = ti.field(ti.i32, T)                   # active tets in index order
        self.corner_force = ti.Vector.field(3, float, (T, 4))    # force on corner j of active slot k, N
        self.vertex_corner_start = ti.field(ti.i32, N + 1)       # CSR: the (slot, corner) pairs of each vertex
        self.vertex_corners = ti.field(ti.i32, 4 * T)            # entries 4 k + j
        self.needed_list = ti.field(ti.i32, N)                   # used or hanging vertices
        self.free_list = ti.field(ti.i32, N)                     # degrees of freedom that move
        self.hanging_list = ti.field(ti.i32, N)                  # by level: level L from level_vertex_start[L]
        self.hanging_count = ti.field(ti.i32, self.level_count)
        self.level_active_count = ti.field(ti.i32, self.level_count)
        self.counts = ti.field(ti.i32, 4)                        # active, needed, free, finest active level
        self.switch_counts = ti.field(ti.i32, 2)                 # refinements, coarsenings
        self.node_strain = ti.Vector.field(6, float, N)          # recovered nodal strain (DESIGN 6.3)
        self.node_weight = ti.field(float, N)
        self.strain_scale = ti.field(float, ())                  # largest |strain component| of the active set
        self.energy = ti.field(float, ())
        self.gravity = ti.Vector.field(3, float, ())             # m/s^2
        self.gravity[None] = list(gravity)

        self.real_dtype = np.float64 if ti.lang.impl.get_runtime().default_fp == ti.f64 else np.float32
        self._upload(tree, constants, tet_density, fixed)

    # ------------------------------------------------------------ set-up
    def _upload(self, tree, constants, tet_density, fixed):
        as_real = lambda a: np.ascontiguousarray(a, dtype=self.real_dtype)  # noqa: E731  (the fields' float type)
        self.tet_vertices.from_numpy(tree.tet_vertices)
        self.tet_level.from_numpy(tree.tet_level)
        self.tet_parent.from_numpy(tree.tet_parent)
        self.tet_first_child.from_numpy(tree.tet_first_child)
        self.tet_rest_volume.from_numpy(as_real(tree.tet_rest_volume))
        self.tet_Dm_inv.from_numpy(as_real(tree.tet_Dm_inv))
        self.tet_mass.from_numpy(as_real(tet_density * tree.tet_rest_volume))
        self.tet_constants.from_numpy(constants.tet_constants)
        self.constants_C.from_numpy(as_real(constants.C))
        self.constants_D.from_numpy(as_real(constants.D))
        self.constants_lower.from_numpy(as_real(np.maximum(constants.lower, -UNBOUNDED)))
        self.constants_upper.from_numpy(as_real(np.minimum(constants.upper, UNBOUNDED)))
        self.constants_stiffness.from_numpy(as_real(np.linalg.eigvalsh(constants.C).max(axis=1)))
        self.vertex_rest.from_numpy(as_real(tree.vertex_rest))
        self.vertex_parent_edge.from_numpy(tree.vertex_parent_edge)
        self.vertex_level.from_numpy(tree.vertex_level)
        self.vertex_fixed.from_numpy(np.asarray(fixed, dtype=np.int32))
        self.level_vertex_start.from_numpy(tree.level_vertex_start)

    def reset(self, level):
        """Rest shape, initial velocity, every tet of ``level`` active."""
        self.x.copy_from(self.vertex_rest)
        free = 1.0 - self.vertex_fixed.to_numpy()[:, None]
        self.v.from_numpy((free * self.initial_velocity[None, :]).astype(self.real_dtype))
        self.activate_level(level)
        self.rebuild()

    @ti.kernel
    def activate_level(self, level: ti.i32):
        for t in self.tet_active:
            self.tet_active[t] = 1 if self.tet_level[t] == level else 0

    def set_active(self, active):
        """Activate an arbitrary cut of the tree, (T,) bool (tests and tools)."""
        self.tet_active.from_numpy(np.asarray(active, dtype=np.int32))
        self.rebuild()

    # ------------------------------------------------------------ the active set
    def rebuild(self):
        """Active list, used/hanging vertices, vertex lists and lumped masses (DESIGN 6.1, 6.2)."""
        self._list_active_and_used()
        self._list_vertex_corners()
        self._mark_covered()
        self._mark_hanging()
        self._hanging_endpoints()
        self._list_vertices()
        self._lump_masses()
        self.gather_to_parents(self.vertex_mass)
        self.resolve_hanging()

    @ti.kernel
    def _list_active_and_used(self):
        # Serial on purpose: the active list in index order makes every later sum
        # (forces, masses) run in the same order, so runs repeat bitwise.
        for i in self.vertex_used:
            self.vertex_used[i] = 0
            self.vertex_hanging[i] = 0
            self.vertex_mass[i] = 0.0
        for L in self.level_active_count:
            self.level_active_count[L] = 0
        self.counts[0] = 0
        self.counts[3] = 0
        ti.loop_config(serialize=True)
        for t in range(self.tet_active.shape[0]):
            if self.tet_active[t]:
                k = self.counts[0]
                self.counts[0] = k + 1
                self.active_list[k] = t
                self.level_active_count[self.tet_level[t]] += 1
                self.counts[3] = ti.max(self.counts[3], self.tet_level[t])
                for j in ti.static(range(4)):
                    self.vertex_used[self.tet_vertices[t][j]] = 1

    @ti.kernel
    def _list_vertex_corners(self):
        """For every vertex, the corners of active tets that sit on it (a CSR list), so
        forces, masses and nodal strains are gathered per vertex without float atomics."""
        n = self.vertex_used.shape[0]
        for i in range(n + 1):
            self.vertex_corner_start[i] = 0
        for k in range(self.counts[0]):
            for j in ti.static(range(4)):
                ti.atomic_add(self.vertex_corner_start[self.tet_vertices[self.active_list[k]][j] + 1], 1)
        ti.loop_config(serialize=True)
        for i in range(n):  # prefix sum
            self.vertex_corner_start[i + 1] += self.vertex_corner_start[i]
        ti.loop_config(serialize=True)
        for k in range(self.counts[0]):  # fill in slot order: deterministic
            for j in ti.static(range(4)):
                i = self.tet_vertices[self.active_list[k]][j]
                self.vertex_corners[self.vertex_corner_start[i]] = 4 * k + j
                self.vertex_corner_start[i] += 1
        ti.loop_config(serialize=True)
        for r in range(n):  # the fill advanced every start to the next vertex's: shift back
            i = n - 1 - r
            self.vertex_corner_start[i + 1] = self.vertex_corner_start[i]
        self.vertex_corner_start[0] = 0

    @ti.kernel
    def _mark_covered(self):
        for t in self.tet_covered:
            covered = 0
            p = self.tet_parent[t]
            while p >= 0:
                if self.tet_active[p]:
                    covered = 1
                p = self.tet_parent[p]
            self.tet_covered[t] = covered

    @ti.kernel
    def _mark_hanging(self):
        # A used vertex is hanging when it lies on an active coarser tet without being
        # one of its vertices; then some tet of the vertex's own level that has it as a
        # vertex lies inside that coarser tet, i.e. is covered.
        for t in self.tet_covered:
            if self.tet_covered[t]:
                for j in ti.static(range(4)):
                    i = self.tet_vertices[t][j]
                    if self.vertex_level[i] == self.tet_level[t] and self.vertex_used[i]:
                        self.vertex_hanging[i] = 1

    @ti.kernel
    def _hanging_endpoints(self):
        # The endpoints of a hanging vertex's parent edge must be known too; an endpoint
        # that no active tet uses lies on the same coarse face, so it hangs as well.
        # Finest first, so chains resolve within one pass.
        for L_rev in ti.static(range(self.level_count - 1)):
            L = self.level_count - 1 - L_rev
            for i in range(self.level_vertex_start[L], self.level_vertex_start[L + 1]):
                if self.vertex_hanging[i]:
                    for j in ti.static(range(2)):
                        e = self.vertex_parent_edge[i][j]
                        if not self.vertex_used[e]:
                            self.vertex_hanging[e] = 1

    @ti.kernel
    def _list_vertices(self):
        self.counts[1] = 0
        self.counts[2] = 0
        for L in self.hanging_count:
            self.hanging_count[L] = 0
        ti.loop_config(serialize=True)  # lists in index order: the hanging gathers then repeat bitwise
        for i in range(self.vertex_used.shape[0]):
            if self.vertex_used[i] or self.vertex_hanging[i]:
                k = ti.atomic_add(self.counts[1], 1)
                self.needed_list[k] = i
            if self.vertex_hanging[i]:
                L = self.vertex_level[i]
                k = ti.atomic_add(self.hanging_count[L], 1)
                self.hanging_list[self.level_vertex_start[L] + k] = i
            elif self.vertex_used[i] and not self.vertex_fixed[i]:
                k = ti.atomic_add(self.counts[2], 1)
                self.free_list[k] = i

    @ti.kernel
    def _lump_masses(self):
        """Lumped mass: a quarter of each active tet's rho V on each of its corners."""
        for n in range(self.counts[1]):
            i = self.needed_list[n]
            m = 0.0
            for e in range(self.vertex_corner_start[i], self.vertex_corner_start[i + 1]):
                m += 0.25 * self.tet_mass[self.active_list[self.vertex_corners[e] // 4]]
            self.vertex_mass[i] = m

    # ------------------------------------------------------------ hanging vertices
    @ti.kernel
    def resolve_hanging(self):
        self._resolve_hanging()

    @ti.func
    def _resolve_hanging(self):
        """Hanging positions and velocities = midpoint of the parent edge, coarse to fine."""
        for L in ti.static(range(1, self.level_count)):
            # Serial: hanging vertices are few, and waking the CPU thread pool for each
            # level's loop costs ~0.1 ms here, more than the work.
            ti.loop_config(serialize=True)
            for k in range(self.hanging_count[L]):
                i = self.hanging_list[self.level_vertex_start[L] + k]
                a, b = self.vertex_parent_edge[i][0], self.vertex_parent_edge[i][1]
                self.x[i] = 0.5 * (self.x[a] + self.x[b])
                self.v[i] = 0.5 * (self.v[a] + self.v[b])

    @ti.kernel
    def gather_to_parents(self, q: ti.template()):
        self._gather_to_parents(q)

    @ti.func
    def _gather_to_parents(self, q: ti.template()):
        """Pass what landed on hanging vertices (forces, masses) to their edge ends, fine to coarse."""
        for L_rev in ti.static(range(self.level_count - 1)):
            L = self.level_count - 1 - L_rev
            ti.loop_config(serialize=True)  # hanging vertices share edge ends; serial keeps sums repeatable
            for k in range(self.hanging_count[L]):
                i = self.hanging_list[self.level_vertex_start[L] + k]
                a, b = self.vertex_parent_edge[i][0], self.vertex_parent_edge[i][1]
                q[a] += 0.5 * q[i]
                q[b] += 0.5 * q[i]
                q[i] *= 0.0

    # ------------------------------------------------------------ physics
    @ti.kernel
    def element_forces(self):
        self._element_forces()

    @ti.func
    def _element_forces(self):
        """Strain, stress and corner forces of every active tet (DESIGN 3), then the sum per vertex."""
        for k in range(self.counts[0]):
            t = self.active_list[k]
            a, b, c, d = self.tet_vertices[t][0], self.tet_vertices[t][1], self.tet_vertices[t][2], self.tet_vertices[t][3]
            Dm_inv = self.tet_Dm_inv[t]
            F = deformation_gradient(self.x[a], self.x[b], self.x[c], self.x[d], Dm_inv)
            F_dot = deformation_gradient(self.v[a], self.v[b], self.v[c], self.v[d], Dm_inv)
            row = self.tet_constants[t]
            self.tet_strain[t] = strain_voigt(green_strain(F))
            P = stable_pk1(F, self.constants_C[row], self.constants_stiffness[row])
            P += F @ viscous_pk2(F, F_dot, self.constants_D[row])
            H = -self.tet_rest_volume[t] * P @ Dm_inv.transpose()
            f1 = ti.Vector([H[0, 0], H[1, 0], H[2, 0]])
            f2 = ti.Vector([H[0, 1], H[1, 1], H[2, 1]])
            f3 = ti.Vector([H[0, 2], H[1, 2], H[2, 2]])
            self.corner_force[k, 0] = -(f1 + f2 + f3)
            self.corner_force[k, 1] = f1
            self.corner_force[k, 2] = f2
            self.corner_force[k, 3] = f3
        for n in range(self.counts[1]):
            i = self.needed_list[n]
            total = ti.Vector.zero(float, 3)
            for e in range(self.vertex_corner_start[i], self.vertex_corner_start[i + 1]):
                total += self.corner_force[self.vertex_corners[e] // 4, self.vertex_corners[e] % 4]
            self.f[i] = total

    @ti.kernel
    def integrate(self, dt: float):
        self._integrate(dt)

    @ti.func
    def _integrate(self, dt):
        """Symplectic Euler on the free vertices, then ground contact."""
        for k in range(self.counts[2]):
            i = self.free_list[k]
            v = self.v[i] + dt * (self.f[i] / self.vertex_mass[i] + self.gravity[None])
            v /= 1.0 + dt * self.damping
            x = self.x[i] + dt * v
            if ti.static(self.has_ground):
                if x[1] < self.ground_height:
                    x[1] = self.ground_height
                    if v[1] < 0.0:
                        v[1] = 0.0
                    v[0] *= 1.0 - self.ground_friction
                    v[2] *= 1.0 - self.ground_friction
            self.v[i] = v
            self.x[i] = x

    @ti.kernel
    def step(self, dt: float):
        """One symplectic Euler step of the active set, in one kernel launch (each launch
        costs ~60 us here); hanging vertices are put back on their parent edges at the end,
        so positions read between steps are crack-free."""
        self._element_forces()
        self._gather_to_parents(self.f)
        self._integrate(dt)
        self._resolve_hanging()

    # ------------------------------------------------------------ level switching (paper 5)
    @ti.kernel
    def recover_nodal_strain(self):
        """Volume-weighted nodal average of the active tets' strains (Zienkiewicz-Zhu style),
        and the largest strain component of the active set."""
        self.strain_scale[None] = 0.0
        for n in range(self.counts[1]):
            i = self.needed_list[n]
            strain = ti.Vector.zero(float, 6)
            weight = 0.0
            largest = 0.0  # of the incident tets' strains: one atomic per vertex, not per tet
            for e in range(self.vertex_corner_start[i], self.vertex_corner_start[i + 1]):
                t = self.active_list[self.vertex_corners[e] // 4]
                strain += self.tet_rest_volume[t] * self.tet_strain[t]
                weight += self.tet_rest_volume[t]
                largest = ti.max(largest, ti.abs(self.tet_strain[t]).max())
            self.node_strain[i] = strain
            self.node_weight[i] = weight
            ti.atomic_max(self.strain_scale[None], largest)

    @ti.func
    def _range_half_width(self, row):
        return 0.5 * (self.constants_upper[row] - self.constants_lower[row])

    @ti.func
    def _inside(self, e, row, fraction):
        """Every Voigt component of e lies within ``fraction`` of the admissible range."""
        ok = 1
        for m in ti.static(range(6)):
            if e[m] > fraction * self.constants_upper[row][m] or e[m] < fraction * self.constants_lower[row][m]:
                ok = 0
        return ok

    @ti.func
    def _recovery_ok(self, t, e, threshold):
        """Every corner's recovered strain lies within ``threshold`` of the tet's own."""
        ok = 1
        for j in ti.static(range(4)):
            i = self.tet_vertices[t][j]
            if self.node_weight[i] > 0.0:
                d = self.node_strain[i] / self.node_weight[i] - e
                if ti.abs(d).max() > threshold:
                    ok = 0
        return ok

    @ti.kernel
    def mark_refinements(self, max_level: ti.i32, recovery_tol: float, recovery_floor: float):
        """Paper 5: refine an active tet whose level selection condition fails. With the
        recovery indicator on (recovery_tol > 0), also refine where the strain varies
        across the tet (its corners' recovered strains differ from its own) by more than
        recovery_tol times the body's largest strain (at least recovery_floor): a coarse
        tet that bends has a small mean strain but a large variation (DESIGN 6.3)."""
        self.switch_counts[0] = 0
        self.switch_counts[1] = 0
        for k in range(self.counts[0]):
            t = self.active_list[k]
            self.tet_switch[t] = 0
            if self.tet_level[t] < max_level:
                row = self.tet_constants[t]
                e = self.tet_strain[t]
                refine = 1 - self._inside(e, row, 1.0)
                if recovery_tol > 0.0 and not refine:
                    threshold = recovery_tol * ti.max(self.strain_scale[None], recovery_floor)
                    refine = 1 - self._recovery_ok(t, e, threshold)
                if refine:
                    self.tet_switch[t] = 1
                    ti.atomic_add(self.switch_counts[0], 1)

    @ti.func
    def _tet_strain_now(self, t):
        a, b, c, d = self.tet_vertices[t][0], self.tet_vertices[t][1], self.tet_vertices[t][2], self.tet_vertices[t][3]
        F = deformation_gradient(self.x[a], self.x[b], self.x[c], self.x[d], self.tet_Dm_inv[t])
        return strain_voigt(green_strain(F))

    @ti.kernel
    def mark_coarsenings(self, hysteresis: float, coarsen_tol: float, recovery_tol: float,
                         recovery_floor: float):
        """Paper 5: make the parent active when (i) its own strain satisfies its condition
        (within the hysteresis fraction), (ii) all 8 children are active and none refines,
        (iii) every child's strain agrees with the parent's within coarsen_tol of the range.
        With the recovery indicator on, the parent must also pass it (within the hysteresis
        fraction) at its corners, or it would be refined again at once."""
        for k in range(self.counts[0]):
            t = self.active_list[k]
            p = self.tet_parent[t]
            if p >= 0 and self.tet_first_child[p] == t:  # the first child speaks for the family
                c0 = self.tet_first_child[p]
                family = 1
                for j in range(8):
                    if not self.tet_active[c0 + j] or self.tet_switch[c0 + j] == 1:
                        family = 0
                if family:
                    row = self.tet_constants[p]
                    e_parent = self._tet_strain_now(p)
                    ok = self._inside(e_parent, row, hysteresis)
                    w = self._range_half_width(row)
                    if recovery_tol > 0.0:
                        threshold = hysteresis * recovery_tol * ti.max(self.strain_scale[None], recovery_floor)
                        ok = ok * self._recovery_ok(p, e_parent, threshold)
                    for j in range(8):
                        d = self.tet_strain[c0 + j] - e_parent
                        for m in ti.static(range(6)):
                            if ti.abs(d[m]) > coarsen_tol * w[m]:
                                ok = 0
                    if ok:
                        self.tet_switch[p] = 2
                        ti.atomic_add(self.switch_counts[1], 1)

    @ti.kernel
    def apply_switches(self):
        """Refined tets hand over to their children (new vertices at the parent's affine
        interpolation: edge midpoints); coarsened families to their parent."""
        for k in range(self.counts[0]):
            t = self.active_list[k]
            if self.tet_switch[t] == 1:
                self.tet_active[t] = 0
                c0 = self.tet_first_child[t]
                for j in range(8):
                    self.tet_active[c0 + j] = 1
                    for n in ti.static(range(4)):
                        i = self.tet_vertices[c0 + j][n]
                        if self.vertex_level[i] == self.tet_level[t] + 1 and not self.vertex_used[i]:
                            a, b = self.vertex_parent_edge[i][0], self.vertex_parent_edge[i][1]
                            self.x[i] = 0.5 * (self.x[a] + self.x[b])
                            self.v[i] = 0.5 * (self.v[a] + self.v[b])
            self.tet_switch[t] = 0
        for k in range(self.counts[0]):
            t = self.active_list[k]
            p = self.tet_parent[t]
            if p >= 0 and self.tet_switch[p] == 2:
                self.tet_active[t] = 0
                self.tet_active[p] = 1

    @ti.kernel
    def _clear_coarsen_marks(self):
        for k in range(self.counts[0]):
            t = self.active_list[k]
            p = self.tet_parent[t]
            if p >= 0:
                self.tet_switch[p] = 0

    def switch_levels(self, options):
        """One pass of paper 5 over the active set; returns (refinements, coarsenings)."""
        recovery = options.recovery_tol if options.recovery_tol is not None else 0.0
        if recovery > 0:
            self.recover_nodal_strain()
        self.mark_refinements(options.max_level, recovery, options.recovery_floor)
        self.mark_coarsenings(options.hysteresis, options.coarsen_tol, recovery, options.recovery_floor)
        refined, coarsened = (int(n) for n in self.switch_counts.to_numpy())
        if refined or coarsened:
            self.apply_switches()
            self._clear_coarsen_marks()
            self.rebuild()
        return refined, coarsened

    # ------------------------------------------------------------ measurements
    @ti.kernel
    def _elastic_energy(self):
        self.energy[None] = 0.0
        for k in range(self.counts[0]):
            t = self.active_list[k]
            e = self._tet_strain_now(t)
            self.energy[None] += 0.5 * self.tet_rest_volume[t] * e.dot(self.constants_C[self.tet_constants[t]] @ e)

    def elastic_energy(self):
        """StVK strain energy of the active set, J (no inversion treatment)."""
        self._elastic_energy()
        return float(self.energy[None])

    def kinetic_energy(self):
        m = self.vertex_mass.to_numpy()
        v = self.v.to_numpy()
        return float(0.5 * np.sum(m * np.sum(v * v, axis=1)))

    def stats(self):
        counts = self.counts.to_numpy()
        return dict(active=int(counts[0]), free=int(counts[2]), finest_active_level=int(counts[3]),
                    active_per_level=self.level_active_count.to_numpy().tolist(),
                    hanging=int(self.hanging_count.to_numpy().sum()))
