"""Rigid colliders, held displacement components and point loads, as a scene states them (SI units).

A collider is a rigid shape moved by a ``motion``: a fixed (3,) position in m, or a
function of the simulated time t (s) returning one. Bodies touch colliders without
interpenetration and with Coulomb friction ``mu`` (sim.contact does the work); the force the
body exerts on each collider goes to stats.csv as <name>_force_x, _y, _z.
"""
import re
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sim.errors import SceneError


def _scene_error(message):
    return SceneError(message)


def _check(condition, field_name, message):
    """SceneError(field_name: message) unless condition() holds (a wrong type counts as not)."""
    try:
        holds = bool(condition())
    except (TypeError, ValueError, OverflowError):
        holds = False
    if not holds:
        raise _scene_error(f"{field_name}: {message}")


def _vector3(value):
    return np.asarray(value, dtype=np.float64).reshape(3)


def _finite3(value):
    return np.shape(value) == (3,) and bool(np.all(np.isfinite(np.asarray(value, dtype=np.float64))))


@dataclass(frozen=True)
class _Collider:
    """What every collider has: name (stats.csv prefix), motion (a position (3,) m, or t -> (3,)),
    velocity (None: the motion's displacement over each step divided by dt; or t -> (3,) m/s),
    mu (Coulomb friction coefficient, >= 0)."""
    name: str = "collider"
    motion: object = (0.0, 0.0, 0.0)
    velocity: Callable | None = None
    mu: float = 0.0

    def _check_common(self):
        kind = type(self).__name__
        _check(lambda: bool(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", self.name)), f"{kind}.name",
               f"letters, digits and '_' (a stats.csv column prefix) expected, got {self.name!r}")
        label = f"{kind} {self.name!r}"
        _check(lambda: callable(self.motion) or _finite3(self.motion), f"{label}.motion",
               f"a position (3,) in m or a function of time t (s) returning one expected, got {self.motion!r}")
        _check(lambda: self.velocity is None or callable(self.velocity), f"{label}.velocity",
               "None or a function of time t (s) returning (3,) m/s expected")
        _check(lambda: np.isfinite(self.mu) and self.mu >= 0, f"{label}.mu",
               f"a non-negative friction coefficient expected, got {self.mu}")
        self.position(0.0)   # a motion that fails or is not finite at t = 0 is refused now

    @property
    def moving(self):
        return callable(self.motion)

    def position(self, t):
        """The collider's position (3,) m at time t (s); SceneError when the motion gives no finite one."""
        return _evaluate(self, self.motion, t, "motion", "position (3,) m")

    def velocity_at(self, t, dt):
        """The collider's velocity (3,) m/s over the step that ends at t (s)."""
        if self.velocity is not None:
            return _evaluate(self, self.velocity, t, "velocity", "velocity (3,) m/s")
        if not self.moving:
            return np.zeros(3)
        return (self.position(t) - self.position(t - dt)) / dt



def _evaluate(owner, value, t, field_name, what):
    """``value`` (a 3-vector, or a function of time) at time t, for ``owner``'s field (evaluate)."""
    return evaluate(f"{type(owner).__name__} {owner.name!r}.{field_name}", value, t, what)


def evaluate(label, value, t, what, size=3):
    """``value`` (a constant, or a function of time) at time t as a finite (size,) array; a
    SceneError naming ``label`` (the scene field) when the function fails or gives no finite one."""
    try:
        result = value(t) if callable(value) else value
        vector = np.asarray(result, dtype=np.float64).reshape(size)
    except Exception as error:   # the scene's function raised, or returned no such value
        raise _scene_error(f"{label}: at t = {t:.4g} s did not give a {what}: "
                           f"{type(error).__name__}: {error}") from None
    if not np.all(np.isfinite(vector)):
        raise _scene_error(f"{label}: at t = {t:.4g} s gave {vector.tolist()}, not finite")
    return vector


def check_start_clear(colliders, points, field_names, length, what="free vertices"):
    """SceneError unless every point (N, 3) m, the body's free vertices at rest (``what``: the
    message's name for them), lies outside every collider at t = 0: a body that starts inside
    one is pushed out by its contact in one step, and so violently that the run diverges (the
    run fuzzer found it). field_names: the scene field to name per collider; length: the body's
    size (m), for a round-off tolerance."""
    for collider, field_name in zip(colliders, field_names):
        depth = collider.depth(points, 0.0)
        inside = depth > 1e-6 * length
        if inside.any():
            raise _scene_error(f"{field_name}: at t = 0 s {inside.sum()} of the body's {what} lie inside "
                               f"{type(collider).__name__} {collider.name!r}, up to {depth.max():.3g} m deep; "
                               f"start it clear of the body")


@dataclass(frozen=True)
class SphereCollider(_Collider):
    """A rigid sphere of ``radius`` (m) centred at ``motion``."""
    name: str = "sphere"
    radius: float = 0.1

    def __post_init__(self):
        _check(lambda: np.isfinite(self.radius) and self.radius > 0, f"SphereCollider {self.name!r}.radius",
               f"a positive radius (m) expected, got {self.radius}")
        self._check_common()

    def depth(self, points, t):
        """(N,) how deep each point (N, 3) m lies inside at time t, m (negative: outside)."""
        return self.radius - np.linalg.norm(points - self.position(t), axis=1)


@dataclass(frozen=True)
class BoxCollider(_Collider):
    """A rigid axis-aligned box of ``half_size`` (3,) m centred at ``motion``."""
    name: str = "box"
    half_size: tuple = (0.1, 0.1, 0.1)

    def __post_init__(self):
        _check(lambda: _finite3(self.half_size) and min(self.half_size) > 0, f"BoxCollider {self.name!r}.half_size",
               f"three positive half edge lengths (m) expected, got {self.half_size}")
        self._check_common()

    def depth(self, points, t):
        """(N,) distance of each point (N, 3) m inside to the nearest face at time t, m (negative: outside)."""
        return (np.asarray(self.half_size, dtype=np.float64) - np.abs(points - self.position(t))).min(axis=1)


@dataclass(frozen=True)
class PlaneCollider(_Collider):
    """A rigid half-space: bodies stay on the side ``normal`` points to, of the plane through
    ``motion``. Its friction acts against motion along the plane only: a moving plane pushes."""
    name: str = "plane"
    normal: tuple = (0.0, 1.0, 0.0)

    def __post_init__(self):
        _check(lambda: _finite3(self.normal) and np.linalg.norm(self.normal) > 0, f"PlaneCollider {self.name!r}.normal",
               f"a non-zero direction (3,) expected, got {self.normal}")
        self._check_common()

    def depth(self, points, t):
        """(N,) how far each point (N, 3) m lies behind the plane at time t, m (negative: in front)."""
        return (self.position(t) - points) @ self.unit_normal

    @property
    def unit_normal(self):
        n = _vector3(self.normal)
        return n / np.linalg.norm(n)


COLLIDER_CLASSES = (SphereCollider, BoxCollider, PlaneCollider)
GROUND_NAME = "ground"   # Simulation.ground_height's PlaneCollider


AXES = "xyz"


def held_components(fixed_components, rest_positions):
    """(N, 3) bool: which displacement components stay at zero, from Simulation.fixed_components,
    a sequence of (predicate(rest positions (N, 3)) -> (N,) bool, components such as "x" or "xz")."""
    held = np.zeros((len(rest_positions), 3), dtype=bool)
    for k, pair in enumerate(fixed_components):
        label = f"Simulation.fixed_components[{k}]"
        _check(lambda: len(pair) == 2 and callable(pair[0]), label,
               "a (predicate of rest positions, components such as 'xz') pair expected")
        select, components = pair
        _check(lambda: isinstance(components, str) and components and set(components) <= set(AXES), label,
               f"components: a string of x, y, z expected, got {components!r}")
        mask = np.asarray(select(rest_positions), dtype=bool).reshape(-1)
        _check(lambda: mask.shape == (len(rest_positions),), label,
               f"the predicate must return one bool per vertex, got shape {mask.shape}")
        _check(lambda: mask.any(), label, "selects no vertex (check the predicate against the geometry)")
        for axis in components:
            held[mask, AXES.index(axis)] = True
    return held


@dataclass(frozen=True)
class PointLoad:
    """A force on the body: ``force`` (3,) N, or a function of time t (s) returning one, shared
    equally by the level-0 vertices ``where(rest positions (N, 3)) -> (N,) bool`` selects (corners
    of the coarsest tets: in use at every level). A function is evaluated once per frame (and per
    static solve) and held over the frame's steps."""
    name: str = "load"
    where: Callable = None
    force: object = (0.0, 0.0, 0.0)

    def __post_init__(self):
        label = f"PointLoad {self.name!r}"
        _check(lambda: callable(self.where), f"{label}.where", "a function of rest positions returning (N,) bool expected")
        _check(lambda: callable(self.force) or _finite3(self.force), f"{label}.force",
               f"a force (3,) in N or a function of time t (s) returning one expected, got {self.force!r}")
        self.at(0.0)

    def at(self, t):
        """The total force (3,) N at time t (s)."""
        return _evaluate(self, self.force, t, "force", "force (3,) N")

    def vertices(self, level0_rest):
        """Indices of the level-0 vertices it acts on; SceneError if none."""
        mask = np.asarray(self.where(level0_rest), dtype=bool).reshape(-1)
        _check(lambda: mask.shape == (len(level0_rest),), f"PointLoad {self.name!r}.where",
               f"must return one bool per vertex, got shape {mask.shape}")
        _check(lambda: mask.any(), f"PointLoad {self.name!r}.where", "selects no level-0 vertex")
        return np.flatnonzero(mask)


@dataclass(frozen=True)
class SurfacePressure:
    """A pressure on part of the body's surface: ``pressure`` in Pa (positive pushes in), or a
    function of time t (s) returning one, on the boundary faces whose rest centroids
    ``where(centroids (F, 3)) -> (F,) bool`` selects, at every level (sim.pressure). It follows
    the surface: each step it acts along the faces' current normals on their current areas.
    A function is evaluated once per frame (and per static solve) and held over the frame's steps."""
    name: str = "pressure"
    where: Callable = None
    pressure: object = 0.0

    def __post_init__(self):
        label = f"SurfacePressure {self.name!r}"
        _check(lambda: callable(self.where), f"{label}.where",
               "a function of rest face centroids (F, 3) returning (F,) bool expected")
        _check(lambda: callable(self.pressure) or np.isfinite(float(self.pressure)), f"{label}.pressure",
               f"a pressure in Pa or a function of time t (s) returning one expected, got {self.pressure!r}")
        self.at(0.0)

    def at(self, t):
        """The pressure (Pa) at time t (s)."""
        return float(evaluate(f"SurfacePressure {self.name!r}.pressure", self.pressure, t, "pressure in Pa", size=1)[0])

    def selects(self, centroids, level0):
        """(F,) bool: the faces it acts on, from their rest centroids; SceneError if it selects
        no face of level 0 (``level0``: (F,) bool, which faces are level 0's)."""
        mask = np.asarray(self.where(centroids), dtype=bool).reshape(-1)
        label = f"SurfacePressure {self.name!r}.where"
        _check(lambda: mask.shape == (len(centroids),), label,
               f"must return one bool per face centroid, got shape {mask.shape}")
        _check(lambda: (mask & level0).any(), label, "selects no boundary face of level 0")
        return mask


LOAD_CLASSES = (PointLoad, SurfacePressure)
