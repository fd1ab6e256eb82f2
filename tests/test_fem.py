"""Tests of the element mechanics (docs/method.md).

Every test states its exact expected answer in its docstring. Everything runs in
float64 (the module's ``taichi_f64`` fixture), so the round-off unit is machine
epsilon 2.2e-16; every random number comes from a seeded generator.

Tolerances, tied to that precision:

- ROUNDOFF = 1e-11, relative to the natural scale of the quantity compared
  (strain ~ 1, force ~ lambda_max(C) x area, momentum ~ sum m |v|). The
  compared quantities are sums of at most a few hundred products of numbers
  with a few ulps of error each, on bodies with coordinates <= 35 m (differences
  taken over edges ~1 m lose up to ~35 ulps) and well-shaped tets: measured
  <= 4e-14, so 1e-11 leaves a margin of ~250x and is still 10 orders of magnitude
  below any real error (a wrong shear factor or a missing term is an O(1) change).
- FD_REL = 1e-7 for forces against central finite differences of the energy,
  relative to the largest force. The step FD_STEP = 1e-5 m on tets of edge ~1 m
  gives a truncation error ~ (FD_STEP / edge)^2 x (third / first derivative) and a
  cancellation error ~ eps x energy / FD_STEP ~ 1e-12; measured <= 1.3e-9 on these
  tets (SVD path included: Taichi's iterative f64 SVD leaves a residual <= 3e-10):
  1e-7 is ~100x above that and 1e6 x below an O(1) error.
- Looser, physical tolerances (the cantilever against beam theory) are justified
  where they are used.
"""
import time
from types import SimpleNamespace

import numpy as np
import pytest
import taichi as ti

from sim.backend import init_taichi
from hierarchy.mesh import box_mesh
from hierarchy.tree import build_hierarchy
from sim.elements import SIGMA_MIN, jacobi_svd, stable_pk1, takes_svd_path
from sim.materials import (isotropic_stiffness, isotropic_viscosity, orthotropic_stiffness, rotate_stiffness,
                           rotation_matrix, voigt_rotation)
from sim.model import Constants
from sim.simulator import Simulator

ROUNDOFF = 1e-11
FD_REL = 1e-7
FD_STEP = 1e-5
VOIGT_PAIRS = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]


# ---------------------------------------------------------------------------
# Numpy references, independent of the Taichi code.

def random_rotation(rng):
    """A uniformly random proper rotation (QR of a Gaussian matrix, signs fixed)."""
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def strain_voigt(E):
    """Symmetric 3x3 (..., 3, 3) -> Voigt (..., 6) with engineering shears."""
    return np.stack([E[..., 0, 0], E[..., 1, 1], E[..., 2, 2],
                     2 * E[..., 1, 2], 2 * E[..., 0, 2], 2 * E[..., 0, 1]], axis=-1)


def stress_tensor(s):
    """Voigt stress (6,) -> symmetric 3x3."""
    return np.array([[s[0], s[5], s[4]], [s[5], s[1], s[3]], [s[4], s[3], s[2]]])


def green_strain(F):
    return 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))


def deformation_gradients(tree, x, tets=None):
    """(T, 3, 3) F = Ds Dm^-1 of the given tets (default: all) for positions x (N, 3)."""
    tets = np.arange(tree.tet_count) if tets is None else np.asarray(tets)
    p = x[tree.tet_vertices[tets]]
    Ds = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
    return Ds @ tree.tet_Dm_inv[tets]


def smallest_altitude(tree, tets):
    """Smallest rest altitude (3 V / largest face area) over the given tets, m."""
    p = tree.vertex_rest[tree.tet_vertices[tets]]
    areas = [0.5 * np.linalg.norm(np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), axis=1)
             for a, b, c in ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))]
    return float((3 * tree.tet_rest_volume[tets] / np.max(areas, axis=0)).min())


def stable_dt(tree, tets, C, rho, safety=0.4):
    """docs/method.md: dt = safety x smallest altitude / sqrt(lambda_max(C) / rho), s."""
    c = np.sqrt(max(np.linalg.eigvalsh(Ck).max() for Ck in np.reshape(C, (-1, 6, 6))) / rho)
    return safety * smallest_altitude(tree, tets) / c


def voigt_to_tensor(C):
    """6x6 Voigt stiffness (engineering shear) -> the 3x3x3x3 tensor C_ijkl."""
    index = {}
    for I, (i, j) in enumerate(VOIGT_PAIRS):
        index[i, j] = index[j, i] = I
    Ct = np.zeros((3, 3, 3, 3))
    for i, j, k, l in np.ndindex(3, 3, 3, 3):
        Ct[i, j, k, l] = C[index[i, j], index[k, l]]
    return Ct


def tensor_to_voigt(Ct):
    return np.array([[Ct[i, j, k, l] for (k, l) in VOIGT_PAIRS] for (i, j) in VOIGT_PAIRS])


def make_constants(C_per_tet, D_per_tet):
    T = len(C_per_tet)
    return Constants.from_per_tet(np.ascontiguousarray(C_per_tet), np.ascontiguousarray(D_per_tet),
                                  np.full((T, 6), -np.inf), np.full((T, 6), np.inf))


def set_state(sim, x, v=None):
    sim.state.x.from_numpy(np.ascontiguousarray(x, dtype=np.float64))
    sim.state.v.from_numpy(np.zeros_like(x) if v is None else np.ascontiguousarray(v, dtype=np.float64))


def forces_at(sim, x, v=None):
    """(N, 3) element forces (elastic + viscous) at positions x and velocities v (default 0)."""
    set_state(sim, x, v)
    return sim.compute_forces()


def set_material(sim, C, D):
    """Give every tet of a one-material body the stiffness C and viscosity D (6x6 each).

    Writes every row of the model's constants tables directly, so one compiled Simulator can
    be reused for several materials (kernels read the fields, nothing is baked in).
    """
    assert len(np.unique(sim.model.tet_constants.to_numpy())) == 1, "set_material needs a body of one material"
    sim.model.set_one_material(np.asarray(C, dtype=np.float64), np.asarray(D, dtype=np.float64))


# ---------------------------------------------------------------------------
# Materials used on the random tets (unit scale, Pa; the code has no preferred units).

ISOTROPIC_UNIT = (1.0, 0.3)  # E (Pa), nu


def isotropic_unit():
    return isotropic_stiffness(*ISOTROPIC_UNIT)


def orthotropic_rotated():
    """An orthotropic C with distinct moduli, rotated off its axes by 37 deg about (1, 2, 3)."""
    C0 = orthotropic_stiffness(Ex=3.0, Ey=1.5, Ez=1.0, nu_xy=0.25, nu_yz=0.3, nu_xz=0.2,
                               G_yz=0.4, G_xz=0.5, G_xy=0.6)
    return rotate_stiffness(C0, rotation_matrix((1.0, 2.0, 3.0), 37.0))


