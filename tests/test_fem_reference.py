"""Checks of the scikit-fem reference (reference/fem.py) against facts independent of it:
exact affine fields, the strain energy of the Voigt convention, rotation invariance and the
measured cantilever table of docs/method.md Static solves on small meshes: a few seconds."""
import numpy as np
import pytest

from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.materials import isotropic_stiffness, rotate_stiffness, rotation_matrix
from reference.fem import EDGES, first_frequencies, nodal_forces, static_displacement

RNG_SEED = 7


def p2_box(cells, size, jitter=0.0, rng=None):
    """The project's Kuhn box with its P2 nodes: vertices (level 0 and their edge midpoints, as
    the hierarchy numbers them), level-0 tets and their (T, 6) edge-midpoint ids. jitter > 0
    moves each corner by up to that fraction of the cube edge (unequal tets), and the edge
    nodes with them, so that they stay midpoints (skfem's P2 nodes are geometric midpoints)."""
    tree = build_hierarchy(*box_mesh(cells, size), 2)
    tets = tree.tet_vertices[:tree.level_tet_count[0]]
    start, stop = tree.level_vertex_start[1], tree.level_vertex_start[2]
    parents = tree.vertex_parent_edge[start:stop]
    midpoint = {tuple(sorted(pair)): i for i, pair in zip(range(start, stop), parents.tolist())}
    edge_nodes = np.array([[midpoint[tuple(sorted((t[a], t[b])))] for a, b in EDGES] for t in tets.tolist()])
    X = tree.vertex_rest.copy()
    if jitter:
        h = np.min(np.asarray(size) / np.asarray(cells))
        X[:start] += jitter * h * rng.uniform(-1, 1, (start, 3))
        X[start:stop] = 0.5 * (X[parents[:, 0]] + X[parents[:, 1]])
    return X, tets, edge_nodes


def random_spd(rng, scale=1e6):
    """A fully anisotropic Voigt stiffness: every coupling present, well conditioned."""
    M = rng.standard_normal((6, 6))
    return scale * (M @ M.T / 6 + np.eye(6))


def engineering_strain(A):
    """Voigt strain (xx, yy, zz, yz, xz, xy), engineering shears, of the displacement gradient A."""
    return np.array([A[0, 0], A[1, 1], A[2, 2], A[1, 2] + A[2, 1], A[0, 2] + A[2, 0], A[0, 1] + A[1, 0]])


@pytest.mark.parametrize("order", [1, 2])
def test_patch_test_affine_displacement_is_exact(order):
    """u = A X prescribed on the boundary, no load: the interior nodes get A X (any constant C,
    any tet shapes: the mesh is jittered)."""
    rng = np.random.default_rng(RNG_SEED)
    X0, _, _ = p2_box((3, 3, 3), (0.3, 0.3, 0.3))
    boundary = np.any((X0 <= 1e-9) | (X0 >= 0.3 - 1e-9), axis=1)
    X, tets, edge_nodes = p2_box((3, 3, 3), (0.3, 0.3, 0.3), jitter=0.2, rng=rng)
    A = 0.01 * rng.standard_normal((3, 3))
    exact = X @ A.T
    u = static_displacement(X, tets, random_spd(rng), np.zeros_like(X), boundary, order, edge_nodes, prescribed=exact)
    nodes = np.unique(tets) if order == 1 else np.unique(np.concatenate([tets.ravel(), edge_nodes.ravel()]))
    interior = np.setdiff1d(nodes, np.flatnonzero(boundary))
    # Interior nodes: 2^3 grid points (P1); P2 nodes fill the 7^3 half-grid, 5^3 inside.
    assert len(interior) == (8 if order == 1 else 125)
    assert np.abs(u[interior] - exact[interior]).max() < 1e-10
    assert np.all(u[np.setdiff1d(np.arange(len(X)), nodes)] == 0)  # P1: midpoints are not nodes


