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

from sim.arrays import as_real, fill, upload, zeros
from sim.colliders import BoxCollider, PlaneCollider, SphereCollider
from sim.elements.stress import deformation_gradient
from sim.slots import Count

SPHERE, BOX, PLANE = 0, 1, 2
KIND = {SphereCollider: SPHERE, BoxCollider: BOX, PlaneCollider: PLANE}

# A contact offset below this means none: the node has no sample of the surface to hold.
NO_OFFSET = -1.0e30

# Steps whose collider positions one launch can take (a moving collider's path is uploaded
# for the steps of a launch; more steps go in further launches).
PATH_CAPACITY = 64

tpl = ti.template()


class Contact:
    """The colliders (sim.colliders) and held components of one body, as kernels use them.

    colliders: a sequence of SphereCollider, BoxCollider, PlaneCollider; held: (N, 3) bool
    displacement components that stay at their rest values, or None; surface: the embedded
    surface (hierarchy.tree.EmbeddedSurface) whose samples touch the colliders, or None.
    Arrays, per collider c of counts[COLLIDERS]: collider_kind (SPHERE, BOX, PLANE);
    collider_size (sphere: radius in [0]; box: half sizes, m; plane: unit normal);
    collider_mu; collider_path[k, c] its position (m) and velocity (m/s) at the end of step k
    of a launch (row 0 only while none moves, counts[PATH_MOVING] 0); impulse[i, c] (N s), what
    vertex i gave it since the last ``forces`` (a slot per vertex: sums without float atomics,
    repeatable bitwise); free_axes (N,) 1 for a free, 0 for a held displacement component
    (counts[HELD] 0: none held). The surface's samples (counts[SAMPLES]; see the module):
    sample_tet[l, m] the level-l tet holding sample m, sample_bary[l, m] the barycentric
    coordinates there of q, a point of the tet near the sample, sample_overhang[l, m] the
    sample's offset from q at rest, sample_level[m] the coarsest level whose active tets use
    it; contact_offset[i, c] node i's offset from collider c (m), or NO_OFFSET.
    """

    def __init__(self, model, colliders=(), held=None, surface=None):
        self.model = model
        self.colliders = tuple(colliders)
        self.collider_count = len(self.colliders)
        self.path_moving = int(any(c.moving or c.velocity is not None for c in self.colliders))
        self.has_held = int(held is not None and bool(np.any(held)))
        n, N = max(self.collider_count, 1), model.vertex_count
        self.collider_kind = upload([KIND[type(c)] for c in self.colliders], "int")
        self.collider_size = upload(np.reshape([self._size(c) for c in self.colliders], (-1, 3)), element_dims=1)
        self.collider_mu = upload([c.mu for c in self.colliders])
        rows = PATH_CAPACITY if self.path_moving else 1
        self.collider_path = zeros((rows, n, 2), element=(3,))
        self.impulse = zeros((N, n), element=(3,))
        self.impulse_time = 0.0   # s, simulated since the impulses were last read
        self.free_axes = upload(np.ones((N, 3)) if held is None else 1.0 - np.asarray(held, dtype=np.float64),
                                element_dims=1)
        with_surface = self.collider_count and surface is not None
        self.sample_count = surface.sample_tet.shape[1] if with_surface else 0
        if with_surface:
            self.sample_tet = upload(surface.sample_tet, "int")
            self.sample_bary = upload(surface.sample_bary, element_dims=1)
            self.sample_overhang = upload(surface.sample_overhang, element_dims=1)
            self.sample_level = upload(surface.sample_level, "int")
        else:
            self.sample_tet = zeros((1, 1), "int")
            self.sample_bary = zeros((1, 1), element=(4,))
            self.sample_overhang = zeros((1, 1), element=(3,))
            self.sample_level = zeros(1, "int")
        self.contact_offset = zeros((N if self.sample_count else 1, n))
        self.forget_offsets()
        self.place(0.0)

    def arrays(self):
        return {name: value for name, value in vars(self).items() if hasattr(value, "arr")}

    def counts(self):
        """The body's contact counts, for its counts array (sim.slots.Count)."""
        return {Count.COLLIDERS: self.collider_count, Count.PATH_MOVING: self.path_moving, Count.HELD: self.has_held,
                Count.SAMPLES: self.sample_count}

    def forget_offsets(self):
        """After the active tets changed: a node's offset from samples its tets no longer hold
        must not stay (each step renews those of the nodes of tets that hold samples)."""
        if self.sample_count:
            fill(self.contact_offset, NO_OFFSET)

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
        if not self.collider_count:
            return
        capacity = self.collider_path.shape[0]
        rows = min(steps, capacity) if dt is not None else 1
        path = np.zeros((capacity, self.collider_count, 2, 3))   # position, velocity
        for c, collider in enumerate(self.colliders):
            for k in range(rows):
                end = time + (k + 1) * dt if dt is not None else time
                path[k, c, 0] = collider.position(end)
                if dt is not None:   # without a dt the colliders stand still (a static solve)
                    path[k, c, 1] = collider.velocity_at(end, dt)
            path[rows:, c] = path[rows - 1, c]
        self.collider_path.from_numpy(as_real(path))

    def forces(self):
        """{name: (3,) N}: the mean force the body exerted on each collider since the last call
        (impulses over the simulated time), then starts a new sum."""
        if not self.collider_count:
            return {}
        impulse = self.impulse.to_numpy().astype(np.float64).sum(axis=0)
        elapsed = self.impulse_time
        fill(self.impulse, 0)
        self.impulse_time = 0.0
        return {c.name: (impulse[k] / elapsed if elapsed > 0 else np.zeros(3)) for k, c in enumerate(self.colliders)}

    def reset(self):
        fill(self.impulse, 0)
        self.impulse_time = 0.0
        self.forget_offsets()
        self.place(0.0)