def random_spd(rng):
    """A full 6x6 SPD matrix (every normal-shear coupling nonzero), eigenvalues in ~[0.3, 5]."""
    N = rng.standard_normal((6, 6))
    return 0.25 * N @ N.T + 0.3 * np.eye(6)


MATERIAL_GROUPS = ("isotropic", "orthotropic", "random_spd")
TETS_PER_GROUP = 3
# Kelvin-Voigt damping time of the random tets: D = VISCOUS_TIME x C, s.
VISCOUS_TIME = 0.05


# ---------------------------------------------------------------------------
# Shared Simulators (module scope: the kernels compile once per instance).

@pytest.fixture(scope="module")
def taichi_f64():
    """Taichi on the CPU in float64: finite differences and round-off checks need it.

    Another test module may have initialised Taichi differently, so it is done here,
    before any Simulator of this module is created.
    """
    init_taichi("cpu", "f64")


@pytest.fixture(scope="module")
def random_tets(taichi_f64):
    """Nine separate, seeded, well-shaped random tets (edges 0.67-1.43 m), three per material.

    Each is a regular tetrahedron under a random rotation, a random stretch in
    [0.6, 1.2] and a random shear-like distortion I + 0.15 N, placed 4 m apart so
    no two touch. Density 1 kg/m^3, D = VISCOUS_TIME x C, nothing fixed, no gravity.
    """
    rng = np.random.default_rng(20240611)
    regular = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64) / np.sqrt(8)
    count = len(MATERIAL_GROUPS) * TETS_PER_GROUP
    vertices = []
    for k in range(count):
        A = random_rotation(rng) @ (np.eye(3) + 0.15 * rng.standard_normal((3, 3)))
        scale = rng.uniform(0.6, 1.2)
        vertices.append(np.array([4.0 * k, 0.0, 0.0]) + scale * regular @ A.T)
    vertices = np.concatenate(vertices)
    tets = np.arange(4 * count, dtype=np.int32).reshape(count, 4)
    tree = build_hierarchy(vertices, tets, levels=1)
    # well-shaped: altitude / longest edge of a regular tet is 0.816; ask for > 0.3.
    p = tree.vertex_rest[tree.tet_vertices]
    longest = max(np.linalg.norm(p[:, a] - p[:, b], axis=1).max() for a in range(4) for b in range(a))
    assert smallest_altitude(tree, np.arange(count)) > 0.3 * longest

    materials = dict(isotropic=isotropic_unit(), orthotropic=orthotropic_rotated(), random_spd=random_spd(rng))
    groups = {name: np.arange(g * TETS_PER_GROUP, (g + 1) * TETS_PER_GROUP) for g, name in enumerate(MATERIAL_GROUPS)}
    C = np.zeros((count, 6, 6))
    for name, members in groups.items():
        C[members] = materials[name]
    sim = Simulator(tree, make_constants(C, VISCOUS_TIME * C), np.ones(count), np.zeros(len(vertices), dtype=bool),
                    gravity=(0.0, 0.0, 0.0))
    sim.reset(0)
    return SimpleNamespace(sim=sim, tree=tree, groups=groups, materials=materials, C=C,
                           dt=stable_dt(tree, np.arange(count), C, 1.0))


def group_vertices(tree, tets):
    return np.unique(tree.tet_vertices[tets])


def activate(body, tets):
    active = np.zeros(body.tree.tet_count, dtype=bool)
    active[tets] = True
    body.sim.set_active(active)


BOX_CELLS = (3, 3, 3)
BOX_SIZE = (1.2, 0.9, 0.6)  # non-cubic cells (0.4 x 0.3 x 0.2 m), 8 interior vertices
BOX_E, BOX_NU, BOX_RHO = 1.0e6, 0.3, 1000.0


@pytest.fixture(scope="module")
def box(taichi_f64):
    """A free 1.2 x 0.9 x 0.6 m Kuhn box (162 tets), one material row, no gravity, nothing fixed."""
    vertices, tets = box_mesh(BOX_CELLS, BOX_SIZE)
    tree = build_hierarchy(vertices, tets, levels=1)
    T = tree.tet_count
    C = np.broadcast_to(isotropic_stiffness(BOX_E, BOX_NU), (T, 6, 6))
    sim = Simulator(tree, make_constants(C, 0.0 * C), np.full(T, BOX_RHO), np.zeros(tree.vertex_count, dtype=bool),
                    gravity=(0.0, 0.0, 0.0))
    sim.reset(0)
    return SimpleNamespace(sim=sim, tree=tree)


# ---------------------------------------------------------------------------
# 1. Rigid motions and objectivity

def force_scale(body, tets):
    """lambda_max(C) x largest rest face area ~ the force of a unit strain, N."""
    p = body.tree.vertex_rest[body.tree.tet_vertices[tets]]
    area = max(0.5 * np.linalg.norm(np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), axis=1).max()
               for a, b, c in ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2)))
    return max(np.linalg.eigvalsh(Ck).max() for Ck in body.C[tets]) * area


def test_rigid_motions_give_zero_strain_and_force(random_tets):
    """x = R X + t for 4 seeded rotations R and translations |t| ~ 3 m, v = 0:
    the Green strain of every tet is exactly 0 and every vertex force is exactly 0,
    so both must vanish to round-off (ROUNDOFF of 1 and of the force scale).
    Then with rigid velocities v = w x (X - c) on top (rate of strain 0), still zero:
    the Kelvin-Voigt stress sees dE/dt = 0 under rotation (a linear strain rate would not).
    """
    body, sim = random_tets, random_tets.sim
    activate(body, np.arange(body.tree.tet_count))
    X = body.tree.vertex_rest
    scale = force_scale(body, np.arange(body.tree.tet_count))
    rng = np.random.default_rng(1)
    for _ in range(4):
        R, t = random_rotation(rng), 3.0 * rng.standard_normal(3)
        x = X @ R.T + t
        w = rng.standard_normal(3)
        for v in (None, np.cross(w, x - x.mean(axis=0))):
            f = forces_at(sim, x, v)
            strain = sim.tet_strain()
            assert np.abs(strain).max() < ROUNDOFF, f"strain under rigid motion:\n{strain}"
            assert np.abs(f).max() < ROUNDOFF * scale, f"forces under rigid motion (scale {scale:.3g} N):\n{f}"


