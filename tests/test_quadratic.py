"""Quadratic (10-node) tetrahedra on the hierarchy (docs/method.md).

Shape functions in numpy; the Taichi kernels on a small clamped box (f64): interpolation
patch test, forces against the energy gradient, rigid motions, objectivity, HRZ masses,
the frequency bound behind dt against power iteration, a long run at 0.95x that dt, and
the static solution against scikit-fem on exactly the same mesh (P1 and P2).
"""
import numpy as np
import pytest
import taichi as ti

from sim.backend import init_taichi
from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.elements import QuadraticTet, shape
from sim.materials import isotropic_stiffness, orthotropic_stiffness, rotate_stiffness, rotation_matrix
from sim.model import Constants
from sim.simulator import Simulator
from sim.timestep import stable_dt_per_level
from reference.fem import static_displacement

E, NU, RHO = 1.0e6, 0.3, 1000.0
CELLS, SIZE = (4, 1, 1), (1.0, 0.25, 0.25)
ROUNDOFF = 1e-9   # f64 sums over a few hundred terms


def unbounded_constants(C_per_tet, D_per_tet):
    T = len(C_per_tet)
    return Constants.from_per_tet(C_per_tet, D_per_tet, np.full((T, 6), -np.inf), np.full((T, 6), np.inf))


def make_sim(tree, C, fixed, gravity=(0.0, 0.0, 0.0), viscosity_time=0.0):
    C_all = np.broadcast_to(C, (tree.tet_count, 6, 6)).copy()
    return Simulator(tree, unbounded_constants(C_all, viscosity_time * C_all), np.full(tree.tet_count, RHO), fixed,
                     gravity=gravity)


@pytest.fixture(scope="module")
def trees():
    init_taichi("cpu", "f64")
    vertices, tets = box_mesh(CELLS, SIZE)
    return dict(quadratic=build_hierarchy(vertices, tets, 2, quadratic=True),
                linear=build_hierarchy(vertices, tets, 2))


@pytest.fixture(scope="module")
def clamped(trees):
    """A quadratic and a linear Simulator of the box clamped at x = 0 (one compile each)."""
    out = {}
    for order, tree in trees.items():
        fixed = tree.vertex_rest[:, 0] <= 1e-9
        out[order] = make_sim(tree, isotropic_stiffness(E, NU), fixed, gravity=(0.0, -9.81, 0.0))
    return out


def level_nodes(tree, level):
    """Sorted vertex ids that are nodes of the tets of ``level``."""
    nodes = tree.tet_nodes if tree.quadratic else tree.tet_vertices
    return np.unique(nodes[tree.tet_level == level])


# ------------------------------------------------------------------ shape functions (numpy)
def test_shape_functions_interpolate_partition_unity_and_have_the_right_gradients():
    rng = np.random.default_rng(0)
    node_bary = np.vstack([np.eye(4), 0.5 * (np.eye(4)[[0, 0, 0, 1, 1, 2]] + np.eye(4)[[1, 2, 3, 2, 3, 3]])])
    assert np.allclose(shape.shape_values(node_bary), np.eye(10), atol=1e-15), "N_a(node b) = delta_ab"
    l = rng.dirichlet(np.ones(4), size=50)
    assert np.allclose(shape.shape_values(l).sum(axis=1), 1.0, atol=1e-14)
    corners = np.array([[0, 0, 0], [1.1, 0.1, 0], [0.2, 0.9, 0.1], [0.1, 0.2, 1.2]])
    Dm_inv = np.linalg.inv((corners[1:] - corners[0]).T)
    h = 1e-6
    for point in l[:5]:
        G = shape.shape_gradients(Dm_inv, point)
        X = point @ corners
        for axis in range(3):
            step = np.eye(3)[axis] * h
            bary = lambda y: np.concatenate([[1 - (Dm_inv @ (y - corners[0])).sum()], Dm_inv @ (y - corners[0])])  # noqa: E731
            fd = (shape.shape_values(bary(X + step)) - shape.shape_values(bary(X - step))) / (2 * h)
            assert np.allclose(G[:, axis], fd, atol=1e-8), (G[:, axis], fd)
        assert np.allclose(G.sum(axis=0), 0.0, atol=1e-12), "gradients of a partition of unity sum to zero"


def test_hrz_masses_are_positive_and_sum_to_the_element_mass():
    assert np.all(shape.HRZ_MASS_FRACTIONS > 0)
    assert shape.HRZ_MASS_FRACTIONS.sum() == pytest.approx(1.0, abs=1e-15)


