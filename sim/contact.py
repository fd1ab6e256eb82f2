"""Contact with rigid colliders and held displacement components, applied in the integration.

Contact is by projection with a velocity correction, the ground plane's method extended to
spheres, boxes and planes that move: after a vertex's unconstrained update, a vertex inside a
collider is put back on its surface, its velocity relative to the collider loses the part
into the surface, and Coulomb friction takes up to mu times that normal velocity change off
the tangential part. Why projection rather than a penalty: it adds no stiffness, so the
elastic time step stays the stable one; no node ends a step inside a collider; and friction,
applied as a velocity change proportional to the normal one, is the same at any dt (a block
sticks on a slope exactly while tan(angle) <= mu).

Every free node takes part, corner and edge nodes alike, each with its lumped mass: the
momentum a node loses is what the collider receives, so the force on a collider is measured
as the sum of those velocity changes times the masses, per unit time (``Contact.forces``).
Fixed vertices are held by leaving them out of the free list (sim.active_set).

A voxelized body keeps the voxels whose centre is inside its surface mesh, so the embedded
surface it draws pokes out of them by up to about half a voxel in places, and lies inside them
in others. Its nodes alone would let that surface sink into the ground, or stand it off the ground
on voxel corners. So such a body's contact is by its surface's samples (points covering it at
the active tets' size, hierarchy.tree.embed_surface). Before each step, node i's contact offset
from collider c is the largest (x_i - p) . n_c(p) over the samples p of its active tets that it
carries, n_c(p) being c's outward normal at p: a sample at the collider holds those nodes where
they are relative to it, above it or below, so the visible surface, not the voxels, rests on the
collider. Nodes with no offset take no part (voxel corners outside the mesh, nodes inside).

A sample is followed as q + F0 d (hierarchy.tree.inside_and_overhang, as the drawn surface is,
sim.surface): q a point of its tet, interpolated with the shape functions at the clamped
barycentric coordinates (all >= 0, so q lies in the tet); d its rest offset from q (the
overhang, 0 inside the tet); F0 the deformation gradient of its level-0 tet. The nodes it
carries are those whose shape function is positive at q. Interpolating at the sample's own
coordinates would extrapolate outside the tet, with weights down to -1.6 on a quadratic tet's
nodes: pushing those out pulls the sample in, the next step's offsets push harder, and a run
blew up so. At q the weights are >= -1/8 (a quadratic tet's corners), which leaves a static
solve's residual a floor near 1e-4 (Simulation.static_tol is 1e-3); q from the corners alone
(weights >= 0) has none, but lets the drawn surface bow into a collider by the bend of the
tets' edges (5 mm in ball_against_wall's impact, against 0.005 mm so).

The contact stays a projection of nodes, with the same friction and momentum bookkeeping.
"""
import numpy as np
import taichi as ti

from sim.colliders import BoxCollider, PlaneCollider, SphereCollider
from sim.elements.stress import deformation_gradient

SPHERE, BOX, PLANE = 0, 1, 2
KIND = {SphereCollider: SPHERE, BoxCollider: BOX, PlaneCollider: PLANE}

# A contact offset below this means none: the node has no sample of the surface to hold.
NO_OFFSET = -1.0e30

# Steps whose collider positions one launch can take (a moving collider's path is uploaded
# for the steps of a launch; more steps go in further launches).
PATH_CAPACITY = 64


