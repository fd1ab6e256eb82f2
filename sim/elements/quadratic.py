"""The quadratic (10-node) tetrahedron on the hierarchy (docs/method.md): corners plus the
level-(L+1) vertices at its edge midpoints; sim.elements.shape is its numpy twin.

Array arguments (the body's arrays, sim.model and sim.state): x, v (N,) vec3 positions m and
velocities m/s; tet_nodes (T,) 10 vertex ids (corners, then edge nodes 01, 02, 03, 12, 13,
23); tet_Dm_inv (T,) 3x3, 1/m; tet_rest_volume (T,) m^3; tet_constants (T,) row of the
constants tables constants_C, constants_D (K,) 6x6 Pa, Pa s and constants_stiffness (K,) Pa;
tet_strain (T, 5) Voigt Green strain, the mean of the 4 quadrature points then each point's;
node_force (T, 10) vec3 N, per active slot.
"""
import taichi as ti

from hierarchy.tree import TET_FACES
from sim.active_set import constrained_value
from sim.backend import inline_func, shared_func
from sim.elements.shape import (CORNER_MASS_FRACTION, EDGE_MASS_FRACTION, QUADRATURE_A, QUADRATURE_B,
                                QUADRATURE_WEIGHT)
from sim.elements.stress import green_strain, stable_pk1, strain_voigt, viscous_pk2

EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))   # edge node 4 + k sits on EDGES[k]
# At corner c: grad N_c = 3 g_c, the other corners' -g_a, and the edge node (c, m)'s 4 g_m (all
# others vanish); CORNER_EDGES[c]: (edge node, m) for the edges at c.
CORNER_EDGES = tuple(tuple((4 + k, j if c == i else i) for k, (i, j) in enumerate(EDGES) if c in (i, j))
                     for c in range(4))
# F at node n as a combination of the corners' F (F is linear): itself, or the mean of the edge's two
NODE_CORNER_WEIGHTS = tuple(tuple(float(c == n) for c in range(4)) for n in range(4)) + \
    tuple(tuple(0.5 * (c in edge) for c in range(4)) for edge in EDGES)
# The nodes that take a face's pressure: the edge nodes of face m (its corners other than m)
FACE_EDGE_NODES = tuple(tuple(4 + EDGES.index(tuple(sorted((int(f[i]), int(f[j]))))) for i, j in ((0, 1), (0, 2), (1, 2)))
                        for f in TET_FACES)

nd = ti.types.ndarray()


@ti.func
def _gather(t, q: ti.template(), tet_nodes: ti.template()):
    """(3, 10) node values of array q on tet t."""
    n = tet_nodes[t]
    out = ti.Matrix.zero(float, 3, 10)
    for a in ti.static(range(10)):
        value = q[n[a]]
        for c in ti.static(range(3)):
            out[c, a] = value[c]
    return out


@ti.func
def _barycentric_gradients(Dm_inv):
    """(4, 3) gradients of l_0..l_3, 1/m: the rows of Dm^-1, and minus their sum."""
    g = ti.Matrix.zero(float, 4, 3)
    for c in ti.static(range(3)):
        for r in ti.static(range(3)):
            g[r + 1, c] = Dm_inv[r, c]
        g[0, c] = -(Dm_inv[0, c] + Dm_inv[1, c] + Dm_inv[2, c])
    return g


@ti.func
def _quadrature_point(q):
    """Barycentric coordinates of quadrature point q: A on corner q, B elsewhere."""
    l = ti.Vector.zero(float, 4)
    for i in ti.static(range(4)):
        l[i] = ti.select(i == q, QUADRATURE_A, QUADRATURE_B)
    return l


