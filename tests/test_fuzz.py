"""Input fuzzing: random scene parameters and random, often broken, tetrahedral meshes
thrown at the scene validators, the loader, the hierarchy builder and the precompute.

Every case must either build or raise a clean SceneError / MeshError / MaterialError (UserError
for the loader) whose message is one non-empty line; nothing else may escape (no IndexError,
no numpy LinAlgError, no TypeError from a comparison, no MemoryError). Mesh mutations with a
known answer are checked against it: a flat tet, a repeated index, an index out of range, a
NaN coordinate, two used vertices at one position, a face shared by three tets, a wrong shape
or dtype must be refused; an inverted orientation, disconnected pieces and a reordered
vertex list must build, and what builds must have positive rest volumes.

A seeded numpy generator (hypothesis is not installed, and nothing new is installed for this),
so a failure reproduces: the report names the case number and its description. Sizes are
bounded so no case can hang: at most 3 x 3 x 3 cells and 3 levels for boxes, spheres at most
2.5 voxels per radius, meshes of at most a few hundred tets; the "absurd size" cases are ones
the validators must refuse from an estimate, before allocating anything. Each case is timed.
"""
import collections
import math
import time

import numpy as np
import pytest

from hierarchy.mesh import MeshError, box_mesh
from hierarchy.tree import build_hierarchy, validate_tet_mesh
from sim.body import body_materials, build_tree
from sim.loading import UserError, load_scene
from sim.materials import MaterialError, anisotropic, isotropic, orthotropic, orthotropic_stiffness
from sim.runner import prepare_body
from sim.timestep import stable_dt_per_level
from sim.scene import Box, Levels, Regions, Scene, SceneError, Simulation, Sphere, TetMesh, fixed_mask

SEED = 9
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # overflow in the huge-coordinate cases
SCENE_CASES = 260
MESH_CASES = 260
CASE_SECONDS = 30.0  # no single case may take longer (a hang shows up as a failure, not a stall); ~1 s alone
CLEAN = (SceneError, MeshError, MaterialError)
NAN, INF = float("nan"), float("inf")


# ------------------------------------------------------------------ random values
def pick(rng, options):
    return options[int(rng.integers(len(options)))]


BAD_RATE = [0.0]  # set per case: only the one part of a scene chosen to be broken gets bad values
# What the scene being built drew: "bad" values (each one makes the scene invalid) and "either"
# (a mesh mutation whose validity the generator does not know), so each case knows its outcome.
DRAWN = collections.Counter()


def maybe_bad(rng, good, bad):
    """``good()``, or with probability BAD_RATE one of ``bad`` (wrong sign, NaN, inf, wrong type...)."""
    if rng.random() < BAD_RATE[0]:
        DRAWN["bad"] += 1
        return pick(rng, bad)
    return good()


def log_uniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


BAD_REALS = [0.0, -1.0, NAN, INF, -INF, "1.0", None]   # (a frame time of 1e300 s is refused by the Run's step count)
BAD_MATERIAL_REALS = [0.0, -1.0, NAN, INF, -INF, 1e300, "1e6", None]


