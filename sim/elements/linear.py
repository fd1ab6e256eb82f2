"""The linear (4-node, constant-strain) tetrahedron: the paper's element as published."""
import taichi as ti

from sim.elements.stress import deformation_gradient, green_strain, stable_pk1, strain_voigt, viscous_pk2


@ti.data_oriented
class LinearTet:
    """Nodes are the tet's 4 corners; one quadrature point (the rule is exact: F is constant);
    lumped mass rho V / 4 per corner. Forces H = -V P Dm^-T on corners 1..3, corner 0 gets
    minus their sum (DESIGN.md 3)."""
    name = "linear"
    node_count = 4

    def __init__(self, model, state):
        self.model, self.state = model, state
        self.tet_nodes = model.tet_vertices

    @ti.func
    def mass_fraction(self, j):
        return 0.25

    @ti.func
    def shape_values(self, l):
        """(4,) N_a at barycentric coordinates l: the coordinates themselves."""
        return l

    @ti.func
    def strain(self, t):
        """Voigt Green strain of tet t at the current positions."""
        x, n = ti.static(self.state.x, self.model.tet_vertices)
        F = deformation_gradient(x[n[t][0]], x[n[t][1]], x[n[t][2]], x[n[t][3]], self.model.tet_Dm_inv[t])
        return strain_voigt(green_strain(F))

    @ti.func
    def strain_and_forces(self, t, k, node_force: ti.template()):
        """Strain of tet t into state.tet_strain[t]; its nodal forces into node_force[k, j].

        Written out rather than returned: with Taichi's fast math, returning the forces
        from a function changes the generated arithmetic (and so the last bits)."""
        x, v = ti.static(self.state.x, self.state.v)
        model = self.model
        a, b, c, d = model.tet_vertices[t][0], model.tet_vertices[t][1], model.tet_vertices[t][2], model.tet_vertices[t][3]
        Dm_inv = model.tet_Dm_inv[t]
        F = deformation_gradient(x[a], x[b], x[c], x[d], Dm_inv)
        F_dot = deformation_gradient(v[a], v[b], v[c], v[d], Dm_inv)
        row = model.tet_constants[t]
        self.state.tet_strain[t] = strain_voigt(green_strain(F))
        P = stable_pk1(F, model.constants_C[row], model.constants_stiffness[row])
        P += F @ viscous_pk2(F, F_dot, model.constants_D[row])
        H = -model.tet_rest_volume[t] * P @ Dm_inv.transpose()
        f1 = ti.Vector([H[0, 0], H[1, 0], H[2, 0]])
        f2 = ti.Vector([H[0, 1], H[1, 1], H[2, 1]])
        f3 = ti.Vector([H[0, 2], H[1, 2], H[2, 2]])
        node_force[k, 0] = -(f1 + f2 + f3)
        node_force[k, 1] = f1
        node_force[k, 2] = f2
        node_force[k, 3] = f3

    @ti.func
    def energy(self, t):
        """StVK strain energy of tet t, J."""
        e = self.strain(t)
        return 0.5 * self.model.tet_rest_volume[t] * e.dot(self.model.constants_C[self.model.tet_constants[t]] @ e)