def test_p1_strain_energy_of_random_displacement():
    """P1: u^T K u = sum_T V_T e_T^T C_T e_T for a random u on a jittered mesh with a different
    random C per tet, e_T the engineering strain of the tet's gradient Ds Dm^-1 computed here.
    Pins the shear factor (a tensor shear would quarter the shear terms) and which C goes to
    which tet."""
    rng = np.random.default_rng(RNG_SEED)
    X, tets, _ = p2_box((2, 2, 2), (0.2, 0.2, 0.2), jitter=0.2, rng=rng)
    Cs = np.array([random_spd(rng) for _ in tets])
    u = rng.standard_normal(X.shape)
    Dm = np.swapaxes(X[tets[:, 1:]] - X[tets[:, :1]], 1, 2)
    Ds = np.swapaxes(u[tets[:, 1:]] - u[tets[:, :1]], 1, 2)
    e = engineering_strain(np.moveaxis(Ds @ np.linalg.inv(Dm), 0, -1)).T  # (T, 6)
    expected = np.sum(np.linalg.det(Dm) / 6 * np.einsum("ti,tij,tj->t", e, Cs, e))
    energy = np.sum(u * nodal_forces(X, tets, Cs, u, 1))
    assert energy == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_strain_energy_of_affine_field(order):
    """u = A X on a jittered mesh with a random C per tet: u^T K u = sum_T V_T e^T C_T e, the
    same engineering strain e of A in every tet (P2 included: its edge nodes are placed right)."""
    rng = np.random.default_rng(RNG_SEED)
    X, tets, edge_nodes = p2_box((2, 2, 2), (0.2, 0.2, 0.2), jitter=0.2, rng=rng)
    A = rng.standard_normal((3, 3))
    Cs = np.array([random_spd(rng) for _ in tets])
    u = X @ A.T
    e = engineering_strain(A)
    volumes = np.linalg.det(X[tets[:, 1:]] - X[tets[:, :1]]) / 6
    assert volumes.min() > 0 and np.ptp(volumes) > 0.1 * volumes.mean()
    expected = np.sum(volumes * np.einsum("i,tij,j->t", e, Cs, e))
    energy = np.sum(u * nodal_forces(X, tets, Cs, u, order, edge_nodes))
    assert energy == pytest.approx(expected, rel=1e-12)


def rotate_stiffness_tensor(C, R):
    """Rotated Voigt C through the full 4th-order tensor (independent of precompute.voigt)."""
    pairs = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    c = np.zeros((3, 3, 3, 3))
    for I, (i, j) in enumerate(pairs):
        for J, (k, l) in enumerate(pairs):
            for a, b in {(i, j), (j, i)}:
                for p, q in {(k, l), (l, k)}:
                    c[a, b, p, q] = C[I, J]
    c = np.einsum("ia,jb,kc,ld,abcd->ijkl", R, R, R, R, c)
    return np.array([[c[i, j, k, l] for k, l in pairs] for i, j in pairs])


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("axis, angle", [("z", 90.0), ((1.0, 2.0, -0.5), 37.0)])
def test_rotated_problem_gives_rotated_solution(order, axis, angle):
    """A cube clamped at its bottom face under a uniform oblique nodal load, anisotropic C; the
    same problem rotated as a whole (mesh R X, C' = R.C, load R f): u' = R u. The rotated mesh is
    exactly the original one turned, so this holds to roundoff for any angle; a generic angle
    (not a signed permutation of the axes) would catch a wrong shear factor in the form."""
    rng = np.random.default_rng(RNG_SEED)
    X, tets, edge_nodes = p2_box((2, 2, 2), (0.2, 0.2, 0.2))
    C = random_spd(rng)
    R = rotation_matrix(axis, angle)
    C_rotated = rotate_stiffness_tensor(C, R)
    assert np.allclose(rotate_stiffness(C, R), C_rotated, rtol=0, atol=1e-9 * np.abs(C).max())
    fixed = X[:, 2] <= 1e-9
    load = np.tile([0.3, -0.2, -1.0], (len(X), 1))
    u = static_displacement(X, tets, C, load, fixed, order, edge_nodes)
    u_rotated = static_displacement(X @ R.T, tets, C_rotated, load @ R.T, fixed, order, edge_nodes)
    assert np.abs(u_rotated - u @ R.T).max() < 1e-8 * np.abs(u).max()


# docs/method.md, tip deflection over the converged 3D value (1.0425 x Euler-Bernoulli), 4:1:1
# box clamped at x = 0, nu = 0.3, lumped self-weight (P1: rho V / 4 per corner; P2: HRZ,
# rho V / 36 per corner and 4 rho V / 27 per edge node), tip = mean -u_y over the tip face's nodes.
# This reference measured: 2 cubes across the height P1 0.5253, P2 0.9872; 4 across P1 0.7944,
# P2 0.9961 (the table: 0.525, 0.986; 0.794, 0.996). P2 then is 1.029 x Euler-Bernoulli, 3.4 %
# below Timoshenko (1 + (E/G)(h/L)^2/(3 kappa) = 1.065): the clamp also stiffens the root.
CONVERGED_OVER_EB = 1.0425
DESIGN_TABLE = {(2, 1): 0.525, (2, 2): 0.986, (4, 1): 0.794, (4, 2): 0.996}


