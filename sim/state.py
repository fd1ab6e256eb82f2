"""The state: what a step changes (positions, velocities, the active cut, strains)."""
import numpy as np
import taichi as ti


@ti.data_oriented
class State:
    """Per vertex: x (m), v (m/s); per tet: tet_active (0/1, exactly one active tet on every
    root-to-leaf path, DESIGN 6.1) and tet_strain (Voigt Green strain of the last force pass,
    meaningful on active tets). initial_velocity (3,) m/s is given to every free vertex by reset."""

    def __init__(self, model, initial_velocity=(0.0, 0.0, 0.0)):
        self.model = model
        self.initial_velocity = np.asarray(initial_velocity, dtype=np.float64)
        self.x = ti.Vector.field(3, float, model.vertex_count)
        self.v = ti.Vector.field(3, float, model.vertex_count)
        self.tet_active = ti.field(ti.i32, model.tet_count)
        self.tet_strain = ti.Vector.field(6, float, model.tet_count)

    def reset(self, level):
        """Rest shape, the initial velocity on free vertices, no strain, every tet of ``level`` active."""
        self.x.copy_from(self.model.vertex_rest)
        free = 1.0 - self.model.fixed[:, None]
        self.v.from_numpy(self.model.as_real(free * self.initial_velocity[None, :]))
        self.tet_strain.fill(0.0)
        self._activate_level(level)

    @ti.kernel
    def _activate_level(self, level: ti.i32):
        for t in self.tet_active:
            self.tet_active[t] = 1 if self.model.tet_level[t] == level else 0