# ------------------------------------------------------------------ the kernels
def quadratic_field(X, rng, scale):
    """u(X) = B X + X^T A X per component (a general quadratic) and its gradient."""
    B = rng.normal(size=(3, 3)) * scale
    A = rng.normal(size=(3, 3, 3)) * scale
    A = 0.5 * (A + np.swapaxes(A, 1, 2))
    u = X @ B.T + np.einsum("ijk,nj,nk->ni", A, X, X)
    grad = lambda Y: B[None] + 2.0 * np.einsum("ijk,nk->nij", A, Y)  # noqa: E731
    return u, grad


def test_a_quadratic_displacement_gives_its_exact_strain_at_every_quadrature_point(trees, clamped):
    """Interpolation patch test: u quadratic in X is reproduced exactly by the 10 nodes, so
    F = I + grad u and the Green strain at each of the 4 quadrature points are exact."""
    tree, sim = trees["quadratic"], clamped["quadratic"]
    rng = np.random.default_rng(1)
    X = tree.vertex_rest
    u, grad = quadratic_field(X, rng, 0.05)
    for level in (0, 1):
        sim.set_active(tree.tet_level == level)
        sim.set_positions(X + u)
        sim.compute_forces()
        tets = np.flatnonzero(tree.tet_level == level)
        measured = sim.point_strains()[tets]
        corners = X[tree.tet_vertices[tets]]
        for q, l in enumerate(shape.QUADRATURE_BARY):
            F = np.eye(3) + grad(np.einsum("k,tkd->td", l, corners))
            Et = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(3))
            exact = np.stack([Et[:, 0, 0], Et[:, 1, 1], Et[:, 2, 2], 2 * Et[:, 1, 2], 2 * Et[:, 0, 2], 2 * Et[:, 0, 1]], 1)
            assert np.abs(measured[:, q] - exact).max() < ROUNDOFF, (level, q, np.abs(measured[:, q] - exact).max())


@ti.kernel
def own_node_strains(element: ti.template(), tets: ti.types.ndarray(), x: ti.types.ndarray(),
                     tet_nodes: ti.types.ndarray(), tet_Dm_inv: ti.types.ndarray(), out: ti.types.ndarray()):
    """out[k, j]: element.node_strains(t)[:, j], the strain at node j of t = tets[k]."""
    for k in range(tets.shape[0]):
        strains = element.node_strains(tets[k], x, tet_nodes, tet_Dm_inv)
        for j in ti.static(range(10)):
            for c in ti.static(range(6)):
                out[k, j, c] = strains[c, j]


def test_node_strains_are_exact_for_a_quadratic_displacement(trees, clamped):
    """The recovery indicator's own strains at a tet's 10 nodes (QuadraticTet.node_strains: from
    the deformation gradient at the corners, F being linear inside) are the exact Green strain
    at the node for a displacement the element reproduces (a quadratic one), on every tet of
    levels 0 and 1."""
    tree, sim = trees["quadratic"], clamped["quadratic"]
    rng = np.random.default_rng(5)
    X = tree.vertex_rest
    u, grad = quadratic_field(X, rng, 0.05)
    sim.set_positions(X + u)
    tets = np.flatnonzero(tree.tet_level <= 1).astype(np.int32)
    out = np.zeros((len(tets), 10, 6))
    arrays = sim.arrays()
    own_node_strains(sim.element, tets, arrays["x"], arrays["tet_nodes"], arrays["tet_Dm_inv"], out)
    F = np.eye(3) + grad(X[tree.tet_nodes[tets]].reshape(-1, 3))
    Et = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(3))
    exact = np.stack([Et[:, 0, 0], Et[:, 1, 1], Et[:, 2, 2], 2 * Et[:, 1, 2], 2 * Et[:, 0, 2], 2 * Et[:, 0, 1]], 1)
    assert np.abs(out.reshape(-1, 6) - exact).max() < ROUNDOFF
    assert np.abs(exact).max() > 0.01   # a strain worth checking


def random_deformation(X, rng, scale=0.03):
    return X + scale * rng.normal(size=X.shape) * np.array(SIZE) / np.array(CELLS)


