"""The scene format: plain frozen dataclasses in SI units, validated on construction.

A scene file builds one ``Scene`` and names it ``SCENE``; variants are made with
``dataclasses.replace``. Every field documents its unit and default.
Coordinates: y is up, gravity points along -y by default.
"""
import difflib
import inspect
import math
import re
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from hierarchy.memory import MEMORY_LIMIT_BYTES, estimate_memory
from sim.colliders import (COLLIDER_CLASSES, GROUND_NAME, LOAD_CLASSES, BoxCollider, PlaneCollider,  # noqa: F401
                           PointLoad, SphereCollider, SurfacePressure)
from sim.errors import SceneError  # noqa: F401  (raised here, and imported from here by callers)
from sim.materials import Material
from sim.tolerances import SwitchingTolerances


def _require(condition, field_name, message):
    """Raise SceneError(field_name: message) unless ``condition()`` holds. It is a callable so
    that a value of the wrong type (a string, None, a number where a tuple belongs) fails the
    check with this message instead of escaping as a TypeError from the comparison."""
    wrong_type = False
    try:
        holds = bool(condition())
    except (TypeError, ValueError, OverflowError):
        holds, wrong_type = False, True
    if wrong_type or not holds:
        raise SceneError(f"{field_name}: {message}" + (" (a value of the wrong type)" if wrong_type else ""))


def _finite_vector(value, n=3):
    return len(value) == n and all(np.isfinite(float(v)) for v in value)


# ---------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Box:
    """A box of nx x ny x nz cubes, each split into tetrahedra.

    cells: cube counts along x, y, z; size: edge lengths (m), default 1 x 0.25 x 0.25;
    origin: position of the (min x, min y, min z) corner (m);
    cube_split: "kuhn" (6 tets per cube, 1 similarity class) or "five" (the paper's).
    """
    cells: tuple = (8, 2, 2)
    size: tuple = (1.0, 0.25, 0.25)
    origin: tuple = (0.0, 0.0, 0.0)
    cube_split: str = "kuhn"

    def __post_init__(self):
        _require(lambda: len(self.cells) == 3 and all(int(c) == c and c >= 1 for c in self.cells),
                 "Box.cells", f"three positive integers expected, got {self.cells}")
        _require(lambda: _finite_vector(self.size) and all(s > 0 for s in self.size),
                 "Box.size", f"three positive lengths (m) expected, got {self.size}")
        _require(lambda: _finite_vector(self.origin), "Box.origin", f"three finite coordinates (m) expected, got {self.origin}")
        _require(lambda: self.cube_split in ("kuhn", "five"), "Box.cube_split",
                 f"'kuhn' or 'five' expected, got {self.cube_split!r}")


@dataclass(frozen=True)
class Sphere:
    """A voxelized sphere (an icosphere surface filled with Kuhn-split voxels).

    radius: m; center: m; pitch: voxel edge, m; subdivisions: icosphere detail of the rendered surface.
    """
    radius: float = 0.2
    center: tuple = (0.0, 0.5, 0.0)
    pitch: float = 0.08
    subdivisions: int = 3

    def __post_init__(self):
        _require(lambda: self.radius > 0, "Sphere.radius", f"must be positive (m), got {self.radius}")
        _require(lambda: 0 < self.pitch <= self.radius, "Sphere.pitch",
                 f"must lie in (0, radius] (m), got {self.pitch}")
        _require(lambda: np.isfinite(self.radius), "Sphere.radius", f"must be finite (m), got {self.radius}")
        _require(lambda: _finite_vector(self.center), "Sphere.center", f"three finite coordinates (m) expected, got {self.center}")
        _require(lambda: int(self.subdivisions) == self.subdivisions and 0 <= self.subdivisions <= 6,
                 "Sphere.subdivisions", f"an integer in 0..6 expected, got {self.subdivisions}")


@dataclass(frozen=True)
class MeshFile:
    """A mesh file: a watertight surface (OBJ/STL/PLY/GLB, read by trimesh), voxelized; or a
    tetrahedral mesh (Gmsh .msh, .vtu, .vtk, Medit .mesh, read by meshio) used as level 0.

    path: relative to the scene file or absolute; pitch: voxel edge of a surface, m;
    scale: factor applied to the file's coordinates; offset: translation after scaling, m.
    """
    path: str = ""
    pitch: float = 0.05
    scale: float = 1.0
    offset: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        _require(lambda: bool(self.path), "MeshFile.path", "a mesh file path is required")
        _require(lambda: self.pitch > 0, "MeshFile.pitch", f"must be positive (m), got {self.pitch}")
        _require(lambda: self.scale > 0, "MeshFile.scale", f"must be positive, got {self.scale}")