def random_material(rng):
    kind = rng.random()
    if kind < 0.7:
        return isotropic(E=maybe_bad(rng, lambda: log_uniform(rng, 1e2, 1e10), BAD_MATERIAL_REALS),
                         nu=maybe_bad(rng, lambda: float(rng.uniform(-0.99, 0.49)), [0.5, -1.0, 0.7, NAN]),
                         density=maybe_bad(rng, lambda: log_uniform(rng, 1.0, 2e4), BAD_MATERIAL_REALS),
                         shear_viscosity=maybe_bad(rng, lambda: log_uniform(rng, 1e-3, 1e2), [-1.0, NAN, 1e20]))
    if kind < 0.85:
        E = [log_uniform(rng, 1e4, 1e8) for _ in range(3)]
        G = [log_uniform(rng, 1e4, 1e8) for _ in range(3)]
        nus = [float(rng.uniform(-0.2, 0.6 if BAD_RATE[0] else 0.3)) for _ in range(3)]  # large: not definite
        try:   # E's four decades apart make even small Poisson ratios indefinite: the case must know
            orthotropic_stiffness(*E, *nus, *G)
        except MaterialError:
            DRAWN["bad"] += 1
        return orthotropic(*E, *nus, *G, density=maybe_bad(rng, lambda: 1000.0, BAD_MATERIAL_REALS))
    # a random 6x6: SPD, or broken (asymmetric, indefinite, NaN, wrong shape)
    A = rng.normal(size=(6, 6))
    C = A @ A.T * 1e6 + np.eye(6) * 1e5
    broken = pick(rng, ["asymmetric", "indefinite", "nan", "shape"]) if rng.random() < BAD_RATE[0] else "none"
    DRAWN["bad"] += broken != "none"
    if broken == "asymmetric":
        C[0, 1] += 1e6
    elif broken == "indefinite":
        C = C - np.eye(6) * (np.linalg.eigvalsh(C).max() * 1.01)
    elif broken == "nan":
        C[2, 2] = NAN
    elif broken == "shape":
        C = C[:5, :5]
    return anisotropic(C, density=1000.0)


def random_geometry(rng):
    kind = rng.random()
    if kind < 0.55:
        cells = maybe_bad(rng, lambda: tuple(int(c) for c in rng.integers(1, 4, size=3)),
                          [(0, 1, 1), (-1, 2, 2), (2.5, 1, 1), (1, 1), 3, "222", None, (10 ** 5,) * 3])
        size = maybe_bad(rng, lambda: tuple(log_uniform(rng, 1e-3, 10.0) for _ in range(3)),
                         [(0.0, 1.0, 1.0), (-1.0, 1.0, 1.0), (NAN, 1.0, 1.0), (INF, 1.0, 1.0), 1.0, (1.0, 1.0)])
        return Box(cells=cells, size=size, cube_split=maybe_bad(rng, lambda: pick(rng, ["kuhn", "five"]), ["six", 5]),
                   origin=maybe_bad(rng, lambda: tuple(rng.uniform(-5, 5, size=3)), [(NAN, 0, 0), (0, 0)]))
    if kind < 0.8:
        radius = maybe_bad(rng, lambda: log_uniform(rng, 0.05, 2.0), [0.0, -0.1, NAN, INF, "0.2"])
        ratio = rng.uniform(1.0, 2.5)  # voxels per radius: at least one (pitch <= radius), few so voxelizing stays quick
        pitch = maybe_bad(rng, lambda: radius / ratio if isinstance(radius, float) and math.isfinite(radius) else 0.1,
                          [0.0, -0.05, NAN, 1e9, 1e-9])
        return Sphere(radius=radius, pitch=pitch, center=maybe_bad(rng, lambda: (0.0, 1.0, 0.0), [(NAN, 0, 0), (0,)]),
                      subdivisions=maybe_bad(rng, lambda: int(rng.integers(0, 3)), [-1, 2.5, 9]))
    name, vertices, tets = random_mesh(rng)
    DRAWN[{"build": "good", "error": "bad", "either": "either"}[MUTATIONS[name][0]]] += 1
    return TetMesh(vertices, tets)


def random_simulation(rng):
    fields = dict(
        frames=lambda: maybe_bad(rng, lambda: int(rng.integers(1, 100)), [0, -3, 2.5, "10", None]),
        frame_time=lambda: maybe_bad(rng, lambda: log_uniform(rng, 1e-3, 0.1), BAD_REALS),
        dt=lambda: maybe_bad(rng, lambda: None, [0.0, -1e-4, NAN, INF, "1e-4"]),
        dt_safety=lambda: maybe_bad(rng, lambda: float(rng.uniform(0.05, 1.0)), [0.0, 1.5, NAN]),
        gravity=lambda: maybe_bad(rng, lambda: tuple(rng.normal(size=3) * 10), [(0, NAN, 0), (0, -9.81), 9.81, None]),
        velocity_damping=lambda: maybe_bad(rng, lambda: float(rng.uniform(0, 5)), [-1.0, NAN, "1"]),
        fixed=lambda: maybe_bad(rng, lambda: pick(rng, [None, lambda X: X[:, 0] <= X[:, 0].min() + 1e-9]),
                                [lambda X: X[:, 0] < X[:, 0].min() - 1.0,   # selects nothing
                                 lambda X: np.ones(3, dtype=bool),          # wrong shape
                                 "x <= 0"]),
        ground_height=lambda: maybe_bad(rng, lambda: pick(rng, [None, -100.0]), [NAN, INF, "0"]),   # below any body drawn
        ground_friction=lambda: maybe_bad(rng, lambda: float(rng.uniform(0, 1.5)), [-0.1, INF, NAN]),
        initial_velocity=lambda: maybe_bad(rng, lambda: tuple(rng.normal(size=3)), [(NAN, 0, 0), (1, 2), 3.0]),
    )
    return Simulation(**{name: make() for name, make in fields.items()})