def test_forces_are_minus_the_energy_gradient(trees, clamped):
    tree, sim = trees["quadratic"], clamped["quadratic"]
    sim.set_active(tree.tet_level == 0)
    rng = np.random.default_rng(2)
    x = random_deformation(tree.vertex_rest, rng)
    sim.set_positions(x)
    forces = sim.compute_forces()
    nodes = level_nodes(tree, 0)
    h = 1e-6
    for i in rng.choice(nodes, 8, replace=False):
        for axis in range(3):
            energies = []
            for sign in (1, -1):
                y = x.copy()
                y[i, axis] += sign * h
                sim.set_positions(y)
                energies.append(sim.elastic_energy())
            gradient = (energies[0] - energies[1]) / (2 * h)
            assert forces[i, axis] == pytest.approx(-gradient, rel=1e-5, abs=1e-6 * np.abs(forces).max()), (i, axis)


def test_the_shared_element_forces_equal_their_inlined_twin(trees, clamped):
    """QuadraticTet.forces runs as a real function on the CPU (sim.backend.shared_func), and
    Taichi 1.7 can compile a real function's inlined control flow wrongly without a word
    (taichi-dev/taichi#8514). The forces of the level-0 and the level-1 tets, deformed 3 % and
    30 % (the inversion-safe SVD branch) with random velocities (viscous stress), must equal
    their inlined twin's to ROUNDOFF of the largest force."""
    tree, sim = trees["quadratic"], clamped["quadratic"]
    rng = np.random.default_rng(12)
    for level, scale in ((0, 0.03), (1, 0.3)):
        sim.set_active(tree.tet_level == level)
        sim.set_positions(random_deformation(tree.vertex_rest, rng, scale))
        sim.set_velocities(rng.normal(size=(tree.vertex_count, 3)))
        shared = sim.compute_forces()
        twin = _inlined_forces(sim)
        nodes = level_nodes(tree, level)
        assert np.abs(shared[nodes] - twin[nodes]).max() < ROUNDOFF * np.abs(shared[nodes]).max(), level


def test_rigid_motions_give_no_strain_and_no_force_and_rotations_rotate_forces(trees, clamped):
    tree, sim = trees["quadratic"], clamped["quadratic"]
    sim.set_active(tree.tet_level == 1)
    nodes = level_nodes(tree, 1)
    rng = np.random.default_rng(3)
    R = rotation_matrix(rng.normal(size=3), 73.0)
    X = tree.vertex_rest
    sim.set_positions(X @ R.T + np.array([0.3, -2.0, 1.0]))
    forces = sim.compute_forces()
    assert np.abs(sim.tet_strain()[tree.tet_level == 1]).max() < ROUNDOFF
    x = random_deformation(X, rng)
    sim.set_positions(x)
    scale = np.abs(sim.compute_forces()[nodes]).max()
    assert np.abs(forces[nodes]).max() < ROUNDOFF * scale, "a rigid motion must give no force"
    unrotated = sim.compute_forces()[nodes]
    sim.set_positions(x @ R.T)
    rotated = sim.compute_forces()[nodes]
    assert np.abs(rotated - unrotated @ R.T).max() < ROUNDOFF * scale, "objectivity: forces rotate with the body"


def test_lumped_masses_are_positive_and_sum_to_rho_v(trees, clamped):
    for order in ("quadratic", "linear"):
        tree, sim = trees[order], clamped[order]
        for level in (0, 1):
            sim.set_active(tree.tet_level == level)
            m = sim.active.vertex_mass.to_numpy()
            nodes = level_nodes(tree, level)
            assert np.all(m[nodes] > 0), (order, level)
            assert m.sum() == pytest.approx(RHO * np.prod(SIZE), rel=1e-12)


def power_iteration_omega(sim, nodes, free, iterations=400):
    """Largest omega of the assembled, linearised system M^-1 K (K by differences of the
    kernel's forces about the rest shape), by power iteration with a seeded start."""
    X = sim.model.tree.vertex_rest
    m = sim.active.vertex_mass.to_numpy()
    rng = np.random.default_rng(4)
    v = np.zeros_like(X)
    v[nodes] = rng.normal(size=(len(nodes), 3))
    v[~free] = 0.0
    eps = 1e-8
    sim.set_positions(X)
    f0 = sim.compute_forces()
    lam = 0.0
    for _ in range(iterations):
        v /= np.linalg.norm(v)
        sim.set_positions(X + eps * v)
        w = np.zeros_like(X)
        w[nodes] = -(sim.compute_forces()[nodes] - f0[nodes]) / eps / m[nodes, None]
        w[~free] = 0.0
        lam = float(np.sum(w * v))
        v = w
    return np.sqrt(lam)