def test_rotating_a_strained_state_rotates_the_forces(random_tets):
    """Objectivity: for a seeded strained state (x, v) with forces f (elastic + viscous),
    the state (R x + t, R v) has forces exactly R f and the same Green strain, for every
    material (anisotropic ones included: C acts on the rotation-invariant Green strain)
    and for a compressed state on the inversion-safe SVD path (takes_svd_path)."""
    body, sim = random_tets, random_tets.sim
    tets = np.arange(body.tree.tet_count)
    activate(body, tets)
    X = body.tree.vertex_rest
    rng = np.random.default_rng(2)
    for squeeze in (1.0, 0.75):
        x = squeeze * X + 0.05 * rng.standard_normal(X.shape)
        v = 0.1 * rng.standard_normal(X.shape)
        F = deformation_gradients(body.tree, x)
        det = np.linalg.det(F)
        assert det.min() > 0 and (squeeze == 1.0 or takes_svd_path(F).all())
        f = forces_at(sim, x, v)
        strain = sim.tet_strain()
        scale = np.abs(f).max()
        assert scale > 1e-3  # a genuinely strained state
        for _ in range(3):
            R, t = random_rotation(rng), rng.standard_normal(3)
            f_rot = forces_at(sim, x @ R.T + t, v @ R.T)
            assert np.abs(f_rot - f @ R.T).max() < ROUNDOFF * scale, (
                f"rotated forces (squeeze {squeeze}):\n{f_rot}\nexpected R f:\n{f @ R.T}")
            assert np.abs(sim.tet_strain() - strain).max() < ROUNDOFF


# ---------------------------------------------------------------------------
# 2. Forces are minus the gradient of the StVK energy

def deformed_state(body, tets, kind, rng):
    """Seeded positions of the tets' vertices.

    "moderate": X + 0.05 N(0, 1) per coordinate (edges 0.67-1.43 m), det F > 0.7: the plain StVK path.
    "compressed": 0.8 R X plus 0.01 noise: det F ~ 0.51, on the SVD branch (takes_svd_path), so the SVD
    path runs, but every singular value stays above SIGMA_MIN, where it must equal StVK.
    """
    X = body.tree.vertex_rest
    x = X.copy()
    verts = group_vertices(body.tree, tets)
    if kind == "moderate":
        x[verts] += 0.05 * rng.standard_normal((len(verts), 3))
    else:
        x[verts] = 0.8 * X[verts] @ random_rotation(rng).T + 0.01 * rng.standard_normal((len(verts), 3))
    F = deformation_gradients(body.tree, x, tets)
    det, sig = np.linalg.det(F), np.linalg.svd(F, compute_uv=False)
    if kind == "moderate":
        assert det.min() > 0.7, det
    else:
        assert takes_svd_path(F).all() and sig.min() > SIGMA_MIN + 0.1, (det, sig)
    return x


@pytest.mark.parametrize("kind", ["moderate", "compressed"])
@pytest.mark.parametrize("group", MATERIAL_GROUPS)
def test_forces_are_minus_energy_gradient(random_tets, group, kind):
    """f_i = -dW/dx_i for every coordinate of every vertex, W the StVK energy
    sum V 0.5 e.C.e, by central differences (W(x + h) - W(x - h)) / 2h with h = FD_STEP,
    to FD_REL of the largest force; for isotropic, rotated orthotropic and random SPD C."""
    body, sim = random_tets, random_tets.sim
    tets = body.groups[group]
    activate(body, tets)
    rng = np.random.default_rng({"isotropic": 10, "orthotropic": 11, "random_spd": 12}[group] + 10 * (kind == "compressed"))
    x = deformed_state(body, tets, kind, rng)
    verts = group_vertices(body.tree, tets)
    f = forces_at(sim, x)[verts]
    fd = np.zeros_like(f)
    for a, i in enumerate(verts):
        for k in range(3):
            energies = []
            for sign in (1.0, -1.0):
                xp = x.copy()
                xp[i, k] += sign * FD_STEP
                sim.state.x.from_numpy(xp)
                energies.append(sim.elastic_energy())
            fd[a, k] = -(energies[0] - energies[1]) / (2 * FD_STEP)
    scale = np.abs(fd).max()
    assert scale > 1e-2  # the state is genuinely strained
    with np.printoptions(precision=10, linewidth=150):
        assert np.abs(f - fd).max() < FD_REL * scale, f"element forces:\n{f}\n-grad W (central differences):\n{fd}"


# ---------------------------------------------------------------------------
# 3. Engineering shear

@pytest.mark.parametrize("gamma", [1e-3, 0.1])
def test_simple_shear_voigt_strain_and_energy(random_tets, gamma):
    """F = I + gamma e_x (x) e_y: E = [[0, g/2, 0], [g/2, g^2/2, 0], [0, 0, 0]], so the stored
    Voigt strain is exactly (0, gamma^2/2, 0, 0, 0, gamma) in every tet (engineering shear:
    the last slot is 2 E_xy). The energy density W / V is exactly 0.5 e.C.e for every C;
    for isotropic C that is mu gamma^2/2 + (lambda + 2 mu) gamma^4/8, i.e. mu gamma^2/2 to
    O(gamma^4)."""
    body, sim = random_tets, random_tets.sim
    activate(body, np.arange(body.tree.tet_count))
    F = np.eye(3)
    F[0, 1] = gamma
    forces_at(sim, body.tree.vertex_rest @ F.T)
    e = np.array([0.0, gamma**2 / 2, 0.0, 0.0, 0.0, gamma])
    strain = sim.tet_strain()
    assert np.abs(strain - e).max() < ROUNDOFF * gamma, f"stored strain:\n{strain}\nexpected {e}"
    for group, tets in body.groups.items():
        activate(body, tets)
        C = body.materials[group]
        density = sim.elastic_energy() / body.tree.tet_rest_volume[tets].sum()
        assert density == pytest.approx(0.5 * e @ C @ e, rel=ROUNDOFF)
    E, nu = ISOTROPIC_UNIT
    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))  # Lame constants, from E and nu
    activate(body, body.groups["isotropic"])
    density = sim.elastic_energy() / body.tree.tet_rest_volume[body.groups["isotropic"]].sum()
    assert density == pytest.approx(mu * gamma**2 / 2 + (lam + 2 * mu) * gamma**4 / 8, rel=ROUNDOFF)
    assert abs(density - mu * gamma**2 / 2) <= (lam + 2 * mu) * gamma**4 / 8 * (1 + ROUNDOFF)


# ---------------------------------------------------------------------------
# 4. Material constants and the patch test