@pytest.mark.parametrize("across", [2, 4])
def test_cantilever_matches_design_table(across):
    L, h, E, nu, rho, g = 0.4, 0.1, 1e7, 0.3, 1000.0, 9.81
    X, tets, edge_nodes = p2_box((4 * across, across, across), (L, h, h))
    volumes = np.linalg.det(X[tets[:, 1:]] - X[tets[:, :1]]) / 6
    fixed = X[:, 0] <= 1e-9
    beam = rho * g * h * h * L**4 / (8 * E * h**4 / 12)  # q L^4 / (8 E I)
    ratios = {}
    for order in (1, 2):
        load = np.zeros_like(X)
        if order == 1:
            np.add.at(load[:, 1], tets.ravel(), np.repeat(-rho * g * volumes / 4, 4))
            nodes = np.unique(tets)
        else:
            np.add.at(load[:, 1], tets.ravel(), np.repeat(-rho * g * volumes / 36, 4))
            np.add.at(load[:, 1], edge_nodes.ravel(), np.repeat(-rho * g * volumes * 4 / 27, 6))
            nodes = np.unique(np.concatenate([tets.ravel(), edge_nodes.ravel()]))
        assert -load[:, 1].sum() == pytest.approx(rho * g * L * h * h, rel=1e-12)
        u = static_displacement(X, tets, isotropic_stiffness(E, nu), load, fixed, order, edge_nodes)
        tip = nodes[X[nodes, 0] >= L - 1e-9]
        ratios[order] = -u[tip, 1].mean() / (CONVERGED_OVER_EB * beam)
        assert ratios[order] == pytest.approx(DESIGN_TABLE[across, order], rel=0.01)
    print(f"\n{across} cubes across: tip / converged P1 {ratios[1]:.4f}, P2 {ratios[2]:.4f}")
    assert ratios[2] > 1.2 * ratios[1]  # P1 locks in bending


def test_free_vibration_of_a_bar_has_its_axial_frequency():
    """With nu = 0 and one end held, a bar's axial modes are those of a 1D rod: omega =
    (2n - 1) pi c / (2 L), c = sqrt(E / rho). The first is picked out of the bending and torsion
    modes below it by its motion along the bar; P2 with 10 elements along gets it within 1e-3."""
    E, rho, L = 1e6, 1000.0, 1.0
    X, tets, edge_nodes = p2_box((10, 1, 1), (L, 0.1, 0.1))
    fixed = X[:, 0] <= 1e-9
    omega, modes = first_frequencies(X, tets, isotropic_stiffness(E, 0.0), rho, fixed, 2, edge_nodes, count=8)
    along = (modes[:, :, 0] ** 2).sum(axis=1) / (modes ** 2).sum(axis=(1, 2))
    axial = np.argmax(along)
    assert along[axial] > 0.99
    assert abs(omega[axial] / (np.pi * np.sqrt(E / rho) / (2 * L)) - 1.0) < 1e-3
    # the lowest: bending, Euler-Bernoulli 3.21 rad/s for this section
    eb = 1.8751 ** 2 * np.sqrt(E * 0.1 ** 2 / 12 / (rho * L ** 4))
    assert abs(omega[0] / eb - 1.0) < 0.02
    assert axial == 5, "two bending pairs (3.2 and 20 rad/s) and torsion (about 32 rad/s) lie below it"


def test_iterative_solve_of_large_systems_agrees_with_the_direct_one(monkeypatch):
    """Above DIRECT_MAX_UNKNOWNS the reference solves by Jacobi-preconditioned conjugate gradients
    (the bench's finest static levels): forced onto that path, a P2 cantilever's solution agrees
    with the direct solve's to 1e-8 of its largest displacement."""
    import reference.fem as reference
    X, tets, edge_nodes = p2_box((8, 2, 2), (0.4, 0.1, 0.1))
    fixed = X[:, 0] <= 1e-9
    load = np.zeros_like(X)
    load[np.unique(np.concatenate([tets.ravel(), edge_nodes.ravel()])), 1] = -1.0
    C = isotropic_stiffness(1e7, 0.3)
    direct = static_displacement(X, tets, C, load, fixed, 2, edge_nodes)
    monkeypatch.setattr(reference, "DIRECT_MAX_UNKNOWNS", 0)
    iterative = static_displacement(X, tets, C, load, fixed, 2, edge_nodes)
    assert np.abs(direct).max() > 0
    assert np.abs(iterative - direct).max() < 1e-8 * np.abs(direct).max()