def test_frequency_bound_behind_dt_is_above_and_within_2x_of_the_assembled_system(trees, clamped):
    tree, sim = trees["quadratic"], clamped["quadratic"]
    C = np.broadcast_to(isotropic_stiffness(E, NU), (tree.tet_count, 6, 6))
    dt_limit, elastic = stable_dt_per_level(tree, C, 0.0 * C, np.full(tree.tet_count, RHO))
    free = ~sim.model.fixed
    for level in (0, 1):
        sim.set_active(tree.tet_level == level)
        omega = power_iteration_omega(sim, level_nodes(tree, level), free)
        bound = 2.0 / elastic[level]
        assert omega <= bound * (1 + 1e-6), f"level {level}: omega {omega:.1f} above the bound {bound:.1f}"
        assert bound < 2.0 * omega, f"level {level}: bound {bound:.1f} more than 2x omega {omega:.1f}"


def test_a_run_at_095_of_the_stable_dt_stays_bounded(trees, clamped):
    """10,000 undamped steps of the clamped box under gravity at 0.95x the bound's dt: total
    energy (kinetic + elastic + gravitational) stays within a few % of the energy exchanged
    with gravity (symplectic Euler's oscillating error); an instability grows without bound."""
    tree, sim = trees["quadratic"], clamped["quadratic"]
    C = np.broadcast_to(isotropic_stiffness(E, NU), (tree.tet_count, 6, 6))
    dt_limit, _ = stable_dt_per_level(tree, C, 0.0 * C, np.full(tree.tet_count, RHO))
    sim.set_active(tree.tet_level == 0)
    sim.set_positions(tree.vertex_rest)
    sim.set_velocities(0.0 * tree.vertex_rest)
    m = sim.active.vertex_mass.to_numpy()
    gravity = 9.81 * m   # weight of each node, N

    def energy():
        x = sim.state.x.to_numpy()
        return sim.kinetic_energy() + sim.elastic_energy() + np.sum(gravity * (x[:, 1] - tree.vertex_rest[:, 1]))

    worst = exchanged = 0.0
    for _ in range(100):
        for _ in range(100):
            sim.advance(0.95 * dt_limit[0])
        x = sim.state.x.to_numpy()
        assert np.all(np.isfinite(x))
        exchanged = max(exchanged, -np.sum(gravity * (x[:, 1] - tree.vertex_rest[:, 1])))
        worst = max(worst, abs(energy()))
    assert exchanged > 0.0
    assert worst < 0.05 * exchanged, f"energy error {worst:.3g} J of {exchanged:.3g} J exchanged with gravity"


# ------------------------------------------------------------------ against scikit-fem, same mesh
ORTHOTROPIC = orthotropic_stiffness(Ex=4e6, Ey=1e6, Ez=1.5e6, nu_xy=0.25, nu_yz=0.3, nu_xz=0.2,
                                    G_yz=4e5, G_xz=6e5, G_xy=7e5)
MATERIALS = dict(isotropic=isotropic_stiffness(E, NU),
                 orthotropic=rotate_stiffness(ORTHOTROPIC, rotation_matrix((1.0, 2.0, 0.5), 35.0)))


SAG = 1e-7   # of the length


@pytest.mark.parametrize("material", sorted(MATERIALS))
@pytest.mark.parametrize("order", ["linear", "quadratic"])
def test_static_solution_matches_scikit_fem_on_the_same_mesh(trees, clamped, order, material):
    """scikit-fem solves K u = f with the project's lumped gravity load; the project's own f64
    internal forces at that u must balance the load to 1e-3 of it, on both levels. The load is
    scaled so the tip sags 1e-7 of the length: StVK's rotation terms grow like the rotation
    times the bending stress, which is far larger than a node's weight (at 0.3 % sag they
    leave a residual of 15 % of the load), so only a truly small load compares like with like."""
    tree, sim = trees[order], clamped[order]
    C = MATERIALS[material]
    sim.model.set_one_material(np.asarray(C))
    try:
        fixed = sim.model.fixed
        X = tree.vertex_rest
        for level in (0, 1):
            sim.set_active(tree.tet_level == level)
            tets = tree.tet_level == level
            load = sim.active.vertex_mass.to_numpy()[:, None] * np.array([0.0, -1.0, 0.0])
            edge_nodes = tree.tet_nodes[tets][:, 4:] if order == "quadratic" else None
            u = static_displacement(X, tree.tet_vertices[tets], C, load, fixed, order=2 if edge_nodes is not None else 1,
                                    edge_nodes=edge_nodes)
            scale = SAG * SIZE[0] / np.abs(u[:, 1]).max()
            load, u = scale * load, scale * u
            sim.set_positions(X + u)
            residual = sim.compute_forces() + load
            nodes = level_nodes(tree, level)
            free = nodes[~fixed[nodes]]
            ratio = np.abs(residual[free]).max() / np.abs(load[free]).max()
            assert ratio < 1e-3, f"{order} level {level} {material}: residual {ratio:.2e} of the load"
    finally:
        iso = MATERIALS["isotropic"]
        sim.model.set_one_material(np.asarray(iso))


