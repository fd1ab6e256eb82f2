"""Fuzzing that runs the simulation: random scene files, valid and invalid, each run
for a few frames through ``main.main`` in-process, headless with the null renderer.

Each case asserts the outcome its input must have:
- a valid scene runs: exit 0 with one stats.csv row per frame, or exit 3 with a one-line
  diagnosis when it truly diverges;
- an invalid one (a valid scene with one field broken) gets exit 2 and one line on stderr that
  names the scene file and the field;
- never a traceback, never a hang (a case running past CASE_SECONDS fails).

Valid scenes draw materials over physical ranges (isotropic, orthotropic, rotated and random
anisotropic C, two-material Regions, with and without viscosity), a bar, a five-tet block, a
voxelized sphere or a tet mesh file read by meshio, positions and sizes, gravity, an initial
velocity, damping, a held face, the ground, a sphere or box collider, levels, both element orders,
both modes and the switching thresholds. The frame time is drawn, then capped so that a case
takes at most about STEP_BUDGET steps.

Mesh sizes are drawn freely (the cubes of a bar or a block, the voxels of a ball, the cells of
a tet mesh file, 1 to 3 levels): kernels compile once per element order whatever the mesh, so
every case after the first of each order reuses them. A case's kind (geometry, levels,
element, mode, colliders) only labels it in the outcome table that ``make fuzz N=1000`` prints.

    python tests/fuzz_runs.py --count 1000 [--seed 18]
    python tests/fuzz_runs.py --seed 18 --only 40     # reproduce case 40: its scene file is kept
"""
import argparse
import collections
import contextlib
import csv
import dataclasses
import faulthandler
import io
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import time
import traceback

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

SEED = 18
FRAMES = (1, 3)            # frames per case, inclusive
STEP_BUDGET = 1500         # steps a case may take, roughly: the frame time is capped to fit
CASE_SECONDS = 240         # a hang fails the case; generous, since an element order's first case compiles it
MAX_TETS = 6000            # tets of every level together a case may have: its mesh and levels are drawn below it
INVALID_SHARE = 0.4
EXIT_OK, EXIT_BAD_INPUT, EXIT_BLOW_UP = 0, 2, 3

GEOMETRIES = ("bar", "block", "ball", "tetmesh")
COLLIDERS = ("none", "ground", "ground+sphere", "ground+box")
ELEMENTS, MODES = ("linear", "quadratic"), ("adaptive", "uniform")


# ------------------------------------------------------------------ random values
def log_uniform(rng, lo, hi):
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def pick(rng, options):
    return options[int(rng.integers(len(options)))]