@dataclass(frozen=True)
class TetMesh:
    """Any tetrahedral mesh given as arrays: vertices (N, 3) in m, tets (T, 4) vertex indices.
    source: the file they came from (``TetMesh.from_file``), named in error messages."""
    vertices: np.ndarray = None
    tets: np.ndarray = None
    source: str = ""

    def __post_init__(self):  # shapes only; hierarchy.tree.validate_tet_mesh checks the rest when it is built
        _require(lambda: np.ndim(self.vertices) == 2 and np.ndim(self.tets) == 2, "TetMesh",
                 "vertices (N, 3) and tets (T, 4) arrays expected")

    @classmethod
    def from_file(cls, path, scale=1.0, offset=(0.0, 0.0, 0.0)):
        """The tetrahedra of a volume mesh file (Gmsh .msh, .vtu, .vtk, Medit .mesh; read by meshio).

        path: absolute, or relative to the file that calls this (the scene file);
        coordinates are multiplied by scale, then offset (m) is added.
        """
        import os

        from hierarchy.mesh import MeshError, load_tet_mesh

        if not os.path.isabs(path):
            caller = inspect.stack()[1].filename
            path = os.path.join(os.path.dirname(os.path.abspath(caller)), path)
        _require(lambda: scale > 0 and np.isfinite(scale), "TetMesh.from_file scale", f"must be positive, got {scale}")
        _require(lambda: _finite_vector(offset), "TetMesh.from_file offset", f"three finite coordinates (m) expected, got {offset}")
        try:
            vertices, tets = load_tet_mesh(path)
        except MeshError as error:
            raise SceneError(f"TetMesh.from_file: {error}") from None
        return cls(vertices * scale + np.asarray(offset, dtype=np.float64), tets, source=path)


# ---------------------------------------------------------------- materials
@dataclass(frozen=True)
class Regions:
    """An inhomogeneous body: ``region(centroids (T, 3) m) -> (T,) int`` indexes ``materials``.

    It is evaluated at the centroids of the finest tetrahedra.
    """
    materials: tuple = ()
    region: Callable = None

    def __post_init__(self):
        _require(lambda: len(self.materials) >= 1 and all(isinstance(m, Material) for m in self.materials),
                 "Regions.materials", "a non-empty tuple of Material expected")
        _require(lambda: callable(self.region), "Regions.region", "a function of positions expected")


def regions(materials, region):
    """Shorthand: ``regions([soft, stiff], lambda x: x[:, 0] > 0.5)``."""
    return Regions(tuple(materials), region)