# ------------------------------------------------------------------ kernel = numpy twin, and its convergence
def test_kernel_forces_are_the_numpy_stiffness_for_small_displacements(trees, clamped):
    """The Taichi kernel linearised about the rest shape is sim.elements.shape's K_e (the
    twin that the time-step bound and the convergence test below use)."""
    tree, sim = trees["quadratic"], clamped["quadratic"]
    for level in (0, 1):
        sim.set_active(tree.tet_level == level)
        tets = tree.tet_level == level
        nodes = tree.tet_nodes[tets]
        u = np.zeros_like(tree.vertex_rest)
        u[np.unique(nodes)] = 1e-8 * np.random.default_rng(level).normal(size=(len(np.unique(nodes)), 3))
        sim.set_positions(tree.vertex_rest + u)
        forces = sim.compute_forces()
        K = shape.stiffness_matrix(tree.tet_Dm_inv[tets], tree.tet_rest_volume[tets], isotropic_stiffness(E, NU))
        expected = np.zeros_like(u)
        np.add.at(expected, nodes, -np.einsum("eij,ej->ei", K, u[nodes].reshape(len(nodes), -1)).reshape(-1, 10, 3))
        used = np.unique(nodes)
        assert np.abs(forces[used] - expected[used]).max() < 1e-5 * np.abs(expected[used]).max()


def manufactured(X, lam, mu):
    """u = a sin(pi x) sin(pi y) sin(pi z) (zero on the unit cube's boundary) and the body
    force b = -div sigma(u) of isotropic linear elasticity, exactly."""
    a = np.array([1.0, 2.0, -1.0]) * 1e-3
    s, c = np.sin(np.pi * X), np.cos(np.pi * X)
    phi = s.prod(axis=1)
    H = np.empty((len(X), 3, 3))
    for i in range(3):
        for j in range(3):
            k = 3 - i - j if i != j else None
            H[:, i, j] = -np.pi ** 2 * phi if i == j else np.pi ** 2 * c[:, i] * c[:, j] * s[:, k]
    u = phi[:, None] * a
    b = 3 * np.pi ** 2 * mu * u - (lam + mu) * H @ a
    return u, b


def assembled_operators(tree, C, level=0):
    """Assembled stiffness over all vertex DOFs (sparse, numpy twin of the kernel, which the
    tests above tie to it), lumped masses (rho V / 4 per corner, or HRZ) and the level's nodes,
    for the tree's element order on one uniform level."""
    import scipy.sparse
    tets = tree.tet_level == level
    nodes = (tree.tet_nodes if tree.quadratic else tree.tet_vertices)[tets]
    Dm_inv, V = tree.tet_Dm_inv[tets], tree.tet_rest_volume[tets]
    if tree.quadratic:
        K, fractions = shape.stiffness_matrix(Dm_inv, V, C), shape.HRZ_MASS_FRACTIONS
    else:
        B = shape.strain_matrix(shape.barycentric_gradients(Dm_inv))
        K, fractions = V[:, None, None] * np.swapaxes(B, 1, 2) @ C @ B, np.full(4, 0.25)
    dofs = (3 * nodes[:, :, None] + np.arange(3)).reshape(len(nodes), -1)
    size = dofs.shape[1]
    N = tree.vertex_count
    A = scipy.sparse.csr_matrix((K.reshape(-1), (np.repeat(dofs, size, axis=1).reshape(-1),
                                                 np.tile(dofs, (1, size)).reshape(-1))), shape=(3 * N, 3 * N))
    mass = np.zeros(N)
    np.add.at(mass, nodes, RHO * V[:, None] * fractions)
    return A, mass, np.unique(nodes)