def fmt(value):
    """Source text of a number or a tuple of numbers (repr keeps every digit)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return "(" + ", ".join(fmt(v) for v in value) + ")"
    return repr(float(value)) if isinstance(value, (float, np.floating)) else repr(value)


def call(name, kwargs):
    return f"{name}(" + ", ".join(f"{key}={text}" for key, text in kwargs.items()) + ")"


@dataclasses.dataclass
class Material:
    """A random material: its source text and what bounds the time step."""
    source: str
    wave_speed: float    # m/s, sqrt(largest eigenvalue of C / density)
    density: float


def isotropic_kwargs(rng, h):
    """Keyword source texts of a random physical isotropic material for elements of size h (m)."""
    E, nu, rho = log_uniform(rng, 1e4, 2e11), float(rng.uniform(-0.5, 0.49)), log_uniform(rng, 50.0, 2e4)
    kw = dict(E=fmt(E), nu=fmt(nu), density=fmt(rho))
    if rng.random() < 0.6:   # a viscosity whose own time step limit is no tighter than the elastic one
        c = np.sqrt(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)) / rho)
        kw["shear_viscosity"] = fmt(log_uniform(rng, 1e-4, 0.3) * rho * h * c)
    return kw


def random_material(rng, h):
    from sim.materials import anisotropic, isotropic, orthotropic, orthotropic_stiffness, rotated

    kind = rng.random()
    if kind < 0.45:
        kw = isotropic_kwargs(rng, h)
        source = call("isotropic", kw)
        material = eval(source, dict(isotropic=isotropic))
    elif kind < 0.8:
        while True:   # engineering constants within a factor 30 of each other, positive definite
            E = [log_uniform(rng, 1e5, 1e10)]
            E += [E[0] * log_uniform(rng, 1 / 30, 30) for _ in range(2)]
            G = [min(E) * log_uniform(rng, 0.05, 1.0) for _ in range(3)]
            nus = [float(rng.uniform(0.0, 0.45)) for _ in range(3)]
            try:
                orthotropic_stiffness(*E, *nus, *G)
                break
            except ValueError:
                continue
        rho = log_uniform(rng, 100.0, 1e4)
        c = np.sqrt(np.linalg.eigvalsh(orthotropic_stiffness(*E, *nus, *G)).max() / rho)
        damping = log_uniform(rng, 1e-4, 0.3) * h / c if rng.random() < 0.5 else 0.0   # s: a viscous dt limit near the elastic
        source = f"orthotropic(*{fmt(E)}, *{fmt(nus)}, *{fmt(G)}, density={fmt(rho)}, damping_time={fmt(damping)})"
        if rng.random() < 0.5:
            axis, angle = fmt(rng.normal(size=3)), fmt(rng.uniform(-180, 180))
            source = f"rotated({source}, {axis}, {angle})"
        material = eval(source, dict(orthotropic=orthotropic, rotated=rotated))
    else:   # a random SPD C with eigenvalues within a factor 20, in a random frame
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        C = Q @ np.diag(log_uniform(rng, 1e5, 1e9) * np.exp(rng.uniform(0, np.log(20), size=6))) @ Q.T
        C = 0.5 * (C + C.T)
        rho = log_uniform(rng, 100.0, 1e4)
        source = f"anisotropic(np.array({C.tolist()!r}), density={fmt(rho)})"
        material = anisotropic(C, rho)
    return Material(source, material.max_wave_speed(), material.density)


# ------------------------------------------------------------------ random scenes
@dataclasses.dataclass
class Case:
    number: int
    layout: tuple
    parts: dict                 # name -> (constructor, {keyword: source text})
    extra: str                  # further Scene fields, source text
    mesh: tuple | None          # (vertices, tets) of the tet mesh file, if any
    box: tuple                  # the body's bounding box (lo, hi), m
    broken: str | None = None   # "part.keyword" made invalid, or None
    expect: tuple = ()          # what the error line must say

    def describe(self):
        what = f"invalid {self.broken}" if self.broken else "valid"
        return f"case {self.number} ({what}; {'/'.join(str(x) for x in self.layout)})"


def random_geometry(rng, kind):
    """(constructor, kwargs, bounding box (lo, hi) of the body, m, smallest level-0 edge, mesh arrays
    or None, level-0 tets (an upper bound for a ball))."""
    y0 = float(rng.uniform(-0.5, 1.0))
    if kind == "bar":
        cells = (int(rng.integers(1, 7)), int(rng.integers(1, 3)), int(rng.integers(1, 3)))
        size = np.array((log_uniform(rng, 0.1, 2.0),) + tuple(log_uniform(rng, 0.03, 0.5) for _ in range(2)))
        origin = np.array((rng.uniform(-1, 1), y0, rng.uniform(-1, 1)))
        kw = dict(cells=fmt(cells), size=fmt(size), origin=fmt(origin))
        return "Box", kw, (origin, origin + size), min(size / cells), None, 6 * int(np.prod(cells))
    if kind == "block":
        cells = tuple(int(c) for c in rng.integers(1, 3, size=3))
        size, origin = np.array([log_uniform(rng, 0.05, 1.0) for _ in range(3)]), np.array((0.0, y0, 0.0))
        kw = dict(cells=fmt(cells), size=fmt(size), origin=fmt(origin), cube_split="'five'")
        return "Box", kw, (origin, origin + size), min(size / cells), None, 5 * int(np.prod(cells))
    if kind == "ball":
        radius = log_uniform(rng, 0.02, 1.0)
        pitch = radius / rng.uniform(1.0, 2.5)   # 1 to 2.5 voxels a radius: a few to a few hundred voxels
        centre = y0 + radius
        kw = dict(radius=fmt(radius), pitch=fmt(pitch), center=fmt((0.0, centre, 0.0)))
        reach = radius + pitch   # voxels reach up to a pitch past the sphere
        voxels = (2 * math.ceil(reach / pitch)) ** 3
        return ("Sphere", kw, (np.array((-reach, centre - reach, -reach)), np.array((reach, centre + reach, reach))),
                pitch, None, 6 * voxels)
    from hierarchy.mesh import box_mesh

    vertices, tets = box_mesh((int(rng.integers(1, 4)), int(rng.integers(1, 3)), 1), (1.0, 1.0, 0.5))
    vertices = vertices + rng.uniform(-0.08, 0.08, size=vertices.shape) * 0.5   # jittered, still valid
    scale = log_uniform(rng, 0.05, 2.0)
    offset = np.array((0.0, y0 - vertices[:, 1].min() * scale, 0.0))
    kw = dict(path="'mesh.vtu'", scale=fmt(scale), offset=fmt(offset))
    edges = [np.linalg.norm(vertices[t[a]] - vertices[t[b]]) for t in tets for a in range(4) for b in range(a)]
    box = (vertices.min(axis=0) * scale + offset, vertices.max(axis=0) * scale + offset)
    return "TetMesh.from_file", kw, box, min(edges) * scale, (vertices, tets), len(tets)


def random_case(rng, number):
    geometry = pick(rng, GEOMETRIES)
    constructor, geometry_kw, (lo, hi), edge, mesh, level0 = random_geometry(rng, geometry)
    deepest = max(1, min(3, 1 + int(math.log(MAX_TETS / level0, 8)) if level0 < MAX_TETS else 1))
    count = int(rng.integers(1, deepest + 1))
    element, mode, colliders = pick(rng, ELEMENTS), pick(rng, MODES if count > 1 else ("adaptive",)), pick(rng, COLLIDERS)
    layout = (geometry, count, element, mode, colliders)
    h = edge / 2 ** (count - 1) / (2 if element == "quadratic" else 1)   # node spacing at the finest level
    if rng.random() < 0.2:
        first, second = random_material(rng, h), random_material(rng, h)
        cut = "X[:, 0] > np.median(X[:, 0])" if rng.random() < 0.5 else "X[:, 1] < np.mean(X[:, 1])"
        material = Material(f"Regions(({first.source}, {second.source}), lambda X: ({cut}).astype(int))",
                            max(first.wave_speed, second.wave_speed), min(first.density, second.density))
    else:
        material = random_material(rng, h)

    frames = int(rng.integers(FRAMES[0], FRAMES[1] + 1))
    dt_safety = float(rng.uniform(0.1, 1.0))
    dt_estimate = 0.2 * dt_safety * h / material.wave_speed   # skinny tets: below h / c
    frame_time = min(log_uniform(rng, 1e-3, 0.05), STEP_BUDGET * dt_estimate / frames)
    simulation = dict(frames=fmt(frames), frame_time=fmt(frame_time), dt_safety=fmt(dt_safety),
                      gravity=fmt(rng.normal(size=3) * rng.uniform(0, 12)),
                      initial_velocity=fmt(rng.normal(size=3) * log_uniform(rng, 1e-3, 3.0)),
                      velocity_damping=fmt(rng.uniform(0, 3) if rng.random() < 0.3 else 0.0))
    if rng.random() < 0.5:
        simulation["fixed"] = pick(rng, ["lambda X: X[:, 0] <= X[:, 0].min() + 1e-9",
                                         "lambda X: X[:, 1] <= X[:, 1].min() + 1e-9"])
    extra = ""
    if colliders != "none":
        simulation["ground_height"] = fmt(lo[1] - log_uniform(rng, 1e-3, 0.5) * edge)
        simulation["ground_friction"] = fmt(rng.uniform(0, 1.5))
    if colliders == "ground+sphere":   # beside the body, clear of it (a start inside is refused)
        radius = log_uniform(rng, 0.2, 2.0) * edge
        centre = (hi[0] + radius + log_uniform(rng, 1e-3, 0.5) * edge, rng.uniform(lo[1], hi[1]), rng.uniform(lo[2], hi[2]))
        extra = (f"\n    colliders=(SphereCollider(name='tool', radius={fmt(radius)}, mu={fmt(rng.uniform(0, 1))}, "
                 f"motion={fmt(centre)}),),")
    if colliders == "ground+box":   # a wall beside the body, clear of it
        half = np.array([log_uniform(rng, 0.2, 2.0) * edge, (hi[1] - lo[1]), (hi[2] - lo[2])])
        centre = (hi[0] + half[0] + log_uniform(rng, 1e-3, 0.5) * edge, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
        extra = (f"\n    colliders=(BoxCollider(name='wall', half_size={fmt(half)}, mu={fmt(rng.uniform(0, 1))}, "
                 f"motion={fmt(centre)}),),")
    levels = dict(count=fmt(count), element=repr(element), mode=repr(mode),
                  start_level=fmt(int(rng.integers(count))), linear_tol=fmt(rng.uniform(0.01, 0.3)),
                  coarsen_tol=fmt(rng.uniform(0.05, 1.0)), hysteresis=fmt(rng.uniform(0.2, 1.0)),
                  recovery_tol=pick(rng, ["None", fmt(rng.uniform(0.02, 0.5))]),
                  switch_interval=fmt(int(rng.integers(1, 17))), recovery_every=fmt(int(rng.integers(1, 4))),
                  precompute_samples=fmt(int(rng.integers(4, 13))))
    parts = dict(geometry=(constructor, geometry_kw), material=("", dict(source=material.source)),
                 simulation=("Simulation", simulation), levels=("Levels", levels))
    return Case(number, layout, parts, extra, mesh, (lo, hi))


# ------------------------------------------------------------------ breaking one field
# (part, keyword, bad source texts, what the line must say). The material's are applied to an
# isotropic material; the geometry's only to a geometry that has the keyword.
BREAKS = [
    ("material", "E", ["0.0", "-2e6"], ["E must be positive"]),
    ("material", "E", ["1e300", "5e13", "0.5"], ["lies outside the physical range", "give E in Pa"]),
    ("material", "E", ["float('nan')", "float('inf')"], ["E must be finite"]),
    ("material", "E", ["'2e6'", "None"], ["E must be a number"]),
    ("material", "nu", ["0.5", "-1.0", "0.7"], ["nu must lie in (-1, 0.5)"]),
    ("material", "density", ["0.0", "-1000.0"], ["density must be positive"]),
    ("material", "density", ["1e300", "1e6", "0.01"], ["kg/m^3 lies outside the physical range"]),
    ("material", "shear_viscosity", ["-1.0"], ["viscosities must be non-negative"]),
    ("material", "shear_viscosity", ["1e13", "1e300"], ["viscosity", "above the physical"]),
    ("material", "densty", ["1000.0"], ["isotropic() has no argument 'densty'", "did you mean 'density'?"]),
    ("simulation", "frames", ["0", "-3", "2.5"], ["Simulation.frames", "a positive integer"]),
    ("simulation", "frames", ["10 ** 9"], ["Simulation.frames", "over the limit of 1e+08"]),
    ("simulation", "frame_time", ["0.0", "-0.01", "float('inf')", "float('nan')"], ["Simulation.frame_time"]),
    ("simulation", "dt", ["0.0", "-1e-4"], ["Simulation.dt", "must be positive"]),
    ("simulation", "dt", ["10.0"], ["Simulation.dt", "exceeds the stable limit"]),
    ("simulation", "dt_safety", ["0.0", "1.5"], ["Simulation.dt_safety"]),
    ("simulation", "gravity", ["(0.0, float('nan'), 0.0)", "(0.0, -9.81)", "-9.81"], ["Simulation.gravity"]),
    ("simulation", "velocity_damping", ["-1.0"], ["Simulation.velocity_damping"]),
    ("simulation", "ground_height", ["float('nan')", "float('inf')"], ["Simulation.ground_height"]),
    ("simulation", "ground_friction", ["-0.1", "float('inf')"], ["Simulation.ground_friction"]),
    ("simulation", "initial_velocity", ["(float('nan'), 0.0, 0.0)", "3.0"], ["Simulation.initial_velocity"]),
    ("simulation", "fixed", ["lambda X: X[:, 0] < X[:, 0].min() - 1.0"], ["Simulation.fixed", "selects no vertex"]),
    ("simulation", "frame_tme", ["0.01"], ["Simulation has no field 'frame_tme'", "did you mean 'frame_time'?"]),
    ("levels", "count", ["0", "9", "2.5"], ["Levels.count"]),
    ("levels", "element", ["'cubic'"], ["Levels.element"]),
    ("levels", "mode", ["'fast'"], ["Levels.mode"]),
    ("levels", "linear_tol", ["0.0", "1.0"], ["Levels.linear_tol"]),
    ("levels", "coarsen_tol", ["0.0", "-1.0"], ["Levels.coarsen_tol"]),
    ("levels", "hysteresis", ["0.0", "1.5"], ["Levels.hysteresis"]),
    ("levels", "switch_interval", ["0", "1.5"], ["Levels.switch_interval"]),
    ("levels", "recovery_every", ["0", "2.5"], ["Levels.recovery_every"]),
    ("levels", "precompute_samples", ["1"], ["Levels.precompute_samples"]),
    ("geometry", "cells", ["(0, 1, 1)", "(2, 1)"], ["Box.cells"]),
    ("geometry", "size", ["(0.0, 0.2, 0.2)", "(-1.0, 1.0, 1.0)"], ["Box.size"]),
    ("geometry", "radius", ["-0.1", "0.0"], ["Sphere.radius"]),
    ("geometry", "pitch", ["0.0", "-0.05"], ["Sphere.pitch"]),
    ("geometry", "scale", ["0.0", "-1.0"], ["TetMesh.from_file scale"]),
    ("geometry", "path", ["'missing.vtu'"], ["missing.vtu"]),
    ("extra", "colliders", ["(SphereCollider(name='tool', radius=-0.1),)"], ["SphereCollider 'tool'.radius"]),
    ("extra", "colliders", ["(PlaneCollider(name='ground'),)"], ["names must differ"]),
    ("extra", "colliders", ["INSIDE"], ["SphereCollider 'tool'.motion", "lie inside", "start it clear"]),
    ("simulation", "ground_height", ["ABOVE"], ["Simulation.ground_height", "lie inside", "start it clear"]),
]


def break_one(rng, case):
    """The case with one field broken (in place); its expected message fragments."""
    geometry_kw = case.parts["geometry"][1]
    usable = [b for b in BREAKS if b[0] != "geometry" or b[1] in geometry_kw]
    usable = [b for b in usable if not (b[2] == ["(PlaneCollider(name='ground'),)"] and "ground_height" not in
                                        case.parts["simulation"][1])]
    part, key, values, expect = usable[int(rng.integers(len(usable)))]
    value = pick(rng, values)
    lo, hi = case.box
    if value in ("INSIDE", "ABOVE"):   # free vertices inside (fixed ones may lie anywhere): none fixed
        case.parts["simulation"][1].pop("fixed", None)
    if value == "INSIDE":   # a sphere at the body's centre that holds all of it
        value = f"(SphereCollider(name='tool', radius={fmt(0.6 * np.linalg.norm(hi - lo))}, motion={fmt((lo + hi) / 2)}),)"
    elif value == "ABOVE":   # a ground plane through the body's middle
        value = fmt((lo[1] + hi[1]) / 2)
    if part == "material":
        kw = isotropic_kwargs(rng, 0.1)
        kw[key] = value
        case.parts["material"] = ("", dict(source=call("isotropic", kw)))
    elif part == "extra":
        case.extra = f"\n    {key}={value},"
    else:
        case.parts[part][1][key] = value
    case.broken, case.expect = f"{part}.{key}", tuple(expect)
    return case


# ------------------------------------------------------------------ writing and running
HEADER = """\
import numpy as np
from sim.materials import anisotropic, isotropic, orthotropic, rotated
from sim.scene import (Box, BoxCollider, Levels, PlaneCollider, Regions, Scene, Simulation, Sphere, SphereCollider,
                       TetMesh)