def random_levels(rng, geometry, deep=False):
    count = 8 if deep else maybe_bad(rng, lambda: int(rng.integers(1, 4 if isinstance(geometry, Box) else 3)),
                                     [0, 9, 2.5, "2", None])
    samples = maybe_bad(rng, lambda: int(rng.integers(2, 6)), [0, 1, 2.5, "4"])
    kw = dict(count=count, precompute_samples=samples,
              linear_tol=maybe_bad(rng, lambda: float(rng.uniform(0.01, 0.5)), [0.0, 1.0, NAN, "0.05"]),
              coarsen_tol=maybe_bad(rng, lambda: float(rng.uniform(0.05, 1.0)), [0.0, -1.0, NAN]),
              hysteresis=maybe_bad(rng, lambda: float(rng.uniform(0.1, 1.0)), [0.0, 1.5, NAN]),
              switch_interval=maybe_bad(rng, lambda: int(rng.integers(1, 8)), [0, 1.5, None]),
              recovery_every=maybe_bad(rng, lambda: int(rng.integers(1, 4)), [0, 2.5, None]),
              mode=maybe_bad(rng, lambda: pick(rng, ["adaptive", "uniform"]), ["fast", None]))
    if isinstance(count, int) and 1 <= count <= 8:
        kw.update(start_level=maybe_bad(rng, lambda: int(rng.integers(0, count)), [-1, count, 0.5]),
                  max_level=maybe_bad(rng, lambda: pick(rng, [None, count - 1]), [count, -1]),
                  uniform_level=maybe_bad(rng, lambda: pick(rng, [None, 0]), [count, "0"]))
    return Levels(**kw)


def scene_case(rng):
    """A thunk building a random scene and everything a Run would compute from it without Taichi."""
    seed = int(rng.integers(2 ** 32))
    broken_part = pick(rng, ["none", "none", "none", "material", "geometry", "simulation", "levels", "name"])

    def broken(part):
        BAD_RATE[0] = 0.5 if part == broken_part else 0.0

    def build():
        DRAWN.clear()
        r = np.random.default_rng(seed)
        broken("material")
        material = random_material(r)
        if r.random() < 0.15:
            material = Regions((material, isotropic(E=1e6, nu=0.3, density=500.0)),
                               maybe_bad(r, lambda: lambda X: X[:, 0] > np.median(X[:, 0]),
                                         [lambda X: np.full(len(X), 5),               # index out of range
                                          lambda X: np.zeros(3, dtype=int)]))         # wrong shape
        deep = r.random() < 0.05  # 8 levels of a 4 x 4 x 4 box: refused from the estimate, never built
        DRAWN["bad"] += deep
        broken("geometry")
        geometry = Box(cells=(4, 4, 4)) if deep else random_geometry(r)
        broken("simulation")
        simulation = random_simulation(r)
        broken("levels")
        levels = random_levels(r, geometry, deep)
        broken("name")
        name = maybe_bad(r, lambda: "fuzz", ["", "a b", "../x", None])
        BAD_RATE[0] = 0.0
        scene = Scene(name=name, geometry=geometry, material=material, simulation=simulation, levels=levels)
        tree = build_tree(scene)
        fixed_mask(scene, tree.vertex_rest)
        if tree.level_tet_count[-1] <= 4000:
            tree, materials, pre = prepare_body(scene, cache_dir=None, log=lambda line: None)
            dt = stable_dt_per_level(tree, pre.tet_C, pre.tet_D, materials.tet_density)[0]
            assert np.all(dt > 0), dt
        else:
            body_materials(scene, tree)
        assert np.all(tree.tet_rest_volume > 0)
        return tree

    return build


