"""Contact and boundary conditions applied in the integration (DESIGN.md 3).

Fixed vertices are held by leaving them out of the free list (sim.active_set); the
ground is a plane y = height that the vertices are projected onto.
"""
import taichi as ti


@ti.data_oriented
class GroundPlane:
    """Projection contact with the plane y = height (m), or nothing when height is None.

    friction in [0, 1]: the fraction of the tangential velocity removed per step in contact.
    """

    def __init__(self, height=None, friction=0.5):
        self.present = height is not None
        self.height = float(height) if self.present else 0.0
        self.friction = float(friction)

    @ti.func
    def project(self, x, v):
        """(x, v) of a vertex after contact: no penetration, no velocity into the ground."""
        if ti.static(self.present):
            if x[1] < self.height:
                x[1] = self.height
                if v[1] < 0.0:
                    v[1] = 0.0
                v[0] *= 1.0 - self.friction
                v[2] *= 1.0 - self.friction
        return x, v