"""


def scene_source(case):
    lines = [HEADER, "SCENE = Scene(", "    name='fuzz',"]
    for name, (constructor, kw) in case.parts.items():
        text = kw["source"] if name == "material" else call(constructor, kw)
        lines.append(f"    {name}={text},")
    lines.append(case.extra.lstrip("\n") if case.extra else "")
    lines.append(")")
    return "\n".join(line for line in lines if line) + "\n"


def write_case(case, folder):
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "fuzz_scene.py")
    with open(path, "w") as f:
        f.write(scene_source(case))
    if case.mesh is not None:
        import meshio

        meshio.write(os.path.join(folder, "mesh.vtu"), meshio.Mesh(case.mesh[0], [("tetra", case.mesh[1])]))
    return path


class CaseTimeout(BaseException):
    """Raised by the alarm: BaseException, so that main's handlers do not take it for the scene's."""


@dataclasses.dataclass
class Outcome:
    status: object      # exit status, or "hang" / "traceback"
    err: str
    seconds: float


def run_case(path, out_dir, seconds=CASE_SECONDS):
    """main.main on the scene file, headless with the null renderer: its Outcome. A case past
    ``seconds`` is a hang. The alarm acts between Python bytecodes; a hang inside one kernel
    launch or compile ends the process a minute later with every thread's traceback."""
    import main

    def alarm(signum, frame):
        raise CaseTimeout()

    err = io.StringIO()
    previous = signal.signal(signal.SIGALRM, alarm)
    start = time.perf_counter()
    try:   # both timers are set inside, so that the finally always clears them
        signal.alarm(int(seconds))
        faulthandler.dump_traceback_later(seconds + 60, exit=True, file=sys.__stderr__)   # pytest captures sys.stderr
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = main.main([path, "--headless", "--renderer", "null", "--no-video", "--out", out_dir])
    except CaseTimeout:
        status = "hang"
    except Exception:  # noqa: BLE001 - what the fuzzer is looking for
        status, err = "traceback", io.StringIO(err.getvalue() + traceback.format_exc())
    finally:
        signal.alarm(0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, previous)
    if status == 130:   # main took a Ctrl+C: it was meant for the fuzzer
        raise KeyboardInterrupt
    return Outcome(status, err.getvalue(), time.perf_counter() - start)