# ------------------------------------------------------------------ random meshes
def base_mesh(rng):
    """A valid mesh: a jittered Kuhn block, a single random tet, or a five-split block."""
    kind = rng.random()
    if kind < 0.6:
        cells = tuple(int(c) for c in rng.integers(1, 4, size=3))
        v, t = box_mesh(cells, tuple(rng.uniform(0.5, 2.0, size=3)), pick(rng, ["kuhn", "five"]))
        v = v + rng.uniform(-0.05, 0.05, size=v.shape) * (1.0 / max(cells))
    elif kind < 0.8:
        while True:
            v = rng.normal(size=(4, 3))
            if abs(np.linalg.det(v[1:] - v[0])) > 0.05:
                break
        t = np.array([[0, 1, 2, 3]])
    else:
        v, t = box_mesh((2, 1, 1), (2.0, 1.0, 1.0))
    return np.array(v, dtype=np.float64), np.array(t, dtype=np.int64)


def apex(v, tri, sign):
    """A point off the plane of triangle ``tri`` on the side ``sign``."""
    a, b, c = v[tri]
    n = np.cross(b - a, c - a)
    return (a + b + c) / 3 + sign * n / np.linalg.norm(n) * 0.5


# mutation: (expected outcome, function (rng, v, t) -> (v, t))
def _flat(rng, v, t):
    a, b, c = v[t[0, :3]]
    w = 0.3 * a + 0.3 * b + 0.4 * c  # in the plane of a tet's face: zero volume
    return np.vstack([v, w]), np.vstack([t, [[t[0, 0], t[0, 1], t[0, 2], len(v)]]])


def _collapsed(rng, v, t):
    v = v.copy()
    v[t[0, 3]] = v[t[0, 0]] + 1e-12 * (v[t[0, 1]] - v[t[0, 0]])  # nearly on top of another vertex
    return v, t


def _inverted(rng, v, t):
    t = t.copy()
    flip = rng.random(len(t)) < 0.5
    t[flip] = t[flip][:, [1, 0, 2, 3]]
    return v, t