def static_solve(vertices, tets, order, C, lam, mu):
    """Assemble the project's element stiffness (numpy twin) and a consistent body-force
    load (the 4-point rule on each tet's 8 Bey children), clamp the boundary, solve."""
    import scipy.sparse.linalg

    from hierarchy.refine import BEY_CHILDREN, TET_EDGES
    tree = build_hierarchy(vertices, tets, 1, quadratic=order == 2)
    nodes = tree.tet_nodes if order == 2 else tree.tet_vertices
    N, V = tree.vertex_count, tree.tet_rest_volume
    A, _, _ = assembled_operators(tree, C)
    # child corners in barycentric coordinates of the parent: the parent's corners and edge midpoints
    local = np.vstack([np.eye(4), 0.5 * (np.eye(4)[TET_EDGES[:, 0]] + np.eye(4)[TET_EDGES[:, 1]])])
    load = np.zeros((N, 3))
    corners = tree.vertex_rest[tree.tet_vertices]
    for child in BEY_CHILDREN:
        for l_child in shape.QUADRATURE_BARY:
            l = l_child @ local[child]
            X = np.einsum("k,tkd->td", l, corners)
            N_values = shape.shape_values(l) if order == 2 else l
            _, b = manufactured(X, lam, mu)
            np.add.at(load, nodes, (V / 8 * shape.QUADRATURE_WEIGHT)[:, None, None] * N_values[None, :, None] * b[:, None, :])
    X = tree.vertex_rest
    used = np.unique(nodes)
    boundary = np.any((X < 1e-12) | (X > 1 - 1e-12), axis=1)
    free_nodes = used[~boundary[used]]
    free = (3 * free_nodes[:, None] + np.arange(3)).reshape(-1)
    u = np.zeros(3 * N)
    u[free] = scipy.sparse.linalg.spsolve(A[free][:, free].tocsc(), load.reshape(-1)[free])
    exact, _ = manufactured(X[free_nodes], lam, mu)
    return np.sqrt(np.mean(np.sum((u.reshape(N, 3)[free_nodes] - exact) ** 2, axis=1)))


@pytest.mark.parametrize("order, cells, min_rate", [(2, (2, 4, 8), 2.7), (1, (4, 8, 16), 1.8)])
def test_displacement_error_converges_at_the_element_order_s_rate(order, cells, min_rate):
    """A smooth manufactured solution on the unit cube (zero on its boundary): the RMS nodal
    displacement error falls like h^3 for quadratic tets and h^2 for linear ones
    (theory for the L2 error; fitted rate with np.polyfit). The clamped cantilever's edge
    singularities would cap the rate near 2, so it is no place for this test."""
    lam = E * NU / ((1 + NU) * (1 - 2 * NU))
    mu = E / (2 * (1 + NU))
    C = isotropic_stiffness(E, NU)
    errors = [static_solve(*box_mesh((n, n, n), (1.0, 1.0, 1.0)), order, C, lam, mu) for n in cells]
    rate = -np.polyfit(np.log(cells), np.log(errors), 1)[0]
    assert rate >= min_rate, f"order {order}: errors {errors}, rate {rate:.2f}"


# ------------------------------------------------------------------ anisotropy and bending isotropy
def test_rotated_orthotropic_twin_sags_as_scikit_fem_predicts():
    """Paper Fig. 3's pair on one quadratic level: the ratio of the tip sags of the rotated and
    the original fibre directions, from the project's operator and from scikit-fem on the same
    mesh, agree within 1 %."""
    import scipy.sparse.linalg

    from sim.loading import load_scene
    original = load_scene("scenes/anisotropic_block.py")
    rotated = load_scene("scenes/anisotropic_block_rotated.py")
    g = original.geometry
    tree = build_hierarchy(*box_mesh(g.cells, g.size), 1, quadratic=True)
    X = tree.vertex_rest
    fixed = original.simulation.fixed(X)
    tip = X[:, 0] >= g.size[0] - 1e-9
    sags = {}
    for name, scene in dict(original=original, rotated=rotated).items():
        A, mass, nodes = assembled_operators(tree, scene.material.C)
        load = np.zeros((tree.vertex_count, 3))
        load[:, 1] = -9.81 * mass
        free_nodes = nodes[~fixed[nodes]]
        free = (3 * free_nodes[:, None] + np.arange(3)).reshape(-1)
        u = np.zeros(3 * tree.vertex_count)
        u[free] = scipy.sparse.linalg.spsolve(A[free][:, free].tocsc(), load.reshape(-1)[free])
        reference = static_displacement(X, tree.tet_vertices, scene.material.C, load, fixed, order=2,
                                        edge_nodes=tree.tet_nodes[:, 4:])
        on_tip = tip & (mass > 0)
        sags[name] = (-u.reshape(-1, 3)[on_tip, 1].mean(), -reference[on_tip, 1].mean())
    ratio = sags["rotated"][0] / sags["original"][0]
    reference_ratio = sags["rotated"][1] / sags["original"][1]
    assert ratio > 3.0, f"fibres across the beam must sag much more: ratio {ratio:.2f}"
    assert ratio == pytest.approx(reference_ratio, rel=0.01), (ratio, reference_ratio)