# ---------------------------------------------------------------- the run
@dataclass(frozen=True)
class Simulation:
    """Time stepping, loads and boundary conditions.

    frames: frames to simulate (and render); frame_time: simulated seconds per frame;
    dt: the longest time step, s; None picks dt_safety x the stable limit of the finest active
        level (re-chosen when the finest active level changes); a number fixes it. Each frame is
        split into the fewest equal steps no longer than that (sim.timestep.equal_steps);
    dt_safety: fraction of the CFL limit used when dt is None;
    gravity: m/s^2; velocity_damping: mass-proportional damping, 1/s;
    fixed: ``fixed(rest positions (N, 3)) -> (N,) bool``, vertices held in place (None: free body);
    fixed_components: ((predicate, "xz"), ...): the named displacement components of the vertices
        a predicate selects stay zero (symmetry planes, rollers);
    loads: PointLoad(name, where, force) forces (N) on vertex sets and SurfacePressure(name, where,
        pressure) pressures (Pa) on boundary faces, constant or functions of time;
    prescribed: ((predicate, displacement), ...): the vertices a predicate of rest positions selects
        move rigidly by ``displacement`` (3,) m, or a function of time t (s) returning one, from
        their rest positions (sim.prescribed): they are fixed vertices that follow a path;
    ground_height: y of a ground plane (m) or None, a PlaneCollider named "ground";
    ground_friction: its Coulomb friction coefficient mu (>= 0: 0 slips, tan(slope) sticks);
    initial_velocity: m/s, applied to every vertex;
    static: relax to the equilibrium instead of stepping in time (dynamic relaxation with kinetic
        damping; ``Run.solve_static``): the run writes the rest shape and the equilibrium;
    static_tol: the equilibrium is reached when the residual force is this fraction of the
        forces acting (sim.static).
    """
    frames: int = 120
    frame_time: float = 1.0 / 30.0
    dt: float | None = None
    dt_safety: float = 0.4
    gravity: tuple = (0.0, -9.81, 0.0)
    velocity_damping: float = 0.0
    fixed: Callable | None = None
    ground_height: float | None = None
    ground_friction: float = 0.5
    initial_velocity: tuple = (0.0, 0.0, 0.0)
    fixed_components: tuple = ()
    loads: tuple = ()
    prescribed: tuple = ()
    static: bool = False
    static_tol: float = 1e-3

    def __post_init__(self):
        _require(lambda: int(self.frames) == self.frames and self.frames >= 1, "Simulation.frames",
                 f"a positive integer expected, got {self.frames}")
        _require(lambda: 0 < self.frame_time < np.inf, "Simulation.frame_time",
                 f"must be positive and finite (s), got {self.frame_time}")
        _require(lambda: self.dt is None or 0 < self.dt < np.inf, "Simulation.dt",
                 f"must be positive (s) or None, got {self.dt}")
        _require(lambda: 0 < self.dt_safety <= 1, "Simulation.dt_safety", f"must lie in (0, 1], got {self.dt_safety}")
        _require(lambda: _finite_vector(self.gravity), "Simulation.gravity",
                 f"three finite components (m/s^2) expected, got {self.gravity}")
        _require(lambda: _finite_vector(self.initial_velocity), "Simulation.initial_velocity",
                 f"three finite components (m/s) expected, got {self.initial_velocity}")
        _require(lambda: self.ground_height is None or np.isfinite(self.ground_height), "Simulation.ground_height",
                 f"a finite height (m) or None expected, got {self.ground_height}")
        _require(lambda: self.velocity_damping >= 0, "Simulation.velocity_damping", "must be non-negative (1/s)")
        _require(lambda: self.fixed is None or callable(self.fixed), "Simulation.fixed",
                 "a function of rest positions or None expected")
        _require(lambda: np.isfinite(self.ground_friction) and self.ground_friction >= 0, "Simulation.ground_friction",
                 f"a non-negative Coulomb friction coefficient expected, got {self.ground_friction}")
        _require(lambda: isinstance(self.fixed_components, (tuple, list)), "Simulation.fixed_components",
                 "a tuple of (predicate, components such as 'xz') pairs expected")
        _require(lambda: all(isinstance(load, LOAD_CLASSES) for load in self.loads), "Simulation.loads",
                 "a tuple of PointLoad and SurfacePressure expected")
        _require(lambda: isinstance(self.prescribed, (tuple, list)), "Simulation.prescribed",
                 "a tuple of (predicate, displacement) pairs expected")
        _require(lambda: isinstance(self.static, bool), "Simulation.static", f"True or False expected, got {self.static!r}")
        _require(lambda: 0 < self.static_tol < 1, "Simulation.static_tol", f"must lie in (0, 1), got {self.static_tol}")


ELEMENTS = ("linear", "quadratic")
TIME_STEPPING = ("multirate", "global")


