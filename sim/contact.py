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
"""
import numpy as np
import taichi as ti

from sim.colliders import BoxCollider, PlaneCollider, SphereCollider

SPHERE, BOX, PLANE = 0, 1, 2
KIND = {SphereCollider: SPHERE, BoxCollider: BOX, PlaneCollider: PLANE}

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
        else:
            normal = self.size[c]
            depth = (x - centre).dot(normal)
        return depth, normal

    @ti.func
    def apply(self, i, mass, x, v, x_before, dt, step):
        """(x, v) of free vertex i (lumped mass, kg) after its unconstrained update from
        x_before to (x, v) in step ``step`` (of dt, s) of the launch: out of every collider with
        Coulomb friction (impulses recorded), then its held components back where they were."""
        for c in ti.static(range(self.count)):
            row = step if ti.static(self.moving) else 0
            depth, normal = self._surface(c, x, self.path_position[row, c])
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

