"""An independent static FEM reference on scikit-fem, for checking the project's P1 and P2 tets.

Small-strain linear elasticity K u = f on exactly the project's mesh and node numbering, with the
project's Voigt convention (docs/method.md): order (xx, yy, zz, yz, xz, xy), engineering shear
strains. Nothing here shares code with the project (numpy, scipy and skfem only), so agreement
with it is evidence, not a tautology.
"""
import numpy as np
from skfem import Basis, BilinearForm, ElementTetP1, ElementTetP2, ElementVector, MeshTet, condense
from skfem.helpers import dot

# Tet edges in the project's order (corner indices of a tet); edge_nodes[:, k] sits on EDGES[k].
EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def _engineering_strain(g):
    """(6, ...) Voigt strain (e_xx, e_yy, e_zz, 2e_yz, 2e_xz, 2e_xy) of a (3, 3, ...) gradient
    g[i, j] = du_i / dx_j (skfem's layout)."""
    return np.array([g[0, 0], g[1, 1], g[2, 2],
                     g[1, 2] + g[2, 1], g[0, 2] + g[2, 0], g[0, 1] + g[1, 0]])


@BilinearForm
def _elasticity(u, v, w):
    # Integrand eps(v)^T C eps(u); w.C is (6, 6, elements, quadrature points).
    return np.einsum("ij...,i...,j...->...", w.C, _engineering_strain(v.grad), _engineering_strain(u.grad))


@BilinearForm
def _unit_mass(u, v, w):
    return dot(u, v)


def _assemble(vertices, tets, C, order, edge_nodes, density=None):
    """Stiffness K (skfem DOFs) and dof_of (N, 3): the DOF of each component at each project
    vertex, -1 where the vertex is not a node. With a density (kg/m^3): (K, M, dof_of), M the
    consistent mass matrix."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tets = np.asarray(tets, dtype=np.int64)
    N, T = len(vertices), len(tets)
    C = np.broadcast_to(np.asarray(C, dtype=np.float64), (T, 6, 6))
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, got {order}")

    # skfem wants no unused vertices: renumber the corners actually used.
    corners, t_local = np.unique(tets, return_inverse=True)
    t_local = t_local.reshape(T, 4)
    mesh = MeshTet(np.ascontiguousarray(vertices[corners].T), np.ascontiguousarray(t_local.T))
    element = ElementVector(ElementTetP1() if order == 1 else ElementTetP2())
    # The stiffness integrand is a polynomial of degree 2 (order - 1): intorder 2 is exact for both.
    basis = Basis(mesh, element, intorder=2)
    # Per-element C, constant over each element's quadrature points.
    Cw = np.ascontiguousarray(np.broadcast_to(np.moveaxis(C, 0, -1)[..., None], (6, 6, T, basis.X.shape[-1])))
    K = _elasticity.assemble(basis, C=Cw)

    dof_of = np.full((N, 3), -1, dtype=np.int64)
    dof_of[corners] = basis.nodal_dofs.T
    if order == 2:
        if edge_nodes is None:
            raise ValueError("order 2 needs edge_nodes (T, 6)")
        edge_nodes = np.asarray(edge_nodes, dtype=np.int64).reshape(T, 6)
        # Match by topology, not coordinates: an edge is its sorted pair of skfem vertex ids.
        pairs = np.sort(t_local[:, EDGES], axis=-1).reshape(-1, 2)
        node_of_pair = {}
        for (a, b), node in zip(pairs.tolist(), edge_nodes.reshape(-1).tolist()):
            if node_of_pair.setdefault((a, b), node) != node:
                raise ValueError(f"edge {corners[a]}-{corners[b]} has two different edge nodes")
        nodes = np.array([node_of_pair[(a, b)] for a, b in np.sort(mesh.edges, axis=0).T.tolist()])
        if len(np.unique(nodes)) != len(nodes) or np.isin(nodes, corners).any():
            raise ValueError("edge_nodes must be distinct vertices, none of them a corner")
        dof_of[nodes] = basis.edge_dofs.T
    if density is not None:
        # the mass integrand has degree 2 x order: a basis of the same DOFs integrating it exactly
        exact = Basis(mesh, element, intorder=2 * order)
        return K, density * _unit_mass.assemble(exact), dof_of
    return K, dof_of


# Above this many unknowns a direct solve of a 3D stiffness fills in badly (56k unknowns of
# quadratic tets: 41 s in SuperLU, 7.5 s in Jacobi-preconditioned CG to 6e-12 of its answer).
DIRECT_MAX_UNKNOWNS = 20000


def _solve_spd(A, b):
    """x of A x = b, A symmetric positive definite (a held stiffness): a direct solve of small
    systems, conjugate gradients with the diagonal as preconditioner of large ones, with the
    residual checked."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import cg, spsolve
    A = sp.csr_matrix(A)
    if A.shape[0] <= DIRECT_MAX_UNKNOWNS:
        return spsolve(A.tocsc(), b)
    x, info = cg(A, b, rtol=1e-11, maxiter=20 * A.shape[0], M=sp.diags(1.0 / A.diagonal()))
    residual = np.linalg.norm(A @ x - b) / np.linalg.norm(b)
    if info != 0 or residual > 1e-9:
        raise RuntimeError(f"conjugate gradients did not converge (info {info}, relative residual {residual:.1e})")
    return x