PROGRESS = re.compile(r"^\d+/\d+ t=")   # main.progress's lines


def error_lines(err):
    """stderr without the progress bar (carriage-return updates) and notes: what main reported."""
    lines = [line.rsplit("\r", 1)[-1].strip() for line in err.splitlines()]
    return [line for line in lines if line and not line.startswith("note:") and not PROGRESS.match(line)]


def verdict(case, outcome, path, out_dir):
    """None if the outcome is the one the input must have, else what is wrong."""
    if outcome.status in ("hang", "traceback"):
        return f"{outcome.status} after {outcome.seconds:.0f} s:\n{outcome.err[-2000:]}"
    if "Traceback" in outcome.err:
        return f"exit {outcome.status} with a traceback:\n{outcome.err[-2000:]}"
    lines = error_lines(outcome.err)
    if case.broken is None:
        if outcome.status == EXIT_OK:
            from sim.output import STATS_FILE

            try:
                with open(os.path.join(out_dir, STATS_FILE)) as f:
                    rows = list(csv.DictReader(f))
            except OSError as error:
                return f"exit 0 without a stats.csv: {error}"
            frames = int(case.parts["simulation"][1]["frames"])
            end = frames * float(case.parts["simulation"][1]["frame_time"])
            if len(rows) != frames or int(rows[-1]["frame"]) != frames:
                return f"stats.csv has {len(rows)} rows for {frames} frames"
            # the last frame ends on its time (stats.csv prints 6 decimals)
            return None if abs(float(rows[-1]["time"]) - end) <= 1e-6 else f"the run ended at t = {rows[-1]['time']} s, not {end:.6f} s"
        if outcome.status == EXIT_BLOW_UP:
            one = len(lines) == 1 and lines[0].startswith(f"error: {path}: ")
            return None if one else f"exit 3 without a one-line diagnosis: {outcome.err[-1000:]}"
        return f"a valid scene got exit {outcome.status}: {outcome.err[-1000:]}"
    if outcome.status != EXIT_BAD_INPUT:
        return f"a scene with {case.broken} broken got exit {outcome.status}, not 2: {outcome.err[-1000:]}"
    if len(lines) != 1 or path not in lines[0]:
        return f"not one line naming {path}: {outcome.err[-1000:]}"
    missing = [text for text in case.expect if text not in lines[0]]
    return f"the line does not say {missing}: {lines[0]}" if missing else None