def test_isotropic_stiffness_reproduces_uniaxial_stress_and_shear():
    """C(E, nu) e = (sigma, 0, 0, 0, 0, 0) has the solution e = sigma / E (1, -nu, -nu, 0, 0, 0);
    C e = tau in one shear slot gives the engineering shear tau / G, G = E / (2 (1 + nu))."""
    E, nu, sigma = 2.0e9, 0.27, 3.0e6
    C = isotropic_stiffness(E, nu)
    e = np.linalg.solve(C, [sigma, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(e, sigma / E * np.array([1, -nu, -nu, 0, 0, 0]), rtol=0, atol=ROUNDOFF * sigma / E)
    for slot in (3, 4, 5):
        s = np.zeros(6)
        s[slot] = sigma
        e = np.linalg.solve(C, s)
        expected = np.zeros(6)
        expected[slot] = sigma * 2 * (1 + nu) / E
        np.testing.assert_allclose(e, expected, rtol=0, atol=ROUNDOFF * sigma / E)


def test_uniaxial_patch_test_on_box(box):
    """Patch test. With e = C^-1 (sigma, 0, ...) = sigma/E (1, -nu, -nu, 0, 0, 0), the affine
    map x = diag(sqrt(1 + 2 e_ii)) X has exactly that Green strain, S = sigma e_x (x) e_x and
    P = F S = sqrt(1 + 2 e_xx) sigma e_x (x) e_x in every tet. For linear tets the force on
    vertex i is then -(integral over the boundary of N_i P N dA), so exactly:
    interior vertices 0; vertices on the lateral faces (y, z = 0 or max, off the ends) 0,
    since P N = 0 there; the end face x = L sums to -P N A = -sqrt(1 + 2 e_xx) sigma A e_x
    (the elastic pull an applied traction P N would balance), A = Ly Lz its rest area;
    and x = 0 sums to +sqrt(1 + 2 e_xx) sigma A e_x."""
    sim, X = box.sim, box.tree.vertex_rest
    C = isotropic_stiffness(BOX_E, BOX_NU)
    set_material(sim, C, np.zeros((6, 6)))
    sigma = 0.05 * BOX_E  # 5 % strain: the stretch sqrt(1 + 2 e) differs visibly from 1 + e
    e = np.linalg.solve(C, [sigma, 0, 0, 0, 0, 0])
    stretch = np.sqrt(1 + 2 * e[:3])
    f = forces_at(sim, X * stretch)
    strain = sim.tet_strain()
    np.testing.assert_allclose(strain, np.broadcast_to(e, strain.shape), rtol=0, atol=ROUNDOFF)

    Lx, Ly, Lz = BOX_SIZE
    tol = 1e-9
    at_x0, at_xL = X[:, 0] < tol, X[:, 0] > Lx - tol
    lateral_face = (X[:, 1] < tol) | (X[:, 1] > Ly - tol) | (X[:, 2] < tol) | (X[:, 2] > Lz - tol)
    lateral = lateral_face & ~at_x0 & ~at_xL
    interior = ~lateral_face & ~at_x0 & ~at_xL
    assert interior.sum() == 8 and lateral.sum() == 2 * 12  # per inner x-layer: 4x4 grid = 12 boundary + 4 interior
    scale = sigma * Ly * Lz
    end_force = np.array([stretch[0] * sigma * Ly * Lz, 0.0, 0.0])
    assert np.abs(f[interior]).max() < ROUNDOFF * scale, f"interior forces:\n{f[interior]}"
    assert np.abs(f[lateral]).max() < ROUNDOFF * scale, f"lateral-face forces:\n{f[lateral]}"
    np.testing.assert_allclose(f[at_xL].sum(axis=0), -end_force, rtol=0, atol=ROUNDOFF * scale)
    np.testing.assert_allclose(f[at_x0].sum(axis=0), end_force, rtol=0, atol=ROUNDOFF * scale)


def test_rotated_orthotropic_gives_the_rotated_response(box):
    """For an orthotropic C and a frame rotation R, C' = T C T^T (T = voigt_rotation(R)) is the
    tensor rotation C'_ijkl = R_ia R_jb R_kc R_ld C_abcd, and with the rotated strain
    E' = R E R^T it gives the rotated stress S' = R S R^T. In the simulator, the energy of
    (C', x = R F R^T X) equals that of (C, x = F X), both exactly V 0.5 e.C.e, and any affine
    state leaves zero force on the 8 interior vertices (patch test for anisotropic C)."""
    C = orthotropic_stiffness(Ex=2.0e6, Ey=1.0e6, Ez=0.5e6, nu_xy=0.3, nu_yz=0.25, nu_xz=0.2,
                              G_yz=0.3e6, G_xz=0.4e6, G_xy=0.5e6)
    R = rotation_matrix((1.0, -2.0, 0.5), 50.0)
    C_rot = rotate_stiffness(C, R)
    Ct = voigt_to_tensor(C)
    np.testing.assert_allclose(C_rot, tensor_to_voigt(np.einsum("ia,jb,kc,ld,abcd->ijkl", R, R, R, R, Ct)),
                               rtol=0, atol=ROUNDOFF * np.abs(C).max())
    T = voigt_rotation(R)
    rng = np.random.default_rng(4)
    G = 0.03 * rng.standard_normal((3, 3))
    F = np.eye(3) + G
    E = green_strain(F)
    E_rot = R @ E @ R.T
    S, S_rot = stress_tensor(C @ strain_voigt(E)), stress_tensor(C_rot @ strain_voigt(E_rot))
    np.testing.assert_allclose(S_rot, R @ S @ R.T, rtol=0, atol=ROUNDOFF * np.abs(S).max())
    np.testing.assert_allclose(T @ (C @ strain_voigt(E)), C_rot @ strain_voigt(E_rot), rtol=0,
                               atol=ROUNDOFF * np.abs(S).max())

    sim, X = box.sim, box.tree.vertex_rest
    volume = np.prod(BOX_SIZE)
    energies = []
    for material, Fm in ((C, F), (C_rot, R @ F @ R.T)):
        set_material(sim, material, np.zeros((6, 6)))
        f = forces_at(sim, X @ Fm.T)
        energies.append(sim.elastic_energy())
        interior = np.all((X > 1e-9) & (X < np.array(BOX_SIZE) - 1e-9), axis=1)
        scale = np.abs(f).max()
        assert np.abs(f[interior]).max() < ROUNDOFF * scale, f"interior forces:\n{f[interior]}"
    e = strain_voigt(E)
    exact = volume * 0.5 * e @ C @ e
    assert energies[0] == pytest.approx(exact, rel=ROUNDOFF)
    assert energies[1] == pytest.approx(exact, rel=ROUNDOFF)


# ---------------------------------------------------------------------------
# 5. Momentum in a free run

@pytest.mark.parametrize("viscous", [False, True], ids=["elastic", "viscous"])
def test_free_run_conserves_momentum(box, viscous):
    """No fixed vertices, no gravity, no ground, no mass damping; seeded random velocities
    (0.01 of the wave speed) plus a spin of 0.5 rad over the run; 300 steps at 0.4 of the
    stable dt. Symplectic Euler changes P by dt sum f and L by dt sum x_n x f(x_n, v_n),
    both exactly 0 for objective internal forces (P = F S with symmetric S, viscous too),
    so P and L stay constant to round-off (ROUNDOFF of sum m |v| and sum m |x| |v|).
    The run is stable: the total energy (kinetic + StVK, which symplectic Euler keeps only
    on average) stays below 1.25 E_0 at every step (measured max 1.10 elastic, 0.86 viscous;
    an unstable dt grows it without bound), and viscosity dissipates: E_end < 0.6 E_0
    (measured 0.35). The largest Green strain reached is ~6 %, on the plain StVK path."""
    sim, tree = box.sim, box.tree
    C = isotropic_stiffness(BOX_E, BOX_NU)
    dt = stable_dt(tree, np.arange(tree.tet_count), C, BOX_RHO)
    mu = C[5, 5]
    # viscous time eta / mu = 2 dt: strong damping of the shortest waves, still explicit-stable
    D = isotropic_viscosity(2 * dt * mu, 2 * dt * mu) if viscous else np.zeros((6, 6))
    set_material(sim, C, D)
    sim.reset(0)
    steps = 300
    rng = np.random.default_rng(5)
    X = tree.vertex_rest
    c = np.sqrt(np.linalg.eigvalsh(C).max() / BOX_RHO)
    spin = rng.standard_normal(3)
    spin *= 0.5 / (steps * dt) / np.linalg.norm(spin)
    v0 = 0.01 * c * rng.standard_normal(X.shape) + np.cross(spin, X - X.mean(axis=0))
    set_state(sim, X, v0)
    m = sim.active.vertex_mass.to_numpy()
    assert m.sum() == pytest.approx(BOX_RHO * np.prod(BOX_SIZE), rel=ROUNDOFF)

    def momenta():
        x, v = sim.state.x.to_numpy(), sim.state.v.to_numpy()
        return (m[:, None] * v).sum(axis=0), (m[:, None] * np.cross(x, v)).sum(axis=0)

    def total_energy():
        return sim.kinetic_energy() + sim.elastic_energy()

    P0, L0 = momenta()
    energy0 = total_energy()
    P_scale = (m * np.linalg.norm(v0, axis=1)).sum()
    energies = []
    for _ in range(steps):
        sim.advance(dt)
        energies.append(total_energy())
    x, v = sim.state.x.to_numpy(), sim.state.v.to_numpy()
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
    L_scale = (m * np.linalg.norm(x, axis=1) * np.linalg.norm(v0, axis=1)).sum()
    P1, L1 = momenta()
    assert np.abs(P1 - P0).max() < ROUNDOFF * P_scale, (P0, P1)
    assert np.abs(L1 - L0).max() < ROUNDOFF * L_scale, (L0, L1)
    energies = np.array(energies) / energy0
    assert energies.max() < 1.25, energies
    if viscous:
        assert energies[-1] < 0.6, energies


# ---------------------------------------------------------------------------
# 6. Cantilever against Euler-Bernoulli beam theory

BEAM_CELLS, BEAM_SIZE = (10, 1, 1), (1.0, 0.1, 0.1)
BEAM_LEVELS = 3
BEAM_E, BEAM_NU, BEAM_RHO, BEAM_G = 1.5e8, 0.3, 1000.0, 9.81
# Settled when the tip moved less than this fraction over two chunks of 1 / omega_1 (the slowest
# decay time). The error left decays by ~e per chunk, so it is below ~SETTLE_REL: measured, the
# ratios then agree with a 1e-9 settle to ~1e-4 relative, far inside every assertion below.
SETTLE_REL = 1e-4


def beam_theory():
    """delta = q L^4 / (8 E I), q = rho g A; first bending frequency omega_1 = 1.875^2 sqrt(E I / (rho A L^4))."""
    L, h, b = BEAM_SIZE
    A, I = h * b, b * h**3 / 12
    delta = BEAM_RHO * BEAM_G * A * L**4 / (8 * BEAM_E * I)
    omega = 1.875104**2 * np.sqrt(BEAM_E * I / (BEAM_RHO * A * L**4))
    return delta, omega


@pytest.fixture(scope="module")
def cantilever(taichi_f64):
    """Static tip deflection of the clamped beam at uniform levels 0, 1, 2 (cube edges 0.1,
    0.05, 0.025 m; 60, 480, 3840 tets), with the per-level deflection ratios printed.

    E = 150 MPa, rho = 1000 kg/m^3: delta_beam = 9.81 mm ~ 1 % of L, so geometric
    nonlinearity changes it by ~(delta/L)^2 ~ 1e-4. Settled by mass-proportional damping
    2 omega_1 (beam theory; critical for the first mode, every other mode decays at omega_1
    too; the static answer does not depend on it), from the previous level's answer (the
    new vertices at their parent edges' midpoints: the coarse solution itself), until the
    tip moves less than SETTLE_REL of itself over 2 / omega_1. dt = 0.4 x smallest altitude
    / sqrt(lambda_max(C) / rho) per level; settling needs ~10 / omega_1, i.e. ~10 / (omega_1 dt)
    steps whatever E and rho are.
    """
    vertices, tets = box_mesh(BEAM_CELLS, BEAM_SIZE)
    tree = build_hierarchy(vertices, tets, BEAM_LEVELS)
    T = tree.tet_count
    C = isotropic_stiffness(BEAM_E, BEAM_NU)
    Cs = np.broadcast_to(C, (T, 6, 6))
    delta_beam, omega = beam_theory()
    X = tree.vertex_rest
    fixed = X[:, 0] <= 1e-9
    sim = Simulator(tree, make_constants(Cs, 0.0 * Cs), np.full(T, BEAM_RHO), fixed,
                    gravity=(0.0, -BEAM_G, 0.0), damping=2.0 * omega)
    deflections, steps_taken, x_prev = [], [], None
    start = time.perf_counter()
    for level in range(BEAM_LEVELS):
        level_tets = np.arange(tree.level_tet_start[level], tree.level_tet_start[level] + tree.level_tet_count[level])
        dt = stable_dt(tree, level_tets, C, BEAM_RHO)
        sim.reset(level)
        if x_prev is not None:  # start from the coarser answer: fewer steps, same static end
            x = x_prev.copy()
            for i in range(tree.level_vertex_start[level], tree.level_vertex_start[level + 1]):
                a, b = tree.vertex_parent_edge[i]
                x[i] = 0.5 * (x[a] + x[b])
            x[fixed] = X[fixed]  # a midpoint may differ from the stored rest position by an ulp
            set_state(sim, x)
        tip = np.flatnonzero((X[:, 0] >= BEAM_SIZE[0] - 1e-9) & (tree.vertex_level <= level))
        chunk = int(np.ceil(1.0 / (omega * dt)))
        max_steps = int(np.ceil(20.0 / (omega * dt)))  # (1 + 20) e^-20 ~ 4e-8: always enough
        history, steps = [], 0
        while steps < max_steps:
            for _ in range(chunk):
                sim.advance(dt)
            steps += chunk
            x = sim.state.x.to_numpy()
            history.append(-(x[tip, 1] - X[tip, 1]).mean())
            # two quiet chunks in a row: one alone can be a turning point of an
            # underdamped coarse level (stiffer than the beam, so 2 omega_1 is below critical)
            if len(history) >= 3 and np.ptp(history[-3:]) < SETTLE_REL * abs(history[-1]):
                break
        deflection = history[-1]
        assert np.all(np.isfinite(x))
        assert np.abs(x[fixed] - X[fixed]).max() == 0.0  # the clamp never moves
        deflections.append(deflection)
        steps_taken.append(steps)
        x_prev = x
    ratios = np.array(deflections) / delta_beam
    print(f"\ncantilever L/h = 10, delta_beam = {delta_beam * 1e3:.4f} mm; "
          f"delta_FEM / delta_beam per level: {np.array2string(ratios, precision=4)}; "
          f"steps {steps_taken}; {time.perf_counter() - start:.1f} s")
    return SimpleNamespace(ratios=ratios, steps=steps_taken)


# The static values themselves are checked on exactly the same mesh against scikit-fem
# (tests/test_quadratic.py), which replaced the convergence-rate and finest-level checks
# whose tolerances were fitted to measured values (0.2235, 0.5086, 0.7932 here: linear tets
# lock in bending). What stays is a bound that holds for any conforming displacement FEM.
# Euler-Bernoulli ignores shear: Timoshenko adds (E/G)(h/L)^2/(3 kappa) = 2.6 x 0.01 / 2.5 ~ 1 %.
SHEAR_CORRECTION = 2 * (1 + BEAM_NU) * (BEAM_SIZE[1] / BEAM_SIZE[0]) ** 2 / (3 * 5 / 6)


def test_cantilever_is_stiffer_than_beam_theory_and_converges(cantilever):
    """A conforming displacement FEM is stiffer than the exact elastic body, which bends by
    beam theory x (1 + shear correction ~1 %): every ratio delta_FEM / delta_beam is below
    1 + SHEAR_CORRECTION and the ratios grow strictly with the level (the error shrinks)."""
    ratios = cantilever.ratios
    assert np.all(ratios > 0) and np.all(ratios < 1 + SHEAR_CORRECTION), ratios
    assert np.all(np.diff(ratios) > 0), f"deflection ratios per level {ratios} do not improve"


# ---------------------------------------------------------------------------
# 7. Inversion

def invert_one_tet(body, group):
    """Activate the first tet of ``group`` alone and push its vertex 0 through the opposite
    face, to the mirror point at half the distance: det F = -0.5 exactly. At rest."""
    tet = body.groups[group][0]
    activate(body, [tet])
    X = body.tree.vertex_rest
    ids = body.tree.tet_vertices[tet]
    x = X.copy()
    face_centre = X[ids[1:]].mean(axis=0)
    x[ids[0]] = face_centre - 0.5 * (X[ids[0]] - face_centre)
    assert np.linalg.det(deformation_gradients(body.tree, x, [tet]))[0] == pytest.approx(-0.5)
    set_state(body.sim, x)
    return tet, ids, x


INVERSION_STEPS = 1500


@pytest.mark.parametrize("group", MATERIAL_GROUPS)
def test_inverted_element_recovers(random_tets, group):
    """A tet inverted to det F = -0.5 and released at rest (Kelvin-Voigt D = VISCOUS_TIME x C,
    VISCOUS_TIME ~ 0.4 dt; dt = 0.4 of the stable step): det F is positive again within 20
    steps (measured: 1 or 2; the clamped-singular-value spring pushes with the full
    lambda_max(C)) and never inverts again; after INVERSION_STEPS (176 s; the isotropic
    tet's strain decays from O(1) to 1.7e-8 in that time) positions are finite, the centroid
    has not moved (equal masses, zero momentum), every vertex is within 2 edges of it, and
    the tet is back at rest in its rest shape: |Green strain| < 1e-6 (measured 1.7e-8
    isotropic, <= 6.4e-12 anisotropic; before the clamped stress was made torque-free an
    anisotropic tet kept spinning and its strain stayed at 3.6e-4 and 5.6e-4)."""
    body, sim = random_tets, random_tets.sim
    tet, ids, x = invert_one_tet(body, group)
    X = body.tree.vertex_rest
    edge = np.linalg.norm(X[ids][:, None] - X[ids][None], axis=2).max()
    dets = []
    for step in range(INVERSION_STEPS):
        sim.advance(body.dt)
        if step < 50 or step % 50 == 49:
            dets.append(np.linalg.det(deformation_gradients(body.tree, sim.state.x.to_numpy(), [tet]))[0])
    dets = np.array(dets)
    assert np.all(np.isfinite(dets)), dets
    assert dets[:20].max() > 0, f"still inverted after 20 steps: det F per step {dets[:20]}"
    recovered = np.argmax(dets > 0)
    assert dets[recovered:].min() > 0, f"inverted again: det F {dets}"
    x_end = sim.state.x.to_numpy()[ids]
    assert np.all(np.isfinite(x_end))
    centre = x_end.mean(axis=0)
    assert np.linalg.norm(centre - x[ids].mean(axis=0)) < ROUNDOFF * edge
    assert np.linalg.norm(x_end - centre, axis=1).max() < 2 * edge
    sim.compute_forces()
    strain = sim.tet_strain()[tet]
    assert np.abs(strain).max() < 1e-6, strain


@pytest.mark.parametrize("group", MATERIAL_GROUPS)
def test_inversion_recovery_conserves_momentum(random_tets, group):
    """Released at rest, the inverted tet starts with P = L = 0; internal forces are
    objective and torque-free (P F^T symmetric, section 8 below), so P and L about the
    centroid stay 0 to round-off (ROUNDOFF of sum m |x - c| |v| at its largest) over 30
    steps, through the clamped SVD path, for isotropic and anisotropic C alike.
    Measured: |L| <= 3.6e-13 isotropic, 3.0e-12 orthotropic, 2.6e-13 random SPD of that
    scale (before the fix, which projects the clamped stress onto torque-free ones:
    6.8e-12, 8.6e-3, 1.1e-2). What is left comes from steps on the SVD path with nothing
    clamped, whose stress is ti.svd's U Sigma V^T put into StVK (off by its error, ~1e-8)."""
    body, sim = random_tets, random_tets.sim
    tet, ids, _ = invert_one_tet(body, group)
    m = sim.active.vertex_mass.to_numpy()[ids]
    momenta, scale = [], 0.0
    for _ in range(30):
        sim.advance(body.dt)
        x, v = sim.state.x.to_numpy()[ids], sim.state.v.to_numpy()[ids]
        r = x - (m[:, None] * x).sum(axis=0) / m.sum()
        momenta.append(np.concatenate([(m[:, None] * v).sum(axis=0), (m[:, None] * np.cross(r, v)).sum(axis=0)]))
        scale = max(scale, (m * np.linalg.norm(r, axis=1) * np.linalg.norm(v, axis=1)).sum())
    momenta = np.array(momenta)
    assert np.abs(momenta).max() < ROUNDOFF * scale, (
        f"max |(P, L)| = {np.abs(momenta).max() / scale:.2e} of {scale:.3g}; (P, L) per step:\n{momenta}")


# ---------------------------------------------------------------------------
# 8. The inversion-safe stress, point by point

@ti.func
def _load_F_C(F: ti.template(), C: ti.template(), n):
    """Point n's F (3x3) and C (6x6) from (P, 3, 3) and (P, 6, 6) float arrays."""
    Fn = ti.Matrix.zero(float, 3, 3)
    Cn = ti.Matrix.zero(float, 6, 6)
    for i, j in ti.static(ti.ndrange(3, 3)):
        Fn[i, j] = F[n, i, j]
    for i, j in ti.static(ti.ndrange(6, 6)):
        Cn[i, j] = C[n, i, j]
    return Fn, Cn


@ti.kernel
def _stable_pk1_kernel(F: ti.types.ndarray(), C: ti.types.ndarray(), stiffness: ti.types.ndarray(),
                       P: ti.types.ndarray()):
    for n in range(F.shape[0]):
        Fn, Cn = _load_F_C(F, C, n)
        Pn = stable_pk1(Fn, Cn, stiffness[n])
        for i, j in ti.static(ti.ndrange(3, 3)):
            P[n, i, j] = Pn[i, j]


def stable_pk1_taichi(F, C):
    """(N, 3, 3) stable_pk1(F[n], C[n], lambda_max(C[n])) through a Taichi kernel (f64 here)."""
    F, C = np.ascontiguousarray(F, dtype=np.float64), np.ascontiguousarray(C, dtype=np.float64)
    P = np.zeros_like(F)
    _stable_pk1_kernel(F, C, np.ascontiguousarray(np.linalg.eigvalsh(C).max(axis=1)), P)
    return P


def proper_svd(F):
    """(N, 3, 3) F = U diag(s) V^T with U, V proper rotations and the sign of det F in s[:, 2] (Taichi's convention)."""
    U, s, Vt = np.linalg.svd(F)
    V = np.swapaxes(Vt, 1, 2).copy()
    for W in (U, V):
        flip = np.linalg.det(W) < 0
        W[flip, :, 2] *= -1
        s[flip, 2] *= -1
    return U, s, V


def clamped_pk1(F, C):
    """NumPy reference of the clamped stress before the torque is removed (stable_pk1's docstring, step 1):
    F_hat S(F_hat) + U diag(k min(sigma - SIGMA_MIN, 0)) V^T, k = lambda_max(C)."""
    U, s, V = proper_svd(F)
    k = np.linalg.eigvalsh(C).max(axis=1)
    F_hat = U @ (np.maximum(s, SIGMA_MIN)[:, :, None] * np.swapaxes(V, 1, 2))
    E = green_strain(F_hat)
    S = np.array([stress_tensor(Cn @ strain_voigt(En)) for Cn, En in zip(C, E)])
    spring = U @ ((k[:, None] * np.minimum(s - SIGMA_MIN, 0.0))[:, :, None] * np.swapaxes(V, 1, 2))
    return F_hat @ S + spring


def torque_free_projection(P, F):
    """Frobenius-nearest P' to each P with P' F^T symmetric: P minus its component along the
    three constraint normals (skew parts of P F^T), by least squares (independent of the SVD)."""
    out = np.empty_like(P)
    for n in range(len(P)):
        L = np.zeros((3, 9))
        for row, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
            L[row, 3 * i:3 * i + 3] += F[n, j]
            L[row, 3 * j:3 * j + 3] -= F[n, i]
        p = P[n].ravel()
        out[n] = (p - np.linalg.pinv(L) @ (L @ p)).reshape(3, 3)
    return out


def relative_torque(P, F):
    """max |P F^T - F P^T| / (max |P| max |F|), per F."""
    T = P @ np.swapaxes(F, 1, 2)
    return np.abs(T - np.swapaxes(T, 1, 2)).max(axis=(1, 2)) / (np.abs(P).max(axis=(1, 2)) * np.abs(F).max(axis=(1, 2)))


def clamped_singular_values(kind, rng, n):
    """(n, 3) signed singular values (sign of det F last) with at least one below SIGMA_MIN."""
    s = np.empty((n, 3))
    s[:, 0] = rng.uniform(0.3, 1.5, n)
    if kind == "inverted":  # det F < 0, |sigma_2| up to 1.2
        s[:, 1], s[:, 2] = rng.uniform(0.3, 1.5, n), -rng.uniform(0.01, 1.2, n)
    elif kind == "collapsed":  # det F > 0, sigma_2 in [0, SIGMA_MIN)
        s[:, 1], s[:, 2] = rng.uniform(0.3, 1.5, n), rng.uniform(0.0, SIGMA_MIN - 0.01, n)
    elif kind == "flat":  # det F ~ 0: sigma_2 exactly 0 or tiny, either sign
        s[:, 1], s[:, 2] = rng.uniform(0.3, 1.5, n), rng.choice([0.0, 1e-9, -1e-9, 1e-6, -1e-6], n)
    elif kind == "line":  # rank ~1: sigma_1, sigma_2 tiny or exactly 0
        s[:, 1:] = rng.choice([0.0, 1e-6, -1e-6, 1e-4, -1e-4, 1e-2], (n, 2))
    elif kind == "repeated":  # sigma_1 = +-sigma_2, both clamped
        a = rng.uniform(0.01, 0.5, n)
        s[:, 1], s[:, 2] = a, a * rng.choice([-1.0, 1.0], n)
    else:  # "point": every sigma tiny
        s[:] = rng.uniform(-1e-3, 1e-3, (n, 3))
    return s


def matrices_with_singular_values(s, rng):
    return np.array([random_rotation(rng) @ np.diag(si) @ random_rotation(rng).T for si in s])


ANISOTROPIC_SET = 8  # random SPD stiffnesses per test, plus the rotated orthotropic one


CLAMPED_KINDS = ("inverted", "collapsed", "flat", "line", "repeated", "point")


@pytest.mark.parametrize("kind", CLAMPED_KINDS)
def test_clamped_stress_is_torque_free_for_anisotropic_C(taichi_f64, kind):
    """For 300 seeded F = R1 diag(s) R2^T (R1, R2 random rotations) of each kind, inverted
    (det F < 0) and near-degenerate ones included (see clamped_singular_values), all on the
    clamped SVD path, and anisotropic C (8 random SPD and the rotated orthotropic one;
    stiffness lambda_max(C)): stable_pk1 in f64 gives P F^T symmetric to round-off,
    |P F^T - F P^T| < ROUNDOFF |P| |F| (measured <= 7.2e-16), so an element's internal
    forces have zero net torque. The check has teeth: the clamped stress it replaces
    (clamped_pk1) has a relative torque of 4.9e-2 to 9.2e-2 (median), asserted > 1e-2."""
    rng = np.random.default_rng(30 + CLAMPED_KINDS.index(kind))
    materials = [random_spd(rng) for _ in range(ANISOTROPIC_SET)] + [orthotropic_rotated()]
    s = clamped_singular_values(kind, rng, 300)
    F = matrices_with_singular_values(s, rng)
    C = np.array([materials[n % len(materials)] for n in range(len(F))])
    assert takes_svd_path(F).all() and np.all(s.min(axis=1) < SIGMA_MIN)
    P = stable_pk1_taichi(F, C)
    assert np.all(np.isfinite(P))
    torque = relative_torque(P, F)
    assert torque.max() < ROUNDOFF, f"largest relative torque {torque.max():.2e} at s = {s[np.argmax(torque)]}"
    assert np.median(relative_torque(clamped_pk1(F, C), F)) > 1e-2


def test_clamped_stress_is_the_nearest_torque_free_one_and_pushes_back_open(taichi_f64):
    """For 600 seeded F with |singular values| at least 0.05 apart (so the singular frames
    are well defined), half inverted (sigma_2 in [-0.55, -0.05]) and half collapsed
    (sigma_1 in [0.3, 0.55], sigma_2 in [-0.25, 0.25]), and anisotropic C as above:
    - P equals the Frobenius-nearest torque-free stress to the clamped one, computed
      independently (numpy SVD, least squares; torque_free_projection of clamped_pk1), to
      ROUNDOFF of |P| (measured 2.7e-14; the projection moves P by 5.8e-2 of |P|, median);
    - the work along each principal stretch, P : u_i v_i^T, is that of the clamped stress
      (to ROUNDOFF of |P|, measured 4.4e-14): the projection changes shear components only;
    - it pushes the element back open: P : u_i v_i^T < 0 for every clamped sigma_i, so the
      generalized force -P : u_i v_i^T raises sigma_i, un-inverting an inverted element
      (sigma_2 < 0) and opposing further collapse of a squashed one (measured: at most
      -0.20); F = 0 gives a finite, nonzero P."""
    rng = np.random.default_rng(40)
    materials = [random_spd(rng) for _ in range(ANISOTROPIC_SET)] + [orthotropic_rotated()]
    n = 300
    inverted = np.stack([rng.uniform(1.0, 1.5, n), rng.uniform(0.6, 0.95, n), -rng.uniform(0.05, 0.55, n)], axis=1)
    collapsed = np.stack([rng.uniform(0.6, 1.5, n), rng.uniform(0.3, 0.55, n), rng.uniform(-0.25, 0.25, n)], axis=1)
    s = np.concatenate([inverted, collapsed])
    assert np.abs(np.diff(np.abs(s), axis=1)).min() >= 0.05
    F = matrices_with_singular_values(s, rng)
    C = np.array([materials[k % len(materials)] for k in range(len(F))])
    P = stable_pk1_taichi(F, C)
    P_clamped = clamped_pk1(F, C)
    P_ref = torque_free_projection(P_clamped, F)
    size = np.abs(P_ref).max(axis=(1, 2))
    error = np.abs(P - P_ref).max(axis=(1, 2)) / size
    assert error.max() < ROUNDOFF, f"largest |P - P_ref| / |P_ref| {error.max():.2e} at s = {s[np.argmax(error)]}"
    U, sig, V = proper_svd(F)
    assert np.abs(sig - s).max() < 1e-12
    work = np.einsum("nij,nik,njk->nk", P, U, V)  # P : u_k v_k^T
    work_clamped = np.einsum("nij,nik,njk->nk", P_clamped, U, V)
    assert np.abs(work - work_clamped).max(axis=1).max() < ROUNDOFF * size.min()
    clamped = s < SIGMA_MIN
    assert clamped[:, 2].all() and work[clamped].max() < 0, work[clamped].max()
    zero = stable_pk1_taichi(np.zeros((1, 3, 3)), C[:1])
    assert np.all(np.isfinite(zero)) and np.abs(zero).max() > 0


# ---------------------------------------------------------------------------
# 9. Shared functions (sim.backend.shared_func) against their inlined twins

@ti.kernel
def _stress_twins(F: ti.types.ndarray(), C: ti.types.ndarray(), stiffness: ti.types.ndarray(),
                  P_real: ti.types.ndarray(), P_inline: ti.types.ndarray(), U_real: ti.types.ndarray(),
                  U_inline: ti.types.ndarray()):
    for n in range(F.shape[0]):
        Fn, Cn = _load_F_C(F, C, n)
        Pr = ti.static(stable_pk1.variant(True))(Fn, Cn, stiffness[n])
        Pi = ti.static(stable_pk1.variant(False))(Fn, Cn, stiffness[n])
        Ur, sr, Vr = ti.static(jacobi_svd.variant(True))(Fn)
        Ui, si, Vi = ti.static(jacobi_svd.variant(False))(Fn)
        for i, j in ti.static(ti.ndrange(3, 3)):
            P_real[n, i, j] = Pr[i, j]
            P_inline[n, i, j] = Pi[i, j]
            U_real[n, i, j] = (Ur @ ti.Matrix([[sr[0], 0.0, 0.0], [0.0, sr[1], 0.0], [0.0, 0.0, sr[2]]]) @ Vr.transpose())[i, j]
            U_inline[n, i, j] = (Ui @ ti.Matrix([[si[0], 0.0, 0.0], [0.0, si[1], 0.0], [0.0, 0.0, si[2]]]) @ Vi.transpose())[i, j]


def test_shared_stress_functions_equal_their_inlined_twins(taichi_f64):
    """Taichi 1.7 compiles the control flow of a ti.func inlined into a real function wrongly
    (taichi-dev/taichi#8514: conditions taken as true, loops moved out), silently. So the shared
    functions (real functions on the CPU) must give what their inlined twins give, on both
    branches of the stress: 300 seeded F of every clamped kind (clamped_singular_values) and 300
    well-conditioned ones (plain StVK), anisotropic C. Expected: the stresses agree to ROUNDOFF
    of |P|, and both SVDs reproduce F (U diag(s) V^T = F) to ROUNDOFF of |F|
    (tests/test_quadratic.py checks the element forces so)."""
    rng = np.random.default_rng(90)
    materials = [random_spd(rng) for _ in range(ANISOTROPIC_SET)] + [orthotropic_rotated()]
    s = np.concatenate([clamped_singular_values(kind, rng, 50) for kind in CLAMPED_KINDS] +
                       [rng.uniform(0.8, 1.3, (300, 3))])
    F = matrices_with_singular_values(s, rng)
    C = np.array([materials[n % len(materials)] for n in range(len(F))])
    outputs = [np.zeros_like(F) for _ in range(4)]
    _stress_twins(F, C, np.ascontiguousarray(np.linalg.eigvalsh(C).max(axis=1)), *outputs)
    P_real, P_inline, F_real, F_inline = outputs
    scale = np.abs(P_real).max(axis=(1, 2))
    assert (np.abs(P_real - P_inline).max(axis=(1, 2)) / scale).max() < ROUNDOFF
    size = np.abs(F).max(axis=(1, 2))
    for reproduced in (F_real, F_inline):
        assert (np.abs(reproduced - F).max(axis=(1, 2)) / size).max() < ROUNDOFF