@dataclass(frozen=True)
class Levels(SwitchingTolerances):
    """The hierarchy and the level switching (paper sections 4 and 5).

    count: number of element levels in the hierarchy (level 0 is the scene's mesh);
    element: "linear" (4-node tets, the paper's method) or "quadratic" (10-node tets on the
        same tree, accurate in bending with few elements across; docs/method.md);
    mode: "adaptive" (switch locally) or "uniform" (every tet of ``uniform_level`` active);
    uniform_level: level used in uniform mode, None = finest;
    start_level: level active at the start in adaptive mode;
    max_level: finest level adaptive mode may use, None = finest;
    linear_tol: relative deviation of a coarse tet's fine body (its homogenized stress) from what the coarse
        element computes at the same strain, which bounds the tet's strain range (paper 4.1, docs/method.md): a tet
        of one material has an unbounded range, so only the recovery indicator refines it;
    coarsen_tol: paper 5 (iii), children's strain may differ from the parent's by this fraction of the range
        (where the range is unbounded, of recovery_tol times the body's energy RMS strain);
    hysteresis: paper 5 (i), the parent's strain must lie within this fraction of its range to coarsen;
    recovery_tol: refine where a tet's recovery (Zienkiewicz-Zhu) error estimate, the RMS over its
        nodes of the recovered nodal strain minus its own in its C's energy norm, exceeds this
        fraction of the body's energy RMS strain, a level-l tet's by 8^(l/2) times that (the error
        is extensive: a child holds 1/8 of its parent's volume; docs/method.md); None: off.
        0.2: the loosest of 0.1, 0.15, 0.2 and 0.3 that keeps the coarse-base bench cantilever
        within 2 % of its converged tip (bench/results.md);
    recovery_floor: strain below which the recovery indicator never refines (noise, rest);
    precompute_samples: alphas sampled per basis and sign for the strain ranges;
    switch_interval: steps of the finest active level between level-switching passes (strains
        change little in one step); passes run where a cycle begins (time_stepping), so with a
        cycle longer than this, every cycle;
    recovery_every: the recovery indicator (and with it coarsening, which must pass it) runs every
        this many passes; the passes between check the level selection condition alone, the
        material-validity trigger, which stays as prompt. The indicator follows the bending field,
        which changes little in 2 x 8 steps, and costs most of a pass (bench/results.md);
    time_stepping: "multirate", each active level at its own step, the finest level's h times
        2^(finest - level), within every level's stable limit: a cycle of 2^(finest - coarsest)
        finest steps evaluates a level's elements at its own rate (docs/method.md); "global",
        every level at the finest active level's step.
    """
    count: int = 3
    element: str = "quadratic"
    mode: str = "adaptive"
    uniform_level: int | None = None
    start_level: int = 0
    max_level: int | None = None
    linear_tol: float = 0.05
    precompute_samples: int = 24
    switch_interval: int = 8
    time_stepping: str = "multirate"
    # and SwitchingTolerances' coarsen_tol, hysteresis, recovery_tol, recovery_floor, recovery_every

    def __post_init__(self):
        _require(lambda: int(self.count) == self.count and 1 <= self.count <= 8, "Levels.count",
                 f"an integer in 1..8 expected, got {self.count}")
        _require(lambda: self.mode in ("adaptive", "uniform"), "Levels.mode",
                 f"'adaptive' or 'uniform' expected, got {self.mode!r}")
        _require(lambda: self.element in ELEMENTS, "Levels.element",
                 f"{' or '.join(repr(e) for e in ELEMENTS)} expected, got {self.element!r}")
        for name in ("uniform_level", "max_level"):
            value = getattr(self, name)
            _require(lambda: value is None or (int(value) == value and 0 <= value < self.count), f"Levels.{name}",
                     f"an integer in 0..{self.count - 1} or None expected, got {value}")
        _require(lambda: int(self.start_level) == self.start_level and 0 <= self.start_level < self.count,
                 "Levels.start_level", f"an integer in 0..{self.count - 1} expected, got {self.start_level}")
        _require(lambda: self.max_level is None or self.start_level <= self.max_level, "Levels.start_level",
                 f"{self.start_level} is above max_level {self.max_level}: adaptive runs start at or below it")
        _require(lambda: 0 < self.linear_tol < 1, "Levels.linear_tol", f"must lie in (0, 1), got {self.linear_tol}")
        _require(lambda: self.coarsen_tol > 0, "Levels.coarsen_tol", f"must be positive, got {self.coarsen_tol}")
        _require(lambda: 0 < self.hysteresis <= 1, "Levels.hysteresis", f"must lie in (0, 1], got {self.hysteresis}")
        _require(lambda: int(self.switch_interval) == self.switch_interval and self.switch_interval >= 1,
                 "Levels.switch_interval", f"a positive integer expected, got {self.switch_interval}")
        _require(lambda: self.time_stepping in TIME_STEPPING, "Levels.time_stepping",
                 f"{' or '.join(repr(m) for m in TIME_STEPPING)} expected, got {self.time_stepping!r}")
        _require(lambda: int(self.recovery_every) == self.recovery_every and self.recovery_every >= 1,
                 "Levels.recovery_every", f"a positive integer expected, got {self.recovery_every}")
        _require(lambda: self.recovery_tol is None or self.recovery_tol > 0, "Levels.recovery_tol",
                 f"must be positive or None, got {self.recovery_tol}")
        _require(lambda: self.recovery_floor >= 0, "Levels.recovery_floor",
                 f"must be non-negative, got {self.recovery_floor}")
        _require(lambda: int(self.precompute_samples) == self.precompute_samples and self.precompute_samples >= 2,
                 "Levels.precompute_samples", f"an integer >= 2 expected, got {self.precompute_samples}")

    @property
    def finest(self):
        return self.count - 1


