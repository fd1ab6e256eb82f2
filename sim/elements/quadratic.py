"""The quadratic (10-node) tetrahedron on the hierarchy (DESIGN.md 3.1): corners plus the
level-(L+1) vertices at its edge midpoints; sim.elements.shape is its numpy twin."""
import taichi as ti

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


@ti.data_oriented
class QuadraticTet:
    """Shape gradients from Dm^-1, the 4-point rule (weights V / 4), at each point the Green
    strain, the inversion-safe and the viscous stress; f_a = -sum_q (V / 4) P_q grad N_a(q);
    HRZ lumped masses. tet_strain holds the mean of the 4 points' strains, point_strain
    (T, 4) each point's (the level selection condition is checked at every point)."""
    name = "quadratic"
    node_count = 10

    def __init__(self, model, state):
        self.model, self.state = model, state
        self.tet_nodes = model.tet_nodes
        self.point_strain = ti.Vector.field(6, float, (model.tet_count, 4))

    @ti.func
    def mass_fraction(self, j):
        return ti.select(j < 4, CORNER_MASS_FRACTION, EDGE_MASS_FRACTION)

    @ti.func
    def shape_values(self, l):
        """(10,) N_a at barycentric coordinates l (a 4-vector): l_c (2 l_c - 1) at the corners,
        4 l_i l_j at the edge nodes (sim.elements.shape.shape_values, in numpy)."""
        N = ti.Vector.zero(float, 10)
        for c in ti.static(range(4)):
            N[c] = l[c] * (2.0 * l[c] - 1.0)
        for k in ti.static(range(6)):
            N[4 + k] = 4.0 * l[EDGES[k][0]] * l[EDGES[k][1]]
        return N

    @ti.func
    def _quadrature_point(self, q):
        """Barycentric coordinates of quadrature point q: A on corner q, B elsewhere."""
        l = ti.Vector.zero(float, 4)
        for i in ti.static(range(4)):
            l[i] = ti.select(i == q, QUADRATURE_A, QUADRATURE_B)
        return l

    @ti.func
    def _barycentric_gradients(self, t):
        """(4, 3) gradients of l_0..l_3 on tet t, 1/m: the rows of Dm^-1, and minus their sum."""
        Dm_inv = self.model.tet_Dm_inv[t]
        g = ti.Matrix.zero(float, 4, 3)
        for c in ti.static(range(3)):
            for r in ti.static(range(3)):
                g[r + 1, c] = Dm_inv[r, c]
            g[0, c] = -(Dm_inv[0, c] + Dm_inv[1, c] + Dm_inv[2, c])
        return g

    @ti.func
    def _shape_gradients(self, g, l):
        """(10, 3) gradients of N_a at barycentric coordinates l (a 4-vector), from the
        barycentric gradients g (4, 3), 1/m."""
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
    def _gather(self, t, q: ti.template()):
        """(3, 10) node values of field q on tet t."""
        n = self.tet_nodes[t]
        out = ti.Matrix.zero(float, 3, 10)
        for a in ti.static(range(10)):
            value = q[n[a]]
            for c in ti.static(range(3)):
                out[c, a] = value[c]
        return out

    @ti.func
    def node_strain(self, t, j):
        """Green strain (Voigt) of tet t's own field at its node j (0..3 corners, 4..9 edge
        midpoints) from the shape functions' gradients there: what the recovery indicator
        compares across elements, which it takes from corner_gradients and corner_strain (one
        gather for all 10 nodes); tests/test_quadratic.py checks both against exact strains."""
        l = ti.Vector.zero(float, 4)
        for i in ti.static(range(4)):
            l[i] = ti.select(i == j, 1.0, 0.0)
        for k in ti.static(range(6)):
            if j == 4 + k:
                l[EDGES[k][0]] = 0.5
                l[EDGES[k][1]] = 0.5
        G = self._shape_gradients(self._barycentric_gradients(t), l)
        return strain_voigt(green_strain(self._gather(t, self.state.x) @ G))

    @ti.func
    def corner_gradients(self, t):
        """The deformation gradient F at the 4 corners of tet t from one gather. F is linear over
        a quadratic tet, so these give it everywhere (corner_strain)."""
        X = self._gather(t, self.state.x)
        g = self._barycentric_gradients(t)
        return _corner_gradient(X, g, 0), _corner_gradient(X, g, 1), _corner_gradient(X, g, 2), \
            _corner_gradient(X, g, 3)

    @ti.func
    def corner_strain(self, F0, F1, F2, F3, j):
        """Green strain (Voigt) at node j (0..3 corners, 4..9 edge midpoints) from the corner
        gradients (corner_gradients): node_strain(t, j) up to round-off, without a gather."""
        w = ti.Vector.zero(float, 4)   # F at node j = sum_c w_c F_c
        for n in ti.static(range(10)):
            if j == n:
                for c in ti.static(range(4)):
                    w[c] = NODE_CORNER_WEIGHTS[n][c]
        return strain_voigt(green_strain(w[0] * F0 + w[1] * F1 + w[2] * F2 + w[3] * F3))

    @ti.func
    def strain(self, t):
        """Mean Green strain (Voigt) of the 4 quadrature points at the current positions."""
        X = self._gather(t, self.state.x)
        g = self._barycentric_gradients(t)
        mean = ti.Vector.zero(float, 6)
        for q in range(4):  # a runtime loop: one copy of the stress code to compile
            mean += QUADRATURE_WEIGHT * strain_voigt(green_strain(X @ self._shape_gradients(g, self._quadrature_point(q))))
        return mean

    @ti.func
    def strain_and_forces(self, t, k, node_force: ti.template()):
        model = self.model
        X = self._gather(t, self.state.x)
        Xdot = self._gather(t, self.state.v)
        row = model.tet_constants[t]
        C, D, stiffness = model.constants_C[row], model.constants_D[row], model.constants_stiffness[row]
        weight = QUADRATURE_WEIGHT * model.tet_rest_volume[t]
        g = self._barycentric_gradients(t)
        forces = ti.Matrix.zero(float, 3, 10)
        mean = ti.Vector.zero(float, 6)
        for q in range(4):  # a runtime loop: one copy of the stress code to compile
            G = self._shape_gradients(g, self._quadrature_point(q))
            F = X @ G
            e = strain_voigt(green_strain(F))
            self.point_strain[t, q] = e
            mean += QUADRATURE_WEIGHT * e
            P = stable_pk1(F, C, stiffness) + F @ viscous_pk2(F, Xdot @ G, D)
            forces -= weight * P @ G.transpose()
        self.state.tet_strain[t] = mean
        for a in ti.static(range(10)):
            node_force[k, a] = ti.Vector([forces[0, a], forces[1, a], forces[2, a]])

    @ti.func
    def energy(self, t):
        """StVK strain energy of tet t by the 4-point rule, J."""
        X = self._gather(t, self.state.x)
        C = self.model.constants_C[self.model.tet_constants[t]]
        g = self._barycentric_gradients(t)
        total = 0.0
        for q in range(4):  # a runtime loop: one copy of the stress code to compile
            e = strain_voigt(green_strain(X @ self._shape_gradients(g, self._quadrature_point(q))))
            total += QUADRATURE_WEIGHT * 0.5 * e.dot(C @ e)
        return self.model.tet_rest_volume[t] * total


@ti.func
def _column(M, a: ti.template()):
    return ti.Vector([M[0, a], M[1, a], M[2, a]])


@ti.func
def _row(M, a: ti.template()):
    return ti.Vector([M[a, 0], M[a, 1], M[a, 2]])


@ti.func
def _corner_gradient(X, g, c: ti.template()):
    """F at corner c of a quadratic tet: X (3, 10) node positions, g (4, 3) barycentric gradients."""
    F = ti.Matrix.zero(float, 3, 3)
    for a in ti.static(range(4)):
        F += (3.0 if a == c else -1.0) * _column(X, a).outer_product(_row(g, a))
    for edge in ti.static(CORNER_EDGES[c]):
        F += 4.0 * _column(X, edge[0]).outer_product(_row(g, edge[1]))
    return F
