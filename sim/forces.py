"""The force pass (DESIGN.md 3): strain, stress and nodal forces of every active tet."""
import taichi as ti

from sim.active_set import Count


@ti.data_oriented
class ElementForces:
    """Scratch of the force pass: node_force (T, node_count) per active slot and node, N;
    f (N,) the sum per vertex, N; energy, J (a 0-d reduction). pressure: sim.pressure's
    PressureForces, or None when the scene has no surface pressure."""

    def __init__(self, model, active, element, pressure=None):
        self.model, self.active, self.element = model, active, element
        self.pressure = pressure
        self.has_pressure = pressure is not None
        self.node_force = ti.Vector.field(3, float, (model.tet_count, self.element.node_count))
        self.f = ti.Vector.field(3, float, model.vertex_count)
        self.energy = ti.field(float, ())

    @ti.func
    def compute(self):
        """Element strains (kept in state.tet_strain) and forces, then the sum per vertex."""
        for k in range(self.active.counts[Count.ACTIVE]):
            self.element.strain_and_forces(self.active.active_list[k], k, self.node_force)
            if ti.static(self.has_pressure):
                self.pressure.add(self.active.active_list[k], k, self.node_force)
        for n in range(self.active.counts[Count.NEEDED]):
            i = self.active.needed_list[n]
            self.f[i] = self.active.sum_over_nodes(i, self.node_force)

    @ti.kernel
    def compute_kernel(self):
        self.compute()

    @ti.kernel
    def _elastic_energy(self):
        self.energy[None] = 0.0
        for k in range(self.active.counts[Count.ACTIVE]):
            self.energy[None] += self.element.energy(self.active.active_list[k])

    def elastic_energy(self):
        """StVK strain energy of the active set, J (no inversion treatment)."""
        self._elastic_energy()
        return float(self.energy[None])