# ------------------------------------------------------------ in the step
@ti.func
def collider_surface(kind, size, x, centre, true_box_distance):
    """(signed distance, m, outward normal) of point x from a collider's surface. Outside a
    box, the distance to its nearest face's plane unless ``true_box_distance`` (then to the box)."""
    depth, normal = 1.0, ti.Vector([0.0, 1.0, 0.0])
    r = x - centre
    if kind == SPHERE:
        length = r.norm()
        depth = length - size[0]
        if length > 0.0:
            normal = r / length
    elif kind == BOX:
        gap = ti.abs(r) - size          # per axis; all negative inside
        depth = gap.max()
        if depth < 0.0:   # inside: out through the nearest face
            axis = 0
            if gap[1] > gap[0]:
                axis = 1
            if gap[2] > ti.max(gap[0], gap[1]):
                axis = 2
            side = ti.select(r >= 0.0, 1.0, -1.0)   # no dynamic indexing: the Vulkan backend rejects it here
            normal = ti.Vector([ti.select(axis == 0, side[0], 0.0), ti.select(axis == 1, side[1], 0.0),
                                ti.select(axis == 2, side[2], 0.0)])
        elif true_box_distance:   # outside, maybe within an offset: the true distance
            out = ti.max(gap, 0.0) * ti.math.sign(r)
            if out.norm() > 0.0:
                depth = out.norm()
                normal = out / depth
    else:
        normal = size
        depth = r.dot(normal)
    return depth, normal


@ti.func
def _sample_in_use(m, tet_active: tpl, sample_tet: tpl, sample_level: tpl):
    """(active tet, level) of sample m, the tet -1 where its active level is too coarse for it."""
    t, used_level = -1, 0
    for level in range(sample_tet.shape[0]):   # exactly one tet on each path is active
        if tet_active[sample_tet[level, m]] and sample_level[m] <= level:
            t, used_level = sample_tet[level, m], level
    return t, used_level


