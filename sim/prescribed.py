"""Prescribed displacements (Simulation.prescribed): vertex sets moved rigidly along given paths.

Each entry is (predicate(rest positions (N, 3)) -> (N,) bool, displacement), the displacement a
(3,) m or a function of the simulated time t (s) returning one, relative to the rest positions.
The vertices it selects are fixed (no degrees of freedom): after each step's integration they
are put at rest + u(t) with the velocity (u(t) - u(t - dt)) / dt, so the elements they belong to
are driven by them. Like the moving colliders' paths (sim.contact), the displacements at the
ends of up to PATH_CAPACITY steps go to the device before a launch.
"""
import numpy as np
import taichi as ti

from sim.arrays import as_real, upload, zeros
from sim.colliders import _scene_error, evaluate
from sim.contact import PATH_CAPACITY

START_STEP = 1e-6   # s, of the difference that gives the moved vertices' velocities at t = 0


def prescribed_mask(prescribed, rest_positions):
    """(N,) bool: the vertices some entry of Simulation.prescribed moves (they count as fixed)."""
    mask = np.zeros(len(rest_positions), dtype=bool)
    for group in prescribed_groups(prescribed, rest_positions):
        mask[group[0]] = True
    return mask


def prescribed_groups(prescribed, rest_positions):
    """[(vertex indices, displacement)] of Simulation.prescribed; SceneError for a bad entry."""
    groups = []
    for k, entry in enumerate(prescribed):
        label = f"Simulation.prescribed[{k}]"
        if not (isinstance(entry, (tuple, list)) and len(entry) == 2 and callable(entry[0])):
            raise _scene_error(f"{label}: a (predicate of rest positions, displacement) pair expected")
        try:
            mask = np.asarray(entry[0](rest_positions), dtype=bool).reshape(-1)
        except Exception as error:
            raise _scene_error(f"{label}: the predicate failed: {type(error).__name__}: {error}") from None
        if mask.shape != (len(rest_positions),):
            raise _scene_error(f"{label}: the predicate must return one bool per vertex, got shape {mask.shape}")
        if not mask.any():
            raise _scene_error(f"{label}: selects no vertex (check the predicate against the geometry)")
        displacement_at(entry[1], 0.0, label)   # refused now if it fails or is not finite at t = 0
        groups.append((np.flatnonzero(mask), entry[1]))
    return groups


def displacement_at(displacement, t, label):
    """The displacement (3,) m at time t (s); SceneError naming ``label`` when there is none."""
    return evaluate(label, displacement, t, "displacement (3,) m")


class Prescribed:
    """groups: prescribed_groups' list. Arrays: prescribed_vertex (M,) 2 ints: a moved vertex and
    its entry, prescribed_count M of them (counts[PRESCRIBED]); prescribed_path (PATH_CAPACITY,
    G, 2) 3: each entry's u (m) and u' (m/s) at the ends of the launch's steps."""

    def __init__(self, model, state, groups):
        self.model, self.state = model, state
        self.displacements = [displacement for _, displacement in groups]
        self.count = len(groups)
        vertices = np.concatenate([v for v, _ in groups]) if groups else np.zeros(0, np.int32)
        owners = np.concatenate([np.full(len(v), k) for k, (v, _) in enumerate(groups)]) if groups else np.zeros(0)
        self.prescribed_count = len(vertices)
        self.prescribed_vertex = upload(np.stack([vertices, owners], axis=1).reshape(-1, 2), "int", 1)
        rows = PATH_CAPACITY if self.count else 1
        self.prescribed_path = zeros((rows, max(self.count, 1), 2), element=(3,))

    def arrays(self):
        return dict(prescribed_vertex=self.prescribed_vertex, prescribed_path=self.prescribed_path)

    def at(self, k, t):
        return displacement_at(self.displacements[k], t, f"Simulation.prescribed[{k}]")

    def place(self, time, dt=None, steps=1):
        """Upload u and u' at the ends of ``steps`` steps of dt from ``time`` (s); without dt,
        u at ``time`` standing still (a static solve, and the reset)."""
        if not self.count:
            return
        rows = min(steps, PATH_CAPACITY) if dt is not None else 1
        path = np.zeros((self.prescribed_path.shape[0], self.count, 2, 3))   # displacement, velocity
        for g in range(self.count):
            for k in range(rows):
                end = time + (k + 1) * dt if dt is not None else time
                path[k, g, 0] = self.at(g, end)
                if dt is not None:
                    path[k, g, 1] = (path[k, g, 0] - self.at(g, end - dt)) / dt
            path[rows:, g] = path[rows - 1, g]
        self.prescribed_path.from_numpy(as_real(path))

    def reset(self):
        """The moved vertices at u(0) with the velocity u'(0) (a forward difference over
        START_STEP, in float64 on the host): the first step's viscous stress sees the path's
        own velocity, not a jump from rest."""
        if self.count:
            rows = self.prescribed_path.shape[0]
            start = np.array([self.at(g, 0.0) for g in range(self.count)])
            velocity = (np.array([self.at(g, START_STEP) for g in range(self.count)]) - start) / START_STEP
            path = np.stack([start, velocity], axis=1)   # (G, 2, 3)
            self.prescribed_path.from_numpy(as_real(np.broadcast_to(path, (rows,) + path.shape)))
            _apply_first(self.prescribed_count, self.prescribed_vertex, self.prescribed_path, self.model.vertex_rest,
                         self.state.x, self.state.v)


@ti.func
def apply_prescribed(step, prescribed_count, prescribed_vertex: ti.template(), prescribed_path: ti.template(),
                     vertex_rest: ti.template(), x: ti.template(), v: ti.template()):
    """The moved vertices where the path puts them at the end of step ``step`` of the launch.
    Serial: a few flops a vertex, less than the thread pool's hand-off (which an empty parallel
    loop pays too)."""
    ti.loop_config(serialize=True)
    for k in range(prescribed_count):
        i, g = prescribed_vertex[k][0], prescribed_vertex[k][1]
        x[i] = vertex_rest[i] + prescribed_path[step, g, 0]
        v[i] = prescribed_path[step, g, 1]


@ti.kernel
def _apply_first(prescribed_count: ti.i32, prescribed_vertex: ti.types.ndarray(), prescribed_path: ti.types.ndarray(),
                 vertex_rest: ti.types.ndarray(), x: ti.types.ndarray(), v: ti.types.ndarray()):
    apply_prescribed(0, prescribed_count, prescribed_vertex, prescribed_path, vertex_rest, x, v)
