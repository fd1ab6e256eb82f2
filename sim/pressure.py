"""Surface pressure (Simulation.loads' SurfacePressure): a follower load on marked boundary faces.

Each tet of every level knows which of its body-surface faces (hierarchy.tree's
tet_surface_faces) carry a pressure, chosen by their rest centroids. While the
tet is active, each step puts -p A n on the face, with A n the area vector of its corner
triangle at the current positions, pointing out of the tet: a third on each corner (linear
elements) or each edge node (quadratic: the consistent load of a flat 6-node triangle puts
none on the corners). The force pass adds it to the tet's nodal forces (sim.forces).
"""
import numpy as np
import taichi as ti

from hierarchy.tree import TET_FACES
from sim.elements.quadratic import EDGES

FACES = tuple(tuple(int(c) for c in face) for face in TET_FACES)   # face m: the corners other than m
# the nodes that take face m's load: its corners (linear), its edge nodes (quadratic)
FACE_EDGE_NODES = tuple(tuple(4 + EDGES.index(tuple(sorted((f[i], f[j])))) for i, j in ((0, 1), (0, 2), (1, 2)))
                        for f in FACES)
NO_LOAD = -1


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


@ti.data_oriented
class PressureForces:
    """tet_face_load (T, 4): the pressure index per face, or NO_LOAD; value (P,) Pa, set by the host."""

    def __init__(self, model, state, element, faces, count):
        self.model, self.state = model, state
        self.quadratic = element.node_count == 10
        self.tet_face_load = ti.Vector.field(4, ti.i32, model.tet_count)
        self.tet_face_load.from_numpy(np.asarray(faces, dtype=np.int32))
        self.value = ti.field(float, max(count, 1))

    def set(self, pressures):
        """The pressures (Pa) now, one per SurfacePressure."""
        self.value.from_numpy(self.model.as_real(pressures))

    @ti.func
    def add(self, t, k, node_force: ti.template()):
        """Tet t's face pressures into its nodal forces node_force[k, :], N."""
        x, corner = ti.static(self.state.x, self.model.tet_vertices)
        for m in ti.static(range(4)):
            load = self.tet_face_load[t][m]
            if load != NO_LOAD:
                a, b, c = ti.static(FACES[m])
                pa, pb, pc = x[corner[t][a]], x[corner[t][b]], x[corner[t][c]]
                area = 0.5 * (pb - pa).cross(pc - pa)
                if area.dot(pa - x[corner[t][m]]) < 0.0:   # out of the tet, even if it inverted
                    area = -area
                share = -self.value[load] * area / 3.0
                for node in ti.static(FACE_EDGE_NODES[m] if self.quadratic else FACES[m]):
                    node_force[k, node] += share
