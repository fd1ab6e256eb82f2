"""The state: what a step changes (positions, velocities, the active cut, strains)."""
import numpy as np

from sim.arrays import as_real, fill, upload, zeros


class State:
    """Per vertex: x (N,) 3, m; v (N,) 3, m/s. Per tet: tet_active (T,) 0/1, exactly one active
    tet on every root-to-leaf path; tet_strain (T, strain_count) Voigt Green strain of the last
    force pass that evaluated the tet (the element's mean, then its quadrature points'),
    meaningful on active tets. initial_velocity (3,) m/s is given to every free vertex by reset."""

    def __init__(self, model, element, initial_velocity=(0.0, 0.0, 0.0)):
        self.model = model
        self.initial_velocity = np.asarray(initial_velocity, dtype=np.float64)
        self.x = upload(model.tree.vertex_rest, element_dims=1)
        self.v = zeros(model.vertex_count, element=(3,))
        self.tet_active = zeros(model.tet_count, "int")
        self.tet_strain = zeros((model.tet_count, element.strain_count), element=(6,))

    def reset(self, level):
        """Rest shape, the initial velocity on free vertices, no strain, every tet of ``level`` active."""
        tree = self.model.tree
        self.x.from_numpy(as_real(tree.vertex_rest))
        free = 1.0 - self.model.fixed[:, None]
        self.v.from_numpy(as_real(free * self.initial_velocity[None, :]))
        fill(self.tet_strain, 0)
        self.tet_active.from_numpy((tree.tet_level == level).astype(np.int32))

    def arrays(self):
        return {name: value for name, value in vars(self).items() if hasattr(value, "arr")}