@ti.func
def _shape_gradients(g, l):
    """(10, 3) gradients of N_a at barycentric coordinates l, from the barycentric gradients g, 1/m."""
    G = ti.Matrix.zero(float, 10, 3)
    for i in ti.static(range(4)):
        for c in ti.static(range(3)):
            G[i, c] = (4.0 * l[i] - 1.0) * g[i, c]
    for k in ti.static(range(6)):
        i, j = EDGES[k]
        for c in ti.static(range(3)):
            G[4 + k, c] = 4.0 * (l[i] * g[j, c] + l[j] * g[i, c])
    return G


@ti.func
def _column(M, a: ti.template()):
    return ti.Vector([M[0, a], M[1, a], M[2, a]])


@ti.func
def _row(M, a: ti.template()):
    return ti.Vector([M[a, 0], M[a, 1], M[a, 2]])


@ti.func
def _corner_gradient(X, g, c: ti.template()):
    """F at corner c: X (3, 10) node positions, g (4, 3) barycentric gradients."""
    F = ti.Matrix.zero(float, 3, 3)
    for a in ti.static(range(4)):
        F += (3.0 if a == c else -1.0) * _column(X, a).outer_product(_row(g, a))
    for edge in ti.static(CORNER_EDGES[c]):
        F += 4.0 * _column(X, edge[0]).outer_product(_row(g, edge[1]))
    return F


def _forces(t: ti.i32, k: ti.i32, scale: float, x: nd, v: nd, tet_nodes: nd, tet_Dm_inv: nd, tet_rest_volume: nd,
            tet_constants: nd, constants_C: nd, constants_D: nd, constants_stiffness: nd, tet_strain: nd,
            node_force: nd):
    """Tet t's strains into tet_strain[t, :] and its nodal forces f_a = -sum_q (V / 4) P_q grad N_a(q),
    times ``scale``, into node_force[k, :] (k its active slot). P: the inversion-safe and the
    viscous stress at each point."""
    X = _gather(t, x, tet_nodes)
    X_dot = _gather(t, v, tet_nodes)
    row = tet_constants[t]
    C, D, stiffness = constants_C[row], constants_D[row], constants_stiffness[row]
    weight = QUADRATURE_WEIGHT * tet_rest_volume[t]
    g = _barycentric_gradients(tet_Dm_inv[t])
    forces = ti.Matrix.zero(float, 3, 10)
    mean = ti.Vector.zero(float, 6)
    for q in range(4):  # a runtime loop: one copy of the stress code
        G = _shape_gradients(g, _quadrature_point(q))
        F = X @ G
        e = strain_voigt(green_strain(F))
        tet_strain[t, 1 + q] = e
        mean += QUADRATURE_WEIGHT * e
        P = stable_pk1(F, C, stiffness) + F @ viscous_pk2(F, X_dot @ G, D)
        forces -= weight * P @ G.transpose()
    tet_strain[t, 0] = mean
    for a in ti.static(range(10)):
        node_force[k, a] = scale * ti.Vector([forces[0, a], forces[1, a], forces[2, a]])


def _mean_strain(t: ti.i32, x: nd, tet_nodes: nd, tet_Dm_inv: nd) -> "vec6":
    """Mean Green strain (Voigt) of tet t's 4 quadrature points at positions x."""
    X = _gather(t, x, tet_nodes)
    g = _barycentric_gradients(tet_Dm_inv[t])
    mean = ti.Vector.zero(float, 6)
    for q in range(4):
        mean += QUADRATURE_WEIGHT * strain_voigt(green_strain(X @ _shape_gradients(g, _quadrature_point(q))))
    return mean


def _energy(t: ti.i32, x: nd, tet_nodes: nd, tet_Dm_inv: nd, tet_rest_volume: nd, tet_constants: nd,
            constants_C: nd) -> float:
    """StVK strain energy of tet t by the 4-point rule, J (no inversion treatment)."""
    X = _gather(t, x, tet_nodes)
    C = constants_C[tet_constants[t]]
    g = _barycentric_gradients(tet_Dm_inv[t])
    total = 0.0
    for q in range(4):
        e = strain_voigt(green_strain(X @ _shape_gradients(g, _quadrature_point(q))))
        total += QUADRATURE_WEIGHT * 0.5 * e.dot(C @ e)
    return tet_rest_volume[t] * total