def run_fuzz(count, seed=SEED, log=print, only=None):
    """Run ``count`` cases; returns [(case, outcome, problem or None)]. only: the number of the
    one case to run (the others are drawn, not run), whose folder is kept: a reproduction."""
    from sim.runner import CACHE_ENV

    rng = np.random.default_rng(seed)
    results = []
    work = tempfile.mkdtemp(prefix="fuzz-runs-")
    previous_cache = os.environ.get(CACHE_ENV)
    os.environ.setdefault(CACHE_ENV, os.path.join(work, "cache"))   # the tests set their own
    try:
        for number in range(count):
            case = random_case(rng, number)
            if rng.random() < INVALID_SHARE:
                break_one(rng, case)
            if only is not None and number != only:
                continue
            folder = os.path.join(work, f"case{number}")
            path = write_case(case, folder)
            outcome = run_case(path, os.path.join(folder, "out"))
            problem = verdict(case, outcome, path, os.path.join(folder, "out"))
            results.append((case, outcome, problem))
            log(f"{case.describe()}: exit {outcome.status} in {outcome.seconds:.1f} s" +
                (f"\n  PROBLEM {problem}\n  scene kept in {folder}" if problem else ""))
            if only is not None:
                log(f"  scene {path}\n  stderr: {outcome.err.strip()[-3000:]}")
            elif not problem:
                shutil.rmtree(folder, ignore_errors=True)
    finally:
        if previous_cache is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = previous_cache
        if only is None and not any(problem for _, _, problem in results):
            shutil.rmtree(work, ignore_errors=True)
    return results


def outcome_table(results):
    """Text table: cases by kind and outcome, problems, and the slowest case."""
    counts = collections.Counter(("valid" if c.broken is None else f"invalid {c.broken.split('.')[0]}", o.status)
                                 for c, o, _ in results)
    problems = sum(p is not None for _, _, p in results)
    lines = [f"{len(results)} cases, {problems} failed, {sum(o.seconds for _, o, _ in results):.0f} s "
             f"(slowest {max((o.seconds for _, o, _ in results), default=0):.1f} s)",
             f"{'kind':22s} {'exit':>9s} {'cases':>6s}"]
    for (kind, status), n in sorted(counts.items(), key=lambda item: (item[0][0], str(item[0][1]))):
        lines.append(f"{kind:22s} {str(status):>9s} {n:6d}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description="Run random valid and invalid scenes for a few frames each.")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--only", type=int, metavar="CASE", help="run only this case (of --count drawn) and keep it")
    args = parser.parse_args(argv)
    results = run_fuzz(max(args.count, (args.only or 0) + 1), args.seed, only=args.only)
    print(outcome_table(results))
    return 1 if any(problem for _, _, problem in results) else 0


if __name__ == "__main__":
    sys.exit(main())