@dataclass(frozen=True)
class Render:
    """How frames look. resolution: (width, height) px; camera_position, camera_lookat: m;
    fov: vertical field of view, degrees; color_by: "level", "strain" or "material";
    wall_x: x of a wall drawn behind fixed vertices (None: no wall); edges: draw the element
    edges of the simulated surface (the tets' own, also for bodies whose embedded surface is
    drawn otherwise); legend: draw what the colours mean; colliders: draw the sphere and box
    colliders where they are (False: they would hide what they press)."""
    resolution: tuple = (960, 540)
    camera_position: tuple = (0.5, 0.6, 2.2)
    camera_lookat: tuple = (0.5, 0.0, 0.0)
    fov: float = 45.0
    color_by: str = "level"
    wall_x: float | None = None
    edges: bool = False
    legend: bool = True
    colliders: bool = True

    def __post_init__(self):
        _require(lambda: len(self.resolution) == 2 and all(int(r) == r and 16 <= r <= 8192 for r in self.resolution),
                 "Render.resolution", f"(width, height) in 16..8192 px expected, got {self.resolution}")
        _require(lambda: self.color_by in ("level", "strain", "material"), "Render.color_by",
                 f"'level', 'strain' or 'material' expected, got {self.color_by!r}")
        _require(lambda: 1 <= self.fov <= 170, "Render.fov", f"must lie in [1, 170] degrees, got {self.fov}")


@dataclass(frozen=True)
class Scene:
    """One simulation: what body, what material, how it is held and stepped, how it looks.

    name: output folder name; description: one line for ``main.py --list``;
    geometry: Box, Sphere, MeshFile or TetMesh; material: a Material or Regions;
    probes: {name: predicate(rest positions (N, 3)) -> (N,) bool}; the mean displacement
        of the level-0 vertices selected is recorded every frame (m);
    colliders: SphereCollider, BoxCollider and PlaneCollider (sim.colliders) the body touches;
        the force on each goes to stats.csv as <name>_force_x, _y, _z.
    """
    name: str
    description: str = ""
    geometry: object = field(default_factory=Box)
    material: object = None
    simulation: Simulation = field(default_factory=Simulation)
    levels: Levels = field(default_factory=Levels)
    render: Render = field(default_factory=Render)
    probes: dict = field(default_factory=dict)
    colliders: tuple = ()

    def __post_init__(self):
        _require(lambda: bool(re.fullmatch(r"[A-Za-z0-9_\-]+", str(self.name))), "Scene.name",
                 f"letters, digits, '_' or '-' expected, got {self.name!r}")
        _require(lambda: isinstance(self.geometry, (Box, Sphere, MeshFile, TetMesh)), "Scene.geometry",
                 f"Box, Sphere, MeshFile or TetMesh expected, got {type(self.geometry).__name__}")
        _require(lambda: isinstance(self.material, (Material, Regions)), "Scene.material",
                 f"a Material (isotropic(...), orthotropic(...), ...) or regions(...) expected, "
                 f"got {type(self.material).__name__}")
        for m in self.materials:
            _require(lambda: np.isfinite(m.density) and np.all(np.isfinite(m.C)) and np.all(np.isfinite(m.D)),
                     "Scene.material", f"material {m.name!r}: density, C and D must be finite")
        if isinstance(self.geometry, Box):  # refuse before box_mesh builds a level 0 that cannot fit
            tets = (6 if self.geometry.cube_split == "kuhn" else 5) * math.prod(int(c) for c in self.geometry.cells)
            need = estimate_memory(tets, 1)  # too many levels of a level 0 that fits: build_tree says so
            _require(lambda: need <= MEMORY_LIMIT_BYTES, "Box.cells",
                     f"{tuple(self.geometry.cells)} cubes make {tets:,} level-0 tets, about {need / 2 ** 30:.1f} GiB "
                     f"(limit {MEMORY_LIMIT_BYTES / 2 ** 30:.0f} GiB); use fewer cells")
        for probe, predicate in self.probes.items():
            _require(lambda: callable(predicate), f"Scene.probes[{probe!r}]", "a function of rest positions expected")
        _require(lambda: all(isinstance(c, COLLIDER_CLASSES) for c in self.colliders), "Scene.colliders",
                 "a tuple of SphereCollider, BoxCollider and PlaneCollider expected")
        names = [c.name for c in self.all_colliders]
        _require(lambda: len(set(names)) == len(names), "Scene.colliders",
                 f"names must differ (they prefix stats.csv columns; the ground plane is {GROUND_NAME!r}), got {names}")

    @property
    def all_colliders(self):
        """Scene.colliders, after the ground plane when Simulation.ground_height is set."""
        simulation = self.simulation
        ground = () if simulation.ground_height is None else (
            PlaneCollider(name=GROUND_NAME, motion=(0.0, float(simulation.ground_height), 0.0),
                          mu=float(simulation.ground_friction)),)
        return ground + tuple(self.colliders)

    @property
    def materials(self):
        """The tuple of distinct materials (one for a homogeneous body)."""
        return self.material.materials if isinstance(self.material, Regions) else (self.material,)