@ti.data_oriented
class Contact:
    """The colliders (sim.colliders) and held components of one body, as kernels use them.

    colliders: a sequence of SphereCollider, BoxCollider, PlaneCollider; held: (N, 3) bool
    displacement components that stay at their rest values, or None. Per collider c:
    path_position[k, c] (m) and path_velocity[k, c] (m/s) at the end of step k of a launch
    (row 0 only for one that does not move); impulse[i, c] (N s), what vertex i gave it since
    the last ``forces`` (a slot per vertex: sums without float atomics, repeatable bitwise).
    """

    def __init__(self, model, colliders=(), held=None):
        self.model = model
        self.colliders = tuple(colliders)
        self.count = len(self.colliders)
        self.kinds = [KIND[type(c)] for c in self.colliders]
        self.moving = any(c.moving or c.velocity is not None for c in self.colliders)
        self.has_held = held is not None and bool(np.any(held))
        self.has_offsets = False   # until allocate_surface_offsets
        n = max(self.count, 1)
        self.size = ti.Vector.field(3, float, n)          # sphere: radius in [0]; box: half sizes; plane: normal
        self.mu = ti.field(float, n)
        self.path_position = ti.Vector.field(3, float, (PATH_CAPACITY if self.moving else 1, n))
        self.path_velocity = ti.Vector.field(3, float, (PATH_CAPACITY if self.moving else 1, n))
        self.impulse = ti.Vector.field(3, float, (model.vertex_count, n))
        self.impulse_time = 0.0   # s, simulated since the impulses were last read
        if self.count:
            self.size.from_numpy(model.as_real([self._size(c) for c in self.colliders]))
            self.mu.from_numpy(model.as_real([c.mu for c in self.colliders]))
        self.free_axes = ti.Vector.field(3, float, model.vertex_count if self.has_held else 1)
        if self.has_held:
            self.free_axes.from_numpy(model.as_real(1.0 - np.asarray(held, dtype=np.float64)))
        self.place(0.0)

    def allocate_surface_offsets(self, element, state, surface):
        """Make the embedded surface (hierarchy.tree.EmbeddedSurface, or None) of a body with
        colliders what touches them, by its samples (see the module). The Simulator calls this
        after all its other fields: the offline cache keys a kernel by the layouts of the field
        trees it reads, so bodies without an embedded surface keep their kernels.
        sample_tet[l, m]: the level-l tet holding sample m; sample_bary[l, m]: the barycentric
        coordinates there of q, a point of the tet near the sample, and sample_overhang[l, m]
        the sample's offset from q, both at rest; sample_level[m]: the coarsest level whose
        active tets use it."""
        if not self.count or surface is None:
            return
        self.has_offsets = True
        self.element, self.state = element, state
        levels, samples = surface.sample_tet.shape
        self.sample_tet = ti.field(ti.i32, (levels, samples))
        self.sample_tet.from_numpy(surface.sample_tet.astype(np.int32))
        self.sample_bary = ti.Vector.field(4, float, (levels, samples))
        self.sample_bary.from_numpy(self.model.as_real(surface.sample_bary))
        self.sample_overhang = ti.Vector.field(3, float, (levels, samples))   # m, at rest
        self.sample_overhang.from_numpy(self.model.as_real(surface.sample_overhang))
        self.sample_level = ti.field(ti.i32, samples)
        self.sample_level.from_numpy(surface.sample_level.astype(np.int32))
        self.offset = ti.field(float, (self.model.vertex_count, self.count))   # m, or NO_OFFSET
        self.forget_offsets()

    def forget_offsets(self):
        """After the active tets changed: a node's offset from samples its tets no longer hold
        must not stay (each step renews those of the nodes of tets that hold samples)."""
        if self.has_offsets:
            self.offset.fill(NO_OFFSET)

    @staticmethod
    def _size(collider):
        if isinstance(collider, SphereCollider):
            return [collider.radius, 0.0, 0.0]
        if isinstance(collider, BoxCollider):
            return list(collider.half_size)
        return list(collider.unit_normal)

    # ------------------------------------------------------------ host side
    def place(self, time, dt=None, steps=1):
        """Upload the colliders' positions and velocities at the ends of ``steps`` steps of dt
        from ``time`` (s); without dt, the positions at ``time`` standing still (a static solve).
        A run without moving colliders needs this once."""
        if not self.count:
            return
        rows = min(steps, self.path_position.shape[0]) if dt is not None else 1
        position = np.empty((self.path_position.shape[0], self.count, 3))
        velocity = np.zeros_like(position)
        for c, collider in enumerate(self.colliders):
            for k in range(rows):
                end = time + (k + 1) * dt if dt is not None else time
                position[k, c] = collider.position(end)
                if dt is not None:   # without a dt the colliders stand still (a static solve)
                    velocity[k, c] = collider.velocity_at(end, dt)
            position[rows:, c] = position[rows - 1, c]
            velocity[rows:, c] = velocity[rows - 1, c]
        self.path_position.from_numpy(self.model.as_real(position))
        self.path_velocity.from_numpy(self.model.as_real(velocity))

    def forces(self):
        """{name: (3,) N}: the mean force the body exerted on each collider since the last call
        (impulses over the simulated time), then starts a new sum."""
        if not self.count:
            return {}
        impulse = self.impulse.to_numpy().astype(np.float64).sum(axis=0)
        elapsed = self.impulse_time
        self.impulse.fill(0.0)
        self.impulse_time = 0.0
        return {c.name: (impulse[k] / elapsed if elapsed > 0 else np.zeros(3)) for k, c in enumerate(self.colliders)}

    def reset(self):
        self.impulse.fill(0.0)
        self.impulse_time = 0.0
        self.place(0.0)

    # ------------------------------------------------------------ in the step
    @ti.func
    def _surface(self, c: ti.template(), x, centre):
        """(signed distance, m, outward normal) of point x from collider c's surface."""
        depth, normal = 1.0, ti.Vector([0.0, 1.0, 0.0])
        if ti.static(self.kinds[c] == SPHERE):
            r = x - centre
            length = r.norm()
            depth = length - self.size[c][0]
            if length > 0.0:
                normal = r / length
        elif ti.static(self.kinds[c] == BOX):
            r = x - centre
            gap = ti.abs(r) - self.size[c]          # per axis; all negative inside
            depth = gap.max()
            if depth < 0.0:   # inside: out through the nearest face
                axis = 0
                if gap[1] > gap[axis]:
                    axis = 1
                if gap[2] > gap[axis]:
                    axis = 2
                normal = ti.Vector([0.0, 0.0, 0.0])
                normal[axis] = 1.0 if r[axis] >= 0.0 else -1.0
            elif ti.static(self.has_offsets):   # outside, maybe within an offset: the true distance
                out = ti.max(gap, 0.0) * ti.math.sign(r)
                if out.norm() > 0.0:
                    depth = out.norm()
                    normal = out / depth
        else:
            normal = self.size[c]
            depth = (x - centre).dot(normal)
        return depth, normal

    @ti.func
    def _sample_in_use(self, m):
        """(active tet, level) of sample m, the tet -1 where its active level is too coarse for it."""
        t, used_level = -1, 0
        for level in ti.static(range(self.sample_tet.shape[0])):   # exactly one tet on each path is active
            if self.state.tet_active[self.sample_tet[level, m]] and self.sample_level[m] <= level:
                t, used_level = self.sample_tet[level, m], level
        return t, used_level

    @ti.func
    def update_offsets(self, step):
        """Each node's contact offsets (see the module) at the positions before step ``step``,
        with the colliders where that step ends."""
        samples = ti.static(self.sample_tet.shape[1])
        x = ti.static(self.state.x)
        for m in range(samples):   # the offsets these samples set start from none
            t, _ = self._sample_in_use(m)
            if t >= 0:
                nodes = self.element.tet_nodes[t]
                for j, c in ti.static(ti.ndrange(self.element.node_count, self.count)):
                    self.offset[nodes[j], c] = NO_OFFSET
        for m in range(samples):
            t, level = self._sample_in_use(m)
            if t >= 0:
                nodes = self.element.tet_nodes[t]
                bary = self.sample_bary[level, m]
                weight = self.element.shape_values(bary)
                q = ti.Vector.zero(float, 3)
                for j in ti.static(range(self.element.node_count)):
                    q += weight[j] * x[nodes[j]]
                root = self.model.tet_vertices[self.sample_tet[0, m]]
                F0 = deformation_gradient(x[root[0]], x[root[1]], x[root[2]], x[root[3]],
                                          self.model.tet_Dm_inv[self.sample_tet[0, m]])
                p = q + F0 @ self.sample_overhang[level, m]
                for c in ti.static(range(self.count)):
                    row = step if ti.static(self.moving) else 0
                    _, normal = self._surface(c, p, self.path_position[row, c])
                    for j in ti.static(range(self.element.node_count)):   # max: the same in any order
                        if weight[j] > 0.0:   # the nodes that carry it
                            ti.atomic_max(self.offset[nodes[j], c], (x[nodes[j]] - p).dot(normal))

    @ti.func
    def apply(self, i, mass, x, v, x_before, dt, step):
        """(x, v) of free vertex i (lumped mass, kg) after its unconstrained update from
        x_before to (x, v) in step ``step`` (of dt, s) of the launch: out of every collider with
        Coulomb friction (impulses recorded), then its held components back where they were."""
        for c in ti.static(range(self.count)):
            row = step if ti.static(self.moving) else 0
            depth, normal = self._surface(c, x, self.path_position[row, c])
            if ti.static(self.has_offsets):   # a node without an offset takes no part
                depth = depth - self.offset[i, c] if self.offset[i, c] > 0.5 * NO_OFFSET else 1.0
            if depth < 0.0:
                x -= depth * normal
                wall_velocity = self.path_velocity[row, c]
                relative = v - wall_velocity
                approach = relative.dot(normal)
                if approach < 0.0:
                    tangential = relative - approach * normal
                    slip = tangential.norm()
                    kept = 0.0
                    if slip > 0.0:
                        kept = ti.max(0.0, 1.0 - self.mu[c] * (-approach) / slip)
                    v_after = wall_velocity + kept * tangential
                    change = v_after - v
                    # the step moved x with v: friction takes back its share of the tangential move
                    # (else a stuck node creeps dt^2 x its tangential acceleration a step)
                    x += dt * (change - change.dot(normal) * normal)
                    self.impulse[i, c] -= mass * change
                    v = v_after
        if ti.static(self.has_held):
            free = self.free_axes[i]
            v = free * v
            x = free * x + (1.0 - free) * x_before
        return x, v

