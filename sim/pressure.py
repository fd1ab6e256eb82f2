"""Surface pressure (Simulation.loads' SurfacePressure): a follower load on marked boundary faces.

Each tet of every level knows which of its body-surface faces (hierarchy.tree's
tet_surface_faces) carry a pressure, chosen by their rest centroids. While the
tet is active, each step puts -p A n on the face, with A n the area vector of its corner
triangle at the current positions, pointing out of the tet, shared equally by the element's
face load nodes: the face's corners (linear elements) or its edge nodes (quadratic: the
consistent load of a flat 6-node triangle puts none on the corners). The force pass adds it
to the tet's nodal forces (sim.forces).
"""
import numpy as np
import taichi as ti

from hierarchy.tree import TET_FACES
from sim.arrays import as_real, upload

FACES = tuple(tuple(int(c) for c in face) for face in TET_FACES)   # face m: the corners other than m
NO_LOAD = -1
tpl = ti.template()


def pressure_faces(tree, pressures):
    """(T, 4) int32: the index in ``pressures`` of the SurfacePressure on each tet face, or
    NO_LOAD (a later pressure wins where two select the same face)."""
    tet, face = np.nonzero(tree.tet_surface_faces)
    corners = tree.tet_vertices[tet[:, None], np.array(FACES)[face]]   # (F, 3)
    centroids = tree.vertex_rest[corners].mean(axis=1)
    level0 = tree.tet_level[tet] == 0
    out = np.full((tree.tet_count, 4), NO_LOAD, dtype=np.int32)
    for index, pressure in enumerate(pressures):
        chosen = pressure.selects(centroids, level0)
        out[tet[chosen], face[chosen]] = index
    return out


class Pressure:
    """tet_face_load (T,) 4 ints: the pressure index per face, or NO_LOAD; pressure_value (P,) Pa,
    set by the host; pressure_count P (counts[PRESSURES]; 0: the force pass adds none)."""

    def __init__(self, tree, pressures=()):
        self.pressure_count = len(pressures)
        faces = pressure_faces(tree, pressures) if pressures else np.full((1, 4), NO_LOAD)
        self.tet_face_load = upload(faces, "int", 1)
        self.pressure_value = upload(np.zeros(max(len(pressures), 1)))

    def set(self, values):
        """The pressures (Pa) now, one per SurfacePressure."""
        self.pressure_value.from_numpy(as_real(values))

    def arrays(self):
        return dict(tet_face_load=self.tet_face_load, pressure_value=self.pressure_value)


@ti.func
def add_pressure(element: tpl, t, k, scale, x: tpl, tet_nodes: tpl, tet_face_load: tpl, pressure_value: tpl,
                 node_force: tpl):
    """Tet t's face pressures times ``scale`` (its kick's, sim.forces) into its nodal forces
    node_force[k, :], N."""
    corner = tet_nodes[t]
    for m in ti.static(range(4)):
        load = tet_face_load[t][m]
        if load != NO_LOAD:
            a, b, c = ti.static(FACES[m])
            pa, pb, pc = x[corner[a]], x[corner[b]], x[corner[c]]
            area = 0.5 * (pb - pa).cross(pc - pa)
            if area.dot(pa - x[corner[m]]) < 0.0:   # out of the tet, even if it inverted
                area = -area
            share = -scale * pressure_value[load] * area / 3.0
            for node in ti.static(element.face_load_nodes[m]):
                node_force[k, node] += share