def bending_frequencies(tree, C, level):
    """The two lowest angular frequencies of the clamped square-section beam (its y and z bending)."""
    import scipy.linalg
    A, mass, nodes = assembled_operators(tree, C, level)
    free_nodes = nodes[~(tree.vertex_rest[nodes, 0] <= 1e-9)]
    free = (3 * free_nodes[:, None] + np.arange(3)).reshape(-1)
    m = np.repeat(mass[free_nodes], 3)
    K = A[free][:, free].toarray()
    omega2 = scipy.linalg.eigh(K / np.sqrt(m)[:, None] / np.sqrt(m)[None, :], eigvals_only=True, subset_by_index=[0, 1])
    return np.sqrt(omega2)


def test_square_section_bends_alike_in_both_directions_with_quadratic_tets():
    """A square-section cantilever has two equal first bending frequencies. Kuhn meshes are
    not symmetric between y and z, and linear tets split the pair by several percent; with
    quadratic tets on the same mesh they agree within 0.2 %."""
    C = isotropic_stiffness(E, NU)
    vertices, tets = box_mesh(CELLS, SIZE)
    quadratic = bending_frequencies(build_hierarchy(vertices, tets, 1, quadratic=True), C, 0)
    linear = bending_frequencies(build_hierarchy(vertices, tets, 2), C, 1)
    split = lambda w: abs(w[1] - w[0]) / w.mean()  # noqa: E731
    assert split(quadratic) < 2e-3, f"quadratic split {split(quadratic):.2%}: {quadratic}"
    assert split(linear) > 5 * split(quadratic), f"linear split {split(linear):.2%} vs quadratic {split(quadratic):.2%}"


@ti.kernel
def _inlined_forces_kernel(x: ti.types.ndarray(), v: ti.types.ndarray(), tet_nodes: ti.types.ndarray(),
                           tet_Dm_inv: ti.types.ndarray(), tet_rest_volume: ti.types.ndarray(),
                           tet_constants: ti.types.ndarray(), constants_C: ti.types.ndarray(),
                           constants_D: ti.types.ndarray(), constants_stiffness: ti.types.ndarray(),
                           tet_strain: ti.types.ndarray(), node_force: ti.types.ndarray(),
                           active_list: ti.types.ndarray(), count: ti.i32):
    for k in range(count):
        ti.static(QuadraticTet.forces.variant(False))(active_list[k], k, 1.0, x, v, tet_nodes, tet_Dm_inv,
                                                      tet_rest_volume, tet_constants, constants_C, constants_D,
                                                      constants_stiffness, tet_strain, node_force)


def _inlined_forces(sim):
    """(N, 3) the quadratic element forces of sim's active tets through the inlined twin of
    QuadraticTet.forces, summed per vertex in numpy."""
    a = sim.arrays()
    active = a["active_list"].to_numpy()[:sim.active_count]
    _inlined_forces_kernel(a["x"], a["v"], a["tet_nodes"], a["tet_Dm_inv"], a["tet_rest_volume"], a["tet_constants"],
                           a["constants_C"], a["constants_D"], a["constants_stiffness"], a["tet_strain"],
                           a["node_force"], a["active_list"], len(active))
    node_force = a["node_force"].to_numpy()[:len(active)]
    out = np.zeros((sim.tree.vertex_count, 3))
    np.add.at(out, sim.tree.tet_nodes[active].reshape(-1), node_force.reshape(-1, 3))
    return out
