"""Scene variants, beam theory and run configurations of the benchmark (docs/performance.md).

Everything here is plain Python/numpy; bench/run.py drives Taichi.
"""
import dataclasses
import math
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
SCENES_DIR = os.path.join(ROOT, "scenes")
CANTILEVER = os.path.join(SCENES_DIR, "cantilever.py")

# The two material settings. Strains at the clamped root, static: 0.6 % (small),
# 24 % (large); the coarse levels admit about 3.6 % (linear_tol 0.05).
SETTINGS = {
    "small": dict(E=2.0e7, label="small deformation (stiff beam, E = 2e7 Pa)"),
    "large": dict(E=5.0e5, label="large deformation (soft beam, E = 5e5 Pa)"),
}
NU, DENSITY, SHEAR_VISCOSITY = 0.3, 1000.0, 20.0   # the cantilever scene's rubber, Pa s
GRAVITY = 9.81


def base_scene():
    """The cantilever with linear elements, the paper's method;
    bench/run.py and bench/elements.py set the element order of each run themselves."""
    from sim.loading import load_scene
    scene = load_scene(CANTILEVER)
    return dataclasses.replace(scene, levels=dataclasses.replace(scene.levels, element="linear"))


def beam_dimensions(scene):
    """(L, h, w): length along x, height along y (gravity), width along z, m."""
    L, h, w = scene.geometry.size
    return float(L), float(h), float(w)


def beam_theory(scene, E, nu=NU, density=DENSITY, g=GRAVITY):
    """Static tip deflection of a cantilever under its own weight, m (positive = down), and
    the first bending angular frequency, rad/s.

    Euler-Bernoulli: delta = q L^4 / (8 E I), q = rho g A, I = w h^3 / 12.
    Timoshenko adds the shear term q L^2 / (2 kappa G A), kappa = 10 (1 + nu) / (12 + 11 nu).
    omega_1 = 1.8751^2 sqrt(E I / (rho A L^4)).
    """
    L, h, w = beam_dimensions(scene)
    A, I = h * w, w * h ** 3 / 12.0
    q = density * g * A
    eb = q * L ** 4 / (8.0 * E * I)
    G = E / (2.0 * (1.0 + nu))
    kappa = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu)
    timoshenko = eb + q * L ** 2 / (2.0 * kappa * G * A)
    omega1 = 1.8751 ** 2 * math.sqrt(E * I / (density * A * L ** 4))
    root_strain = (q * L ** 2 / 2.0) * (h / 2.0) / (E * I)
    return dict(euler_bernoulli=eb, timoshenko=timoshenko, omega1=omega1, period1=2 * math.pi / omega1,
                root_strain=root_strain)


def variant(scene, E=None, count=None, mode=None, uniform_level=None, recovery_tol="keep", linear_tol=None,
            coarsen_tol=None, start_level=None, frame_time=None, frames=None, damping=None, dt_safety=None,
            cells=None, name=None):
    """The cantilever with the given changes (None / "keep": the scene's value)."""
    material = scene.material
    if E is not None:
        from sim.materials import isotropic
        material = isotropic(E=E, nu=NU, density=DENSITY, shear_viscosity=SHEAR_VISCOSITY)
    lv = {}
    for key, value in dict(count=count, mode=mode, uniform_level=uniform_level, linear_tol=linear_tol,
                           coarsen_tol=coarsen_tol, start_level=start_level).items():
        if value is not None:
            lv[key] = value
    if recovery_tol != "keep":
        lv["recovery_tol"] = recovery_tol
    levels = dataclasses.replace(scene.levels, **lv)
    sm = {}
    for key, value in dict(frame_time=frame_time, frames=frames, velocity_damping=damping,
                           dt_safety=dt_safety).items():
        if value is not None:
            sm[key] = value
    simulation = dataclasses.replace(scene.simulation, **sm)
    geometry = scene.geometry
    if cells is not None:
        # keep the cube size of the scene (one scene cube = size / cells)
        cube = [s / c for s, c in zip(scene.geometry.size, scene.geometry.cells)]
        geometry = dataclasses.replace(geometry, cells=tuple(cells), size=tuple(c * k for c, k in zip(cube, cells)))
    out = dataclasses.replace(scene, material=material, levels=levels, simulation=simulation, geometry=geometry)
    if name is not None:
        out = dataclasses.replace(out, name=name)
    return out


def finest_tets(cells, count, tets_per_cube=6):
    return int(cells[0] * cells[1] * cells[2] * tets_per_cube * 8 ** (count - 1))


# ---------------------------------------------------------------- configurations
# Times of the dynamic runs are given in periods of the first bending mode (beam theory):
# a step costs the same at any E, and the number of steps per period does not depend on E.
FULL = dict(
    name="full",
    base_levels=3,                       # the default cantilever (12288 finest tets)
    big_levels=4,                        # 98304 finest tets
    frames=80,                           # frames (samples) per dynamic run
    big_frames=40,                       # fewer, longer frames for the big hierarchy
    base_periods=dict(small=1.5, large=None),   # None: base_seconds
    base_seconds=dict(small=None, large=1.0),
    big_periods=dict(small=0.5, large=None),    # up to the first maximum of the tip (stiff beam)
    big_seconds=dict(small=None, large=0.5),
    sweep_linear_tol=[0.02, 0.05, 0.1, 0.2],     # paper's condition alone
    sweep_recovery_tol=[0.5, 0.25, 0.1, 0.05],   # with the recovery indicator (linear_tol 0.05)
    big_recovery_tol=[0.25],
    big_settings=("small", "large"),
    static_levels=3,                     # uniform levels 0 .. static_levels-1 against beam theory
    static_settle=12.0,                  # longest settling time, in 1/omega_1
    static_tol=1e-3,
    overhead_steps={3: 2000, 4: 300},
    scale_sizes=[((8, 2, 2), 3), ((12, 3, 3), 3), ((8, 2, 2), 4), ((12, 3, 3), 4), ((16, 4, 4), 4)],
    scale_seconds=6.0,                   # timed wall seconds per size, in scale_blocks interleaved blocks
    scale_blocks=12,
    scale_max_steps=400,
    kernel_repeat=40,
    precompute_scenes="all",
)

QUICK = dict(
    name="quick",
    base_levels=2,
    big_levels=3,
    frames=12,
    big_frames=8,
    base_periods=dict(small=0.3, large=None),
    base_seconds=dict(small=None, large=0.15),
    big_periods=dict(small=0.15, large=None),
    big_seconds=dict(small=None, large=0.08),
    sweep_linear_tol=[0.05],
    sweep_recovery_tol=[0.25],
    big_recovery_tol=[0.25],
    big_settings=("small",),
    static_levels=2,
    static_settle=4.0,
    static_tol=1e-2,
    overhead_steps={2: 200},
    scale_sizes=[((8, 2, 2), 2), ((8, 2, 2), 3)],
    scale_seconds=0.5,
    scale_blocks=4,
    scale_max_steps=100,
    kernel_repeat=5,
    precompute_scenes=["cantilever.py"],
)