def _children_agree(p: ti.i32, e_parent: "vec6", agreement: float, coarsen_tol: float, x: nd, tet_first_child: nd,
                    tet_nodes: nd, tet_rest_volume: nd, vertex_master: nd, vertex_master_weight: nd, tet_strain: nd,
                    tet_constants: nd, constants_range: nd) -> ti.i32:
    """Paper 5 (iii): coarsening drops the children's edge nodes, so parent p's 8 children agree
    with it when those nodes deviate from p's quadratic interpolant by at most coarsen_tol x
    agreement (a strain) x p's size (docs/method.md). (e_parent and the strain arrays are the
    linear element's measure, unused here.)"""
    allowed = coarsen_tol * agreement * ti.pow(tet_rest_volume[p], 1.0 / 3.0)
    ok = 1
    c0 = tet_first_child[p]
    for j in range(8):
        for n in ti.static(range(4, 10)):
            i = tet_nodes[c0 + j][n]
            if (x[i] - constrained_value(i, x, vertex_master, vertex_master_weight)).norm() > allowed:
                ok = 0
    return ok


class QuadraticTet:
    """Shape gradients from Dm^-1, the 4-point rule (weights V / 4), at each point the Green
    strain, the inversion-safe and the viscous stress; HRZ lumped masses. tet_strain holds
    the mean of the 4 points' strains, then each point's (the level selection condition is
    checked at every point)."""
    name = "quadratic"
    node_count = 10
    strain_count = 5      # columns of tet_strain
    face_load_nodes = FACE_EDGE_NODES
    forces = shared_func(_forces)
    energy = shared_func(_energy)
    # inlined: the switching passes call both, beside the forces in the serial step kernel
    mean_strain = inline_func(_mean_strain)
    children_agree = inline_func(_children_agree)

    @staticmethod
    @ti.func
    def mass_fraction(j):
        return ti.select(j < 4, CORNER_MASS_FRACTION, EDGE_MASS_FRACTION)

    @staticmethod
    @ti.func
    def shape_values(l):
        """(10,) N_a at barycentric coordinates l (a 4-vector): l_c (2 l_c - 1) at the corners,
        4 l_i l_j at the edge nodes (sim.elements.shape.shape_values, in numpy)."""
        N = ti.Vector.zero(float, 10)
        for c in ti.static(range(4)):
            N[c] = l[c] * (2.0 * l[c] - 1.0)
        for k in ti.static(range(6)):
            N[4 + k] = 4.0 * l[EDGES[k][0]] * l[EDGES[k][1]]
        return N

    @staticmethod
    @ti.func
    def node_strains(t, x: ti.template(), tet_nodes: ti.template(), tet_Dm_inv: ti.template()):
        """(6, 10): the Green strain (Voigt) of tet t's own field at each of its nodes, from the
        deformation gradient at its 4 corners (F is linear over the tet): what the recovery
        indicator compares across elements. Straight-line code, so shared functions may call it."""
        X = _gather(t, x, tet_nodes)
        g = _barycentric_gradients(tet_Dm_inv[t])
        corners = (_corner_gradient(X, g, 0), _corner_gradient(X, g, 1), _corner_gradient(X, g, 2),
                   _corner_gradient(X, g, 3))
        out = ti.Matrix.zero(float, 6, 10)
        for n in ti.static(range(10)):
            F = ti.Matrix.zero(float, 3, 3)
            for c in ti.static(range(4)):
                if ti.static(NODE_CORNER_WEIGHTS[n][c] != 0.0):
                    F += NODE_CORNER_WEIGHTS[n][c] * corners[c]
            e = strain_voigt(green_strain(F))
            for r in ti.static(range(6)):
                out[r, n] = e[r]
        return out
