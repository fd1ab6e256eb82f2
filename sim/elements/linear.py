"""The linear (4-node, constant-strain) tetrahedron: the paper's element as published.

Its arrays are the quadratic element's (sim.elements.quadratic), with 4 nodes a tet (its
corners) and one strain column (the constant strain).
"""
import taichi as ti

from hierarchy.tree import TET_FACES
from sim.model import UNBOUNDED
from sim.elements.stress import deformation_gradient, green_strain, stable_pk1, strain_voigt, viscous_pk2


@ti.func
def _deformation_gradient(t, q: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template()):
    n = tet_nodes[t]
    return deformation_gradient(q[n[0]], q[n[1]], q[n[2]], q[n[3]], tet_Dm_inv[t])


class LinearTet:
    """Nodes are the tet's 4 corners; one quadrature point (the rule is exact: F is constant);
    lumped mass rho V / 4 per corner. Forces H = -V P Dm^-T on corners 1..3, corner 0 gets
    minus their sum."""
    name = "linear"
    node_count = 4
    strain_count = 1
    face_load_nodes = tuple(tuple(int(c) for c in face) for face in TET_FACES)   # a face's pressure: its corners

    @staticmethod
    @ti.func
    def mass_fraction(j):
        return 0.25

    @staticmethod
    @ti.func
    def shape_values(l):
        """(4,) N_a at barycentric coordinates l: the coordinates themselves."""
        return l

    @staticmethod
    @ti.func
    def forces(t, k, scale, x: ti.template(), v: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template(),
               tet_rest_volume: ti.template(), tet_constants: ti.template(), constants_C: ti.template(),
               constants_D: ti.template(), constants_stiffness: ti.template(), tet_strain: ti.template(),
               node_force: ti.template()):
        """Tet t's strain into tet_strain[t, 0]; its nodal forces times ``scale`` into
        node_force[k, :] (k its active slot). Inlined: it is a few dozen operations besides
        the stress."""
        Dm_inv = tet_Dm_inv[t]
        F = _deformation_gradient(t, x, tet_nodes, tet_Dm_inv)
        F_dot = _deformation_gradient(t, v, tet_nodes, tet_Dm_inv)
        row = tet_constants[t]
        tet_strain[t, 0] = strain_voigt(green_strain(F))
        P = stable_pk1(F, constants_C[row], constants_stiffness[row])
        P += F @ viscous_pk2(F, F_dot, constants_D[row])
        H = -tet_rest_volume[t] * P @ Dm_inv.transpose()
        f1 = ti.Vector([H[0, 0], H[1, 0], H[2, 0]])
        f2 = ti.Vector([H[0, 1], H[1, 1], H[2, 1]])
        f3 = ti.Vector([H[0, 2], H[1, 2], H[2, 2]])
        node_force[k, 0] = scale * -(f1 + f2 + f3)
        node_force[k, 1] = scale * f1
        node_force[k, 2] = scale * f2
        node_force[k, 3] = scale * f3

    @staticmethod
    @ti.func
    def mean_strain(t, x: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template()):
        """Voigt Green strain of tet t at positions x."""
        return strain_voigt(green_strain(_deformation_gradient(t, x, tet_nodes, tet_Dm_inv)))

    @staticmethod
    @ti.func
    def energy(t, x: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template(), tet_rest_volume: ti.template(),
               tet_constants: ti.template(), constants_C: ti.template()):
        """StVK strain energy of tet t, J."""
        e = strain_voigt(green_strain(_deformation_gradient(t, x, tet_nodes, tet_Dm_inv)))
        return 0.5 * tet_rest_volume[t] * e.dot(constants_C[tet_constants[t]] @ e)

    @staticmethod
    @ti.func
    def node_strains(t, x: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template()):
        """(6, 4): the tet's constant strain at each of its corners."""
        e = strain_voigt(green_strain(_deformation_gradient(t, x, tet_nodes, tet_Dm_inv)))
        out = ti.Matrix.zero(float, 6, 4)
        for n in ti.static(range(4)):
            for r in ti.static(range(6)):
                out[r, n] = e[r]
        return out

    @staticmethod
    @ti.func
    def children_agree(p, e_parent, agreement, coarsen_tol, x: ti.template(), tet_first_child: ti.template(),
                       tet_nodes: ti.template(), tet_rest_volume: ti.template(), vertex_master: ti.template(),
                       vertex_master_weight: ti.template(), tet_strain: ti.template(), tet_constants: ti.template(),
                       constants_range: ti.template()):
        """Paper 5 (iii): parent p's 8 children agree with it when every child's strain lies
        within coarsen_tol of p's strain e_parent, per component, in units of p's admissible
        range, or of ``agreement`` (a strain) where the range is unbounded (a tet its coarse
        element reproduces says nothing about agreement)."""
        row = tet_constants[p]
        half_width = 0.5 * (constants_range[row, 1] - constants_range[row, 0])
        ok = 1
        c0 = tet_first_child[p]
        for j in range(8):
            d = tet_strain[c0 + j, 0] - e_parent
            for c in ti.static(range(6)):
                scale = ti.select(half_width[c] < 0.5 * UNBOUNDED, half_width[c], agreement)
                if ti.abs(d[c]) > coarsen_tol * scale:
                    ok = 0
        return ok