def _symmetric_inverse(A):
    """x -> A^-1 x of a sparse symmetric positive definite A, for eigsh's shift-invert: SuperLU
    in symmetric mode (diagonal pivots, a minimum-degree ordering of A + A^T) fills in about
    30 % less than its default and factors a 56k-unknown quadratic stiffness 2x faster."""
    from scipy.sparse.linalg import LinearOperator, splu
    factor = splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    return LinearOperator(A.shape, matvec=factor.solve, dtype=A.dtype)


def first_frequencies(vertices, tets, C, density, fixed, order=1, edge_nodes=None, count=3):
    """The ``count`` lowest angular frequencies (rad/s) of free vibration about the rest shape with
    the ``fixed`` nodes held: the generalized eigenproblem K phi = omega^2 M phi with the
    consistent mass matrix (shift-invert about 0). Arguments as in static_displacement.
    Returns (omega (count,), modes (count, N, 3)): each mode's nodal displacement at the project's
    vertices (0 where not a node), mass-normalized (phi^T M phi = 1)."""
    from scipy.sparse.linalg import eigsh
    K, M, dof_of = _assemble(vertices, tets, C, order, edge_nodes, density=density)
    used = dof_of[:, 0] >= 0
    held = np.zeros(K.shape[0], dtype=bool)
    held[dof_of[used & np.asarray(fixed, dtype=bool)].reshape(-1)] = True
    free = np.flatnonzero(~held)
    stiffness = K[free][:, free].tocsc()
    eigenvalues, vectors = eigsh(stiffness, k=count, M=M[free][:, free].tocsc(), sigma=0.0, which="LM",
                                 OPinv=_symmetric_inverse(stiffness))
    order = np.argsort(eigenvalues)
    dofs = np.zeros((K.shape[0], count))
    dofs[free] = vectors[:, order]
    modes = np.zeros((count, len(dof_of), 3))
    modes[:, used] = np.moveaxis(dofs[dof_of[used]], -1, 0)
    return np.sqrt(eigenvalues[order]), modes


def static_displacement(vertices, tets, C, nodal_load, fixed, order=1, edge_nodes=None, prescribed=None):
    """Small-strain linear-elastic static solution K u = f on the given tet mesh.

    vertices: (N, 3) m, every vertex of the project (extra ones not in the mesh are allowed and get 0).
    tets: (T, 4) corner vertex ids (positively oriented).
    C: (6, 6) or (T, 6, 6) Voigt stiffness, Pa, order (xx, yy, zz, yz, xz, xy) with ENGINEERING
       shear strains (gamma_yz = 2 E_yz), per tet.
    nodal_load: (N, 3) N, a force on each node (the project's lumped gravity load), applied as is
       (not a consistent load).
    fixed: (N,) bool, nodes held at their prescribed displacement.
    order: 1 (P1, nodes = corners) or 2 (P2: corners plus one node per edge).
    edge_nodes: for order 2, (T, 6) ids of the project's vertices at the edge midpoints of each
       tet, in the edge order 01, 02, 03, 12, 13, 23 (corner indices of that tet).
    prescribed: optional (N, 3) displacement of the fixed nodes, m (default zero).
    Returns u (N, 3) m at every project vertex used as a node (0 elsewhere).
    """
    K, dof_of = _assemble(vertices, tets, C, order, edge_nodes)
    used = dof_of[:, 0] >= 0
    f = np.zeros(K.shape[0])
    f[dof_of[used]] = np.asarray(nodal_load, dtype=np.float64)[used]
    x = np.zeros(K.shape[0])
    held = used & np.asarray(fixed, dtype=bool)
    if prescribed is not None:
        x[dof_of[held]] = np.asarray(prescribed, dtype=np.float64)[held]
    A, b, x, interior = condense(K, f, x=x, D=dof_of[held].reshape(-1))
    solution = x.copy()
    solution[interior] = _solve_spd(A, b)
    u = np.zeros((len(dof_of), 3))
    u[used] = solution[dof_of[used]]
    return u


def nodal_forces(vertices, tets, C, u, order=1, edge_nodes=None):
    """K u (N, 3), N: the external nodal forces that hold the displacement u (N, 3) m in
    equilibrium; the elastic forces on the nodes are -K u. 0 at vertices that are not nodes.
    Arguments as in static_displacement. The strain energy is sum(u * K u) / 2."""
    K, dof_of = _assemble(vertices, tets, C, order, edge_nodes)
    used = dof_of[:, 0] >= 0
    x = np.zeros(K.shape[0])
    x[dof_of[used]] = np.asarray(u, dtype=np.float64)[used]
    forces = np.zeros((len(dof_of), 3))
    forces[used] = (K @ x)[dof_of[used]]
    return forces