SCENE_CLASSES = (Box, Sphere, MeshFile, TetMesh, Regions, Simulation, Levels, Render, Scene) + LOAD_CLASSES + COLLIDER_CLASSES


def _scene_functions():
    """The functions a scene file calls, by name (their TypeErrors are the user's)."""
    from sim import materials
    return {f.__name__: f for f in (materials.isotropic, materials.orthotropic, materials.anisotropic,
                                    materials.rotated, regions)}


def explain_type_error(error):
    """Turn a TypeError from a scene class or a scene function into one line naming the field:
    'Class has no field x (did you mean y?)', 'isotropic() has no argument x (...)',
    "Scene needs the field 'name'", "isotropic() needs the argument 'density'"; None for any other."""
    text = str(error)
    classes = {cls.__name__: [f.name for f in fields(cls)] for cls in SCENE_CLASSES}
    functions = {name: list(inspect.signature(f).parameters) for name, f in _scene_functions().items()}
    unknown = re.search(r"(\w+)(\.__init__)?\(\) got an unexpected keyword argument '(\w+)'", text)
    missing = re.search(r"(\w+)(\.__init__)?\(\) missing \d+ required (?:positional|keyword-only) "
                        r"arguments?: (.*)$", text)
    match = unknown or missing
    if not match:
        return None
    owner, is_class = match.group(1), bool(match.group(2))
    names = (classes if is_class else functions).get(owner)
    if names is None:
        return None
    what = f"{owner}" if is_class else f"{owner}()"
    noun = "field" if is_class else "argument"
    if missing:
        needed = re.findall(r"'(\w+)'", match.group(3))
        return f"{what} needs the {noun}{'s' if len(needed) > 1 else ''} {', '.join(repr(n) for n in needed)}"
    wrong = match.group(3)
    close = difflib.get_close_matches(wrong, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else f" ({noun}s: {', '.join(names)})"
    return f"{what} has no {noun} {wrong!r}{hint}"


def fixed_mask(scene, rest_positions):
    """(N,) bool fixed-vertex mask from the scene's predicate (all False when None), the vertices
    Simulation.prescribed moves included."""
    from sim.prescribed import prescribed_mask

    predicate = scene.simulation.fixed
    moved = prescribed_mask(scene.simulation.prescribed, rest_positions)
    if predicate is None:
        return moved
    mask = np.asarray(predicate(rest_positions), dtype=bool).reshape(-1)
    _require(lambda: mask.shape == (len(rest_positions),), "Simulation.fixed",
             f"must return one bool per vertex, got shape {mask.shape}")
    _require(lambda: mask.any(), "Simulation.fixed", "selects no vertex (check the predicate against the geometry)")
    return mask | moved