def _duplicated(rng, v, t):
    i = t[0, 0]
    corner = v[i] + np.array([[0.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    n = len(v)  # a tet touching the mesh at vertex i through a copy of it: two used vertices at one position
    return np.vstack([v, corner]), np.vstack([t, [[n, n + 1, n + 2, n + 3]]])


def _unused_duplicate(rng, v, t):
    return np.vstack([v, v[:1]]), t  # a copy nobody uses: harmless


def _repeated(rng, v, t):
    t = t.copy()
    t[-1, 1] = t[-1, 0]
    return v, t


def _out_of_range(rng, v, t):
    t = t.copy()
    t[int(rng.integers(len(t))), int(rng.integers(4))] = pick(rng, [len(v), len(v) + 7, -1, 2 ** 40])
    return v, t


def _nan(rng, v, t):
    v = v.copy()
    v[int(rng.integers(len(v))), int(rng.integers(3))] = pick(rng, [NAN, INF, -INF])
    return v, t


def _three_on_a_face(rng, v, t):
    tri = t[0, :3]
    extra = np.array([apex(v, tri, 1.0), apex(v, tri, -1.0), apex(v, tri, 2.0)])
    n = len(v)
    new = np.array([[tri[0], tri[1], tri[2], n], [tri[0], tri[1], tri[2], n + 1], [tri[0], tri[1], tri[2], n + 2]])
    return np.vstack([v, extra]), np.vstack([t, new])


def _disconnected(rng, v, t):
    shift = np.array([10.0 + v[:, 0].max() - v[:, 0].min(), 0.0, 0.0])
    return np.vstack([v, v + shift]), np.vstack([t, t + len(v)])


def _reordered(rng, v, t):
    order = rng.permutation(len(v))
    inverse = np.argsort(order)
    return v[order], inverse[t]


def _wrong_shape(rng, v, t):
    return pick(rng, [(v[:, :2], t), (v, t[:, :3]), (v.ravel(), t), (v, t.ravel()), (v[:3], t[:0]), (v, t[:0]),
                      (np.zeros((0, 3)), t)])


def _wrong_dtype(rng, v, t):
    return pick(rng, [(v, t.astype(np.float64)), (v, t.astype(bool)), (v, t.astype(str)), (v, t.astype(complex))])


def _text_vertices(rng, v, t):
    return pick(rng, [(v.astype(str), t), (v.astype(object), t), (v.tolist(), t.tolist())])  # numbers all the same


def _garbage(rng, v, t):
    return pick(rng, [(None, t), (v, None), ([[0, 0, 0], [1, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2, 3]]),
                      (v, [[0, 1, 2, 3], [0, 1]]), ("vertices", t), (v, "tets"), (v, [[0, 1, 2, "a"]]),
                      (v, t.astype(np.uint64) + np.uint64(2 ** 63))])


def _huge_coordinates(rng, v, t):
    return v * pick(rng, [1e300, 1e-300, 1e150]), t


def _fine(rng, v, t):
    return v, t


MUTATIONS = {
    "valid": ("build", _fine),
    "inverted orientation": ("build", _inverted),
    "disconnected pieces": ("build", _disconnected),
    "reordered vertices": ("build", _reordered),
    "unused duplicate vertex": ("build", _unused_duplicate),
    "flat tet": ("error", _flat),
    "collapsed tet": ("error", _collapsed),
    "duplicated used vertex": ("error", _duplicated),
    "repeated index": ("error", _repeated),
    "index out of range": ("error", _out_of_range),
    "NaN or inf coordinate": ("error", _nan),
    "face shared by 3 tets": ("error", _three_on_a_face),
    "wrong shape": ("error", _wrong_shape),
    "wrong dtype": ("error", _wrong_dtype),
    "vertices as text or lists": ("either", _text_vertices),
    "garbage": ("error", _garbage),
    "huge or tiny coordinates": ("either", _huge_coordinates),
}


def random_mesh(rng):
    name = pick(rng, list(MUTATIONS))
    v, t = base_mesh(rng)
    return name, *MUTATIONS[name][1](rng, v, t)


def mesh_case(rng):
    name, v, t = random_mesh(rng)
    target = pick(rng, ["validate", "build", "build", "scene"])
    levels = int(rng.integers(1, 4))

    def build():
        if target == "validate":
            return validate_tet_mesh(v, t)
        if target == "build":
            tree = build_hierarchy(v, t, levels)
        else:
            scene = Scene(name="fuzz_mesh", geometry=TetMesh(v, t), material=isotropic(E=1e6, nu=0.3, density=1000.0),
                          levels=Levels(count=levels))
            tree = build_tree(scene)
        assert np.all(tree.tet_rest_volume > 0) and np.all(np.isfinite(tree.tet_Dm_inv))
        return tree

    return name, MUTATIONS[name][0], build


# ------------------------------------------------------------------ loader
LOADER_SCENES = {
    "wrong type in a scene field": "SCENE = Scene(name='x', geometry=Box(cells=3), material=M)",
    "string where a number belongs": "SCENE = Scene(name='x', material=M, simulation=Simulation(frame_time='0.1'))",
    "misspelled field": "SCENE = Scene(name='x', material=M, levels=Levels(cuont=2))",
    "string modulus": "SCENE = Scene(name='x', material=isotropic(E='1e6', nu=0.3, density=1000.0))",
    "no SCENE": "scene = 1",
    "SCENE is not a Scene": "SCENE = 'cantilever'",
    "syntax error": "SCENE = Scene(name='x', material=M",
    "NameError": "SCENE = Scene(name='x', material=rubber)",
    "division by zero": "SCENE = Scene(name='x', material=isotropic(E=1 / 0, nu=0.3, density=1.0))",
    "gravity a number": "SCENE = Scene(name='x', material=M, simulation=Simulation(gravity=-9.81))",
    "huge box": "SCENE = Scene(name='x', material=M, geometry=Box(cells=(100000, 100000, 100000)))",
}
LOADER_HEADER = ("from sim.materials import isotropic\nfrom sim.scene import Box, Levels, Scene, Simulation\n"
                 "M = isotropic(E=1e6, nu=0.3, density=1000.0)\n")


# ------------------------------------------------------------------ the test
def classify(build):
    """(outcome, message, seconds): 'built', a clean error's class name, or 'ESCAPED <type>'."""
    start = time.perf_counter()
    try:
        build()
        outcome, message = "built", ""
    except (*CLEAN, UserError) as error:
        outcome, message = type(error).__name__, str(error)
    except Exception as error:  # noqa: BLE001 - what the test is looking for
        outcome, message = f"ESCAPED {type(error).__name__}", f"{type(error).__name__}: {error}"
    return outcome, message, time.perf_counter() - start


def test_fuzz_inputs_build_or_fail_cleanly(tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    results = []  # (group, description, expected, outcome, message, seconds)
    for i in range(SCENE_CASES):
        outcome = classify(scene_case(rng))
        expected = "either" if DRAWN["either"] else "error" if DRAWN["bad"] else "build"
        results.append(("scene", f"scene case {i}", expected, *outcome))
    for i in range(MESH_CASES):
        name, expected, build = mesh_case(rng)
        results.append(("mesh", f"mesh case {i}: {name}", expected, *classify(build)))
    for name, body in LOADER_SCENES.items():
        path = tmp_path / f"{name.replace(' ', '_')}.py"
        path.write_text(LOADER_HEADER + body + "\n")
        results.append(("loader", f"loader: {name}", "error", *classify(lambda p=str(path): load_scene(p))))

    problems = []
    for group, description, expected, outcome, message, seconds in results:
        if outcome.startswith("ESCAPED"):
            problems.append(f"{description}: {message}")
        elif outcome != "built" and (not message.strip() or "\n" in message.strip()):
            problems.append(f"{description}: message is not one line: {message!r}")
        elif expected == "build" and outcome != "built":
            problems.append(f"{description}: a valid mesh was refused: {message}")
        elif expected == "error" and outcome == "built":
            problems.append(f"{description}: a broken input was accepted")
        if seconds > CASE_SECONDS:
            problems.append(f"{description}: took {seconds:.1f} s")

    counts = collections.Counter((group, outcome) for group, _, _, outcome, _, _ in results)
    expectations = collections.Counter((group, expected) for group, _, expected, _, _, _ in results)
    by_mutation = collections.Counter((d.split(": ", 1)[1], o) for g, d, _, o, _, _ in results if g == "mesh")
    with capsys.disabled():
        print(f"\nfuzz: {len(results)} cases in {sum(r[5] for r in results):.1f} s "
              f"(slowest {max(r[5] for r in results):.2f} s)")
        for (group, outcome), n in sorted(counts.items()):
            print(f"  {group:7s} {outcome:24s} {n}")
        print("  expected: " + ", ".join(f"{group} {expected} {n}" for (group, expected), n in sorted(expectations.items())))
        for (mutation, outcome), n in sorted(by_mutation.items()):
            print(f"  mesh: {mutation:26s} {outcome:14s} {n}")
    assert not problems, f"{len(problems)} of {len(results)} fuzz cases misbehaved:\n" + "\n".join(problems[:40])
    # the generator must reach every kind of outcome, or it tests less than it claims
    outcomes = {outcome for _, outcome in counts}
    assert {"built", "SceneError", "MeshError", "MaterialError", "UserError"} <= outcomes, outcomes
    assert counts[("scene", "built")] >= 20, counts
    assert expectations[("scene", "build")] >= 20 and expectations[("scene", "error")] >= 20, expectations


@pytest.mark.parametrize("cells, levels", [((10 ** 5,) * 3, 1), ((4, 4, 4), 8)])
def test_absurd_sizes_are_refused_from_an_estimate(cells, levels):
    """A huge box or a deep hierarchy is refused in well under a second, before any array exists."""
    start = time.perf_counter()
    with pytest.raises(SceneError, match="GiB"):
        build_tree(Scene(name="huge", geometry=Box(cells=cells), levels=Levels(count=levels),
                         material=isotropic(E=1e6, nu=0.3, density=1000.0)))
    assert time.perf_counter() - start < 1.0


def test_degenerate_meshes_name_the_problem():
    """The messages say what is wrong, not just that something is."""
    v, t = box_mesh((1, 1, 1), (1.0, 1.0, 1.0))
    cases = {"flat": _flat, "repeats a vertex": _repeated, "outside": _out_of_range, "NaN": _nan,
             "share one position": _duplicated, "shared by [3-9]": _three_on_a_face}
    rng = np.random.default_rng(0)
    for expected, mutate in cases.items():
        with pytest.raises(MeshError, match=expected):
            validate_tet_mesh(*mutate(rng, v.astype(np.float64), t.astype(np.int64)))
    tree = build_hierarchy(*_inverted(rng, v, t.astype(np.int64)), 2)
    assert np.all(tree.tet_rest_volume > 0)
    assert np.isclose(tree.tet_rest_volume[tree.tet_level == 1].sum(), 1.0)


MATERIAL_MISTAKES = {
    "E a string": lambda: isotropic(E="1e6", nu=0.3, density=1000.0),
    "E None": lambda: isotropic(E=None, nu=0.3, density=1000.0),
    "nu a string": lambda: isotropic(E=1e6, nu="0.3", density=1000.0),
    "density None": lambda: isotropic(E=1e6, nu=0.3, density=None),
    "NaN viscosity": lambda: isotropic(E=1e6, nu=0.3, density=1000.0, shear_viscosity=NAN),
    "infinite viscosity": lambda: isotropic(E=1e6, nu=0.3, density=1000.0, shear_viscosity=INF),
}


def test_material_constructors_fail_cleanly():
    """Wrong types and non-finite numbers get a MaterialError naming the argument."""
    escaped = []
    for name, make in MATERIAL_MISTAKES.items():
        outcome, message, _ = classify(make)
        if outcome.startswith("ESCAPED") or outcome == "built":
            escaped.append(f"{name}: {outcome} {message}")
    assert not escaped, "\n".join(escaped)


# ------------------------------------------------------------------ fuzzing that runs the simulation
RUN_SEED = 18
RUN_CASES = 40   # the sample that fits about 2 minutes on 2 cores once both element orders are compiled


def test_fuzz_runs_give_each_scene_the_outcome_its_input_must_have(capsys):
    """Random scene files run for a few frames through main.main (tests/fuzz_runs.py): every
    valid one exits 0 with a stats row per frame (or 3 with a one-line diagnosis), every one
    with a field broken exits 2 with one line naming the file and the field; no traceback, no
    hang. Mesh sizes and level counts are drawn freely. ``make fuzz N=1000`` runs more cases."""
    from tests.fuzz_runs import GEOMETRIES, outcome_table, run_fuzz

    results = run_fuzz(RUN_CASES, seed=RUN_SEED, log=lambda line: None)
    with capsys.disabled():
        print("\n" + outcome_table(results))
    problems = [f"{case.describe()}: {problem}" for case, _, problem in results if problem]
    assert not problems, "\n".join(problems)
    valid = [outcome for case, outcome, _ in results if case.broken is None]
    broken_parts = {case.broken.split(".")[0] for case, _, _ in results if case.broken}
    # the sample must reach what it claims to test: runs of every geometry and both orders, of
    # several mesh sizes, and broken fields of each kind
    assert sum(outcome.status == 0 for outcome in valid) >= 15, outcome_table(results)
    ran = [case for case, outcome, _ in results if case.broken is None and outcome.status == 0]
    assert {case.layout[0] for case in ran} == set(GEOMETRIES), outcome_table(results)
    assert {case.layout[2] for case in ran} == {"linear", "quadratic"}
    assert len({case.parts["geometry"][1].get("cells", case.parts["geometry"][1].get("pitch")) for case in ran}) >= 5
    assert {"material", "simulation", "levels"} <= broken_parts, broken_parts