@ti.func
def update_offsets(element: tpl, step, x: tpl, tet_active: tpl, tet_nodes: tpl, tet_Dm_inv: tpl, counts: tpl,
                   sample_tet: tpl, sample_bary: tpl, sample_overhang: tpl, sample_level: tpl, contact_offset: tpl,
                   collider_kind: tpl, collider_size: tpl, collider_path: tpl):
    """Each node's contact offsets (see the module) at the positions before step ``step``, with
    the colliders where that step ends."""
    collider_count = counts[Count.COLLIDERS]
    for m in range(counts[Count.SAMPLES]):   # the offsets these samples set start from none
        t, _ = _sample_in_use(m, tet_active, sample_tet, sample_level)
        if t >= 0:
            nodes = tet_nodes[t]
            for j in ti.static(range(element.node_count)):
                for c in range(collider_count):
                    contact_offset[nodes[j], c] = NO_OFFSET
    for m in range(counts[Count.SAMPLES]):
        t, level = _sample_in_use(m, tet_active, sample_tet, sample_level)
        if t >= 0:
            nodes = tet_nodes[t]
            weight = element.shape_values(sample_bary[level, m])
            q = ti.Vector.zero(float, 3)
            for j in ti.static(range(element.node_count)):
                q += weight[j] * x[nodes[j]]
            root = sample_tet[0, m]
            corners = tet_nodes[root]
            F0 = deformation_gradient(x[corners[0]], x[corners[1]], x[corners[2]], x[corners[3]], tet_Dm_inv[root])
            p = q + F0 @ sample_overhang[level, m]
            row = step if counts[Count.PATH_MOVING] else 0
            for c in range(collider_count):
                _, normal = collider_surface(collider_kind[c], collider_size[c], p, collider_path[row, c, 0], 1)
                for j in ti.static(range(element.node_count)):   # max: the same in any order
                    if weight[j] > 0.0:   # the nodes that carry it
                        ti.atomic_max(contact_offset[nodes[j], c], (x[nodes[j]] - p).dot(normal))


@ti.func
def apply_contact(i, mass, x, v, x_before, dt, step, counts: tpl, collider_kind: tpl, collider_size: tpl,
                  collider_mu: tpl, collider_path: tpl, impulse: tpl, contact_offset: tpl, free_axes: tpl):
    """(x, v) of free vertex i (lumped mass, kg) after its unconstrained update from x_before to
    (x, v) in step ``step`` (of dt, s) of the launch: out of every collider with Coulomb
    friction (impulses recorded), then its held components back where they were."""
    row = step if counts[Count.PATH_MOVING] else 0
    with_samples = counts[Count.SAMPLES] > 0
    for c in range(counts[Count.COLLIDERS]):
        depth, normal = collider_surface(collider_kind[c], collider_size[c], x, collider_path[row, c, 0], with_samples)
        if with_samples:   # a node without an offset takes no part
            depth = depth - contact_offset[i, c] if contact_offset[i, c] > 0.5 * NO_OFFSET else 1.0
        if depth < 0.0:
            x -= depth * normal
            wall_velocity = collider_path[row, c, 1]
            relative = v - wall_velocity
            approach = relative.dot(normal)
            if approach < 0.0:
                tangential = relative - approach * normal
                slip = tangential.norm()
                kept = 0.0
                if slip > 0.0:
                    kept = ti.max(0.0, 1.0 - collider_mu[c] * (-approach) / slip)
                v_after = wall_velocity + kept * tangential
                change = v_after - v
                # the step moved x with v: friction takes back its share of the tangential move
                # (else a stuck node creeps dt^2 x its tangential acceleration a step)
                x += dt * (change - change.dot(normal) * normal)
                impulse[i, c] -= mass * change
                v = v_after
    if counts[Count.HELD]:
        free = free_axes[i]
        v = free * v
        x = free * x + (1.0 - free) * x_before
    return x, v
