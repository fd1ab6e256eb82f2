"""The benchmark (`make bench`; docs/performance.md): what each tip accuracy costs, adaptive
against uniform runs of both element orders, every tip measured against a converged reference.

    python bench/run.py           full run (about 12 min on 2 idle cores, kernels cached), writes bench/results.{json,md,png}
    python bench/run.py --quick   tiny sizes and windows (tests/test_bench.py checks its JSON), to a temporary folder
    python bench/run.py --report  tables and plot again from bench/results.json
    python bench/run.py --out DIR write the outputs there

Settings: "small", the stiff cantilever (E = 2e7 Pa, root strain 0.6 %) with the
scene's 2 cubes across the height at level 0; "small_coarse_base", the same beam with one cube
across, where uniform quadratic level 0 is too coarse and adaptivity has to work; "large", the
soft beam (E = 5e5 Pa, root strain 24 %) on the scene's mesh; "large_coarse_base", the soft
beam with one cube across; "small_coarse_base_4" and "large_coarse_base_4", the coarse bases
with four levels (their uniform rows borrowed: DEEPER). Each setting also runs the adaptive
quadratic defaults with global stepping ("global-step adaptive"), plotted beside the
multi-rate runs and left out of the equal-accuracy rows.

Every run starts at rest, is damped near critically for the first bending mode (velocity
damping 2 omega_1, beam theory) and settles under gravity over two bending periods. Its tip:
the tip probe's mean vertical displacement over the last fifth of the window. References:
- small settings: the converged static tip, Richardson over uniform quadratic static solutions
  (reference/fem.py, scikit-fem) at the observed rate, with the spread of the pairwise
  extrapolations at rate 2 (the clamped edges cap the rate near 2);
- large (where the linear static answer does not hold): Richardson over its own settled
  uniform quadratic runs, levels 0-2; large_coarse_base shares it (the same beam).
The first bending frequency is fitted to undamped tip oscillations of the uniform quadratic
runs and compared with the converged modal value (scikit-fem's generalized eigenproblem).
Per element: an adaptive step's cost per element evaluation against a uniform step's of about
as many tets (per_element).

Cost: wall time per simulated second over the window, switching passes included, reading the
samples not. Runs go one after another in this one process, so that every figure of a table
comes from the same machine and minute. The runs of one setting, element order and mode share
one Run, each with its own level options and a reset (bench/common.py Runs); any other run gets
a Run of its own on the same Taichi program, whose kernels serve every body."""
import argparse
import dataclasses
import functools
import json
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
from cases import SETTINGS, base_scene, beam_theory, variant  # noqa: E402  (puts ROOT on sys.path)
import common  # noqa: E402
import elements  # noqa: E402  (static_tips)

# setting -> (material setting of bench/cases.py, level-0 cubes along x, y, z of the same beam)
SETTINGS_BENCH = {"small": ("small", (8, 2, 2)), "small_coarse_base": ("small", (4, 1, 1)),
                  "large": ("large", (8, 2, 2)), "large_coarse_base": ("large", (4, 1, 1)),
                  "small_coarse_base_4": ("small", (4, 1, 1)), "large_coarse_base_4": ("large", (4, 1, 1))}
# The four-level settings: level L of one cube across is level L - 1 of the scene's mesh (two
# across; the Kuhn split refines into itself) with the same elements, and levels 0-2 are the
# three-level coarse base's: their uniform rows are those runs', named after where they come
# from, and only the adaptive runs are new. setting -> (its level count, the settings whose
# uniform runs it borrows: the same levels, one level finer).
DEEPER = {"small_coarse_base_4": (4, "small_coarse_base", "small"), "large_coarse_base_4": (4, "large_coarse_base", "large")}
TARGETS = (0.10, 0.05, 0.02, 0.01)     # tip-error targets of the equal-accuracy rows
# Two runs stepping the same work on this shared machine differ by up to 1.5x in cost
# (measured 2026-12-21: the same 192 level-0 tets at 2.16 and 1.42 s per simulated s), while a
# short window's timings in a row, whose median is its cost, agree within 10-25 %: a ratio this
# close to a goal decides nothing.
NOISE = 0.5
FAMILIES = ("uniform linear", "uniform quadratic", "adaptive")
FULL = dict(name="full", count=3, window_periods=2.0, samples=200, timings=3, timing_wall_s=3.0,
            # large before its coarse bases, the three-level settings before the four-level ones
            settings=("small_coarse_base", "small", "large", "large_coarse_base", "small_coarse_base_4",
                      "large_coarse_base_4"),
            # (recovery_tol, max level) of the sweep. Left out, as the costliest and never the cheapest
            # adaptive run at any target of any setting (2026-12-21): rt 0.05 at max L2 (57 s per
            # simulated s on the stiff beam), and at max L1 (about 60 s of the budget)
            sweep=((0.2, 1), (0.1, 1), (0.2, 2), (0.1, 2)),
            # uniform quadratic static solutions behind the converged tip (level 3 of the scene's
            # mesh has 140k nodes: minutes in the sparse solver)
            static_levels=dict(small_coarse_base=4, small=3, small_coarse_base_4=4),
            # uniform (element order, level) too costly to run whole: a short window is timed and
            # scaled, the tip error is the static solution's (the stiff beam's quadratic L2: 130 s whole)
            scaled=dict(small=(("linear", 3), ("quadratic", 2))), scaled_steps=300,
            frequency=dict(setting="small", levels=(0, 1), periods=3.0, modal_levels=(0, 1, 2)),
            overhead_blocks=9, overhead_steps=2000,
            real_time_frames=30, real_time_wall_s=4.0, real_time_scenes="all",
            worst_case=dict(setting="large", recovery_tol=0.01, coarsen_tol=0.1, hysteresis=1.0, periods=0.5),
            per_element=dict(setting="large", periods=0.5, steps=300, repeats=3))
QUICK = dict(name="quick", count=2, window_periods=0.2, samples=10, timings=2, timing_wall_s=1.0,
             settings=("small_coarse_base",), sweep=((0.1, 1),),
             static_levels=dict(small_coarse_base=2), scaled=dict(small_coarse_base=(("quadratic", 1),)),
             scaled_steps=20,
             frequency=dict(setting="small_coarse_base", levels=(0,), periods=1.0, modal_levels=(0, 1)),
             overhead_blocks=2, overhead_steps=100,
             real_time_frames=2, real_time_wall_s=5.0, real_time_scenes=("cantilever.py",),
             worst_case=dict(setting="small_coarse_base", recovery_tol=0.01, coarsen_tol=0.1, hysteresis=1.0,
                             periods=0.1),
             per_element=dict(setting="small_coarse_base", periods=0.1, steps=20, repeats=1))
log = common.log


def scene_for(setting, order, mode, count, level=None, recovery_tol="keep", max_level=None, damped=True, **levels):
    """The bench cantilever of ``setting`` with the given element order and level options
    (velocity damping 2 omega_1 unless ``damped`` is False); also returns the beam theory."""
    material, cells = SETTINGS_BENCH[setting]
    theory = beam_theory(base_scene(), SETTINGS[material]["E"])
    scene = variant(base_scene(), E=SETTINGS[material]["E"], count=count, mode=mode, uniform_level=level,
                    recovery_tol=recovery_tol, damping=2.0 * theory["omega1"] if damped else 0.0)
    options = dataclasses.replace(scene.levels, element=order, max_level=max_level, **levels)
    geometry = dataclasses.replace(scene.geometry, cells=cells)   # the same beam, other cubes
    return dataclasses.replace(scene, levels=options, geometry=geometry), theory


def family(name):
    """The run's family: "uniform linear", "uniform quadratic", "adaptive" (multi-rate, the
    default), or "global-step adaptive" (every level at the finest active level's step)."""
    return "adaptive" if name.startswith("adaptive") else " ".join(name.split()[:2])


def level_count(setting, cfg):
    return DEEPER[setting][0] if setting in DEEPER else cfg["count"]


def runs_of(setting, cfg):
    """name -> scene: uniform linear and quadratic at every level (but those cfg["scaled"] times
    and scales, scaled_run); adaptive linear and quadratic
    with the level selection condition alone (no indicator) and with the recovery indicator at
    the scene's own defaults (labelled from the scene's values); adaptive quadratic over a sweep
    of recovery_tol and the finest level (the sweep's copy of the defaults left out); the
    adaptive quadratic defaults again with global stepping. No uniform runs for a four-level
    setting (DEEPER: it borrows them)."""
    count = level_count(setting, cfg)
    out = {}
    scaled = cfg["scaled"].get(setting, ())
    for order in ("linear", "quadratic"):
        for level in range(count if setting not in DEEPER else 0):
            if (order, level) not in scaled:
                out[f"uniform {order} L{level}"] = scene_for(setting, order, "uniform", count, level)[0]
    defaults = base_scene().levels
    default_max = count - 1 if defaults.max_level is None else defaults.max_level
    for order in ("linear", "quadratic"):
        out[f"adaptive {order}, condition alone (linear_tol={defaults.linear_tol:g})"] = scene_for(
            setting, order, "adaptive", count, recovery_tol=None)[0]
        out[f"adaptive {order} defaults (rt={defaults.recovery_tol:g}, max L{default_max})"] = scene_for(
            setting, order, "adaptive", count)[0]
    for rt, max_level in cfg["sweep"]:
        if (rt, max_level) != (defaults.recovery_tol, default_max):
            out[f"adaptive quadratic rt={rt:g} max L{max_level}"] = scene_for(
                setting, "quadratic", "adaptive", count, recovery_tol=rt, max_level=max_level)[0]
    out[f"global-step adaptive quadratic defaults (rt={defaults.recovery_tol:g}, max L{default_max})"] = scene_for(
        setting, "quadratic", "adaptive", count, time_stepping="global")[0]
    return out


def borrowed_uniform_rows(setting, settings):
    """A four-level setting's uniform rows: levels 0-2 from its three-level coarse base, level 3
    from the scene's mesh one level finer (DEEPER)."""
    count, same_levels, one_finer = DEEPER[setting]
    rows = {f"{name} (of {same_levels})": dict(row) for name, row in settings[same_levels]["runs"].items()
            if name.startswith("uniform")}
    for name, row in settings[one_finer]["runs"].items():
        if name.startswith("uniform") and f"L{count - 2}" in name.split():
            level_name = name.replace(f"L{count - 2}", f"L{count - 1}")   # its levels one up
            rows[f"{level_name} (= {one_finer}'s L{count - 2})"] = dict(
                row, mean_active_per_level=[0.0] + list(row["mean_active_per_level"]))
    for row in rows.values():
        row["mean_active_per_level"] = (list(row["mean_active_per_level"]) + [0.0] * count)[:count]
    return rows


def simulate(scene, window, samples, count, timing_wall_s=0.0, timings=1, runs=None, body=None):
    """Steps one run over ``window`` simulated seconds on a new Run, or on the Run that ``runs``
    (common.Runs) holds for ``body``; returns its measurements. The wall clock
    runs only while the body steps, not while samples are read.
    A run whose window took under ``timing_wall_s`` is stepped again from its start (reset,
    the same chunks, nothing read) until it has ``timings`` timings or they add up to that
    much: its cost is their median, so that a short run's figure does not hang on one spike of
    this shared machine's load (the long ones average over theirs)."""
    run = (runs or common.Runs()).get(scene, body)
    sim = run.sim
    rebuilds_at_start = sim.rebuild_count   # those of the set-up and warm-up
    tips, counts, times, tip_series = [], [], [], []

    def read_sample():
        counts.append(sim.active.level_active_count.to_numpy()[:count].copy())
        tip = -run.probe_displacements()["tip"][1]
        times.append(run.time)
        tip_series.append(tip)
        if run.time >= 0.8 * window - 1e-12:
            tips.append(tip)
    wall = step_window(run, window, samples, read_sample)
    counts = np.array(counts, dtype=float)
    simulated, steps, rebuilds = run.time, run.step_count, int(sim.rebuild_count - rebuilds_at_start)
    switch_share = share(common.switching_seconds(sim), wall)
    walls = [wall]
    while len(walls) < timings and sum(walls) < timing_wall_s:
        run.reset()
        walls.append(step_window(run, window, samples))
    return dict(tip_m=float(np.mean(tips)), wall_s=wall, simulated_s=simulated, steps=steps,
                wall_per_simulated_s=float(np.median(walls)) / simulated, timings_wall_s=walls,
                switch_share=switch_share, rebuilds=rebuilds, mean_active_per_level=counts.mean(axis=0).tolist(),
                mean_active=float(counts.sum(axis=1).mean()), final_active_per_level=counts[-1].tolist(),
                series=dict(t=times, tip_m=tip_series))


def step_window(run, window, samples, read_sample=None):
    """Steps ``run`` to ``window`` s in ``samples`` equal chunks, calling read_sample after each
    (off the clock); returns the wall seconds of the steps."""
    wall = 0.0
    for k in range(1, samples + 1):
        common.sync()
        began = time.perf_counter()
        run.advance_to(window * k / samples)
        common.sync()
        wall += time.perf_counter() - began
        if read_sample is not None:
            read_sample()
    return wall


def share(seconds, wall):
    return None if seconds is None else seconds / wall


@functools.lru_cache(maxsize=None)
def static_tips(order, count, cells):
    """elements.static_tips, each solved once: a reference and a scaled run share the finest."""
    return tuple(elements.static_tips(order, count, cells))


def scaled_run(setting, order, level, cfg):
    """A uniform level too costly to run whole: ``scaled_steps`` steps timed and scaled to wall
    time per simulated second; its tip error is the static solution's (stated)."""
    count = level + 1
    scene = scene_for(setting, order, "uniform", count, level)[0]
    common.start_taichi()
    run = common.make_run(scene)
    dt = run.current_dt()
    steps = cfg["scaled_steps"]
    run.advance_to(10 * dt)
    common.sync()
    began = time.perf_counter()
    run.advance_to(run.time + steps * dt)
    common.sync()
    per_step = (time.perf_counter() - began) / steps
    static = static_tips(order, count, SETTINGS_BENCH[setting][1])[level]
    active = int(run.sim.active.level_active_count.to_numpy()[level])
    return dict(tip_m=static["tip_m"], wall_per_simulated_s=per_step / dt, step_ms=1e3 * per_step, dt=dt,
                timed_steps=steps, mean_active=float(active), switch_share=0.0, scaled=True,
                mean_active_per_level=[0.0] * level + [float(active)],
                note=f"{steps} steps timed and scaled to a simulated second; tip error of the static solution")


def monotone(q):
    return len(q) >= 3 and (q[1] - q[0]) * (q[2] - q[1]) > 0 and (q[-1] - q[-2]) * (q[-2] - q[-3]) > 0


def measure(setting, cfg, done):
    """One setting's runs and reference. The small settings' reference is the converged static
    tip; "large"'s is Richardson over its own settled uniform quadratic runs, and a coarse base
    of the large beam takes that of "large" (the same beam on the scene's finer mesh). ``done``:
    the settings measured so far (a four-level setting borrows their uniform rows)."""
    material, cells = SETTINGS_BENCH[setting]
    count = level_count(setting, cfg)
    same_beam = done.get("large") if material == "large" and setting != "large" else None
    theory = scene_for(setting, "quadratic", "uniform", count, 0)[1]
    window = cfg["window_periods"] * theory["period1"]
    rows = {}
    runs = common.Runs()   # one Run for each element order and mode (and its kernels' loading)
    for name, scene in runs_of(setting, cfg).items():
        t0 = time.perf_counter()
        rows[name] = simulate(scene, window, cfg["samples"], count, cfg["timing_wall_s"], cfg["timings"],
                              runs=runs, body=(scene.levels.element, scene.levels.mode))
        r = rows[name]
        log(f"{setting} {name}: tip {1e3 * r['tip_m']:.4f} mm, {r['wall_per_simulated_s']:.3f} s per "
            f"simulated s, mean active {r['mean_active']:.0f}, switching {share_text(r['switch_share'])} "
            f"({time.perf_counter() - t0:.1f} s)")
    for order, level in cfg["scaled"].get(setting, ()):
        rows[f"uniform {order} L{level} (scaled)"] = scaled_run(setting, order, level, cfg)
    if setting in DEEPER:
        rows.update(borrowed_uniform_rows(setting, done))
    out = dict(cells=cells, material=material, E=SETTINGS[material]["E"], window_s=window,
               period1_beam_theory_s=theory["period1"], level_count=count, runs=rows)
    if material == "small":
        static = [r["tip_m"] for r in static_tips("quadratic", cfg["static_levels"][setting], cells)]
        # not converging monotonically, or too few levels for a rate: the clamped edges' cap, 2
        reference, rate = common.richardson(static, None if monotone(static) else 2.0)
        out["rate_observed"] = monotone(static)
        pairs = [common.richardson(static[:L + 1], 2.0)[0] for L in range(1, len(static))]
        out.update(reference_kind="converged static tip: Richardson over uniform quadratic static solutions "
                                  f"L0-L{len(static) - 1}", static_quadratic_tips_m=static,
                   reference_spread=max(abs(p / reference - 1.0) for p in pairs))
    elif same_beam is not None:
        reference, rate = same_beam["reference_tip_m"], same_beam["richardson_rate"]
        out.update(reference_kind=f"the same beam's reference on {same_beam['cells'][1]} cubes across ("
                                  + same_beam["reference_kind"] + ")", rate_observed=same_beam["rate_observed"],
                   reference_spread=same_beam["reference_spread"])
    else:
        dynamic = [rows[f"uniform quadratic L{L}"]["tip_m"] for L in range(count)]
        # not converging monotonically, or too few levels for a rate: the clamped edges' cap, 2
        reference, rate = common.richardson(dynamic, None if monotone(dynamic) else 2.0)
        out["rate_observed"] = monotone(dynamic)
        pairs = [common.richardson(dynamic[:L + 1], 2.0)[0] for L in range(1, len(dynamic))]
        out.update(reference_kind=f"Richardson over this setting's settled uniform quadratic runs L0-L{count - 1}",
                   dynamic_quadratic_tips_m=dynamic,
                   reference_spread=max(abs(p / reference - 1.0) for p in pairs))
    out.update(reference_tip_m=reference, richardson_rate=rate)
    for name, r in rows.items():
        r["tip_error"] = r["tip_m"] / reference - 1.0
        log(f"{setting} {name}: tip error {100 * r['tip_error']:+.2f} %")
    return out


# ---------------------------------------------------------------- the first bending frequency
def fit_frequency(t, y, guess):
    """Least-squares fit of y(t) = a + exp(-s t) (b cos w t + c sin w t); returns w (rad/s)."""
    from scipy.optimize import least_squares
    t, y = np.asarray(t, float), np.asarray(y, float)

    def residual(p):
        a, s, b, c, w = p
        return a + np.exp(-s * t) * (b * np.cos(w * t) + c * np.sin(w * t)) - y
    scale = float(np.ptp(y)) or 1.0
    best = None
    for w0 in (0.9 * guess, guess, 1.1 * guess):   # a few starts: the fit is not convex in w
        fit = least_squares(residual, [float(np.mean(y)), 0.0, -scale / 2, 0.0, w0])
        if best is None or fit.cost < best.cost:
            best = fit
    return float(best.x[4]), float(np.sqrt(np.mean(best.fun ** 2)) / scale)


def modal_omega(setting, levels, count_for_tree):
    """The first vertical bending angular frequency of each uniform quadratic level (scikit-fem's
    generalized eigenproblem K phi = omega^2 M phi, consistent mass)."""
    from hierarchy.tree import build_hierarchy
    from sim.body import level0_mesh
    from sim.scene import fixed_mask
    from reference.fem import first_frequencies
    scene = scene_for(setting, "quadratic", "uniform", count_for_tree, 0)[0]
    vertices, tets, _, _ = level0_mesh(scene.geometry)
    tree = build_hierarchy(vertices, tets, count_for_tree, quadratic=True)
    X = tree.vertex_rest
    fixed = fixed_mask(scene, X)
    out = []
    for level in levels:
        in_level = tree.tet_level == level
        nodes = tree.tet_nodes[in_level]
        omega, modes = first_frequencies(X, tree.tet_vertices[in_level], scene.material.C,
                                         scene.material.density, fixed, order=2, edge_nodes=nodes[:, 4:], count=2)
        # A square section bends vertically and sideways at nearly one frequency, and the mesh
        # mixes the two into diagonal modes. Gravity excites the vertical one: the combination
        # c of the pair with the most vertical motion (largest c^T Y c, Y the modes' vertical
        # inner products), whose frequency is the Rayleigh quotient sum c_i^2 omega_i^2 (the
        # modes are mass-orthonormal).
        vertical_motion = np.einsum("in,jn->ij", modes[:, :, 1], modes[:, :, 1])
        c = np.linalg.eigh(vertical_motion)[1][:, -1]
        vertical = float(np.sqrt(np.sum(c ** 2 * omega ** 2)))
        out.append(vertical)
        log(f"modal quadratic L{level}: bending pair {omega[0]:.4f}, {omega[1]:.4f} rad/s, vertical {vertical:.4f}")
    return out


def frequency(cfg):
    """Undamped runs of uniform quadratic levels: the first bending frequency fitted to the tip's
    oscillation, against the converged modal value (Richardson over the modal levels)."""
    f = cfg["frequency"]
    setting = f["setting"]
    count = max(max(f["levels"]), max(f["modal_levels"])) + 1
    first = modal_omega(setting, f["modal_levels"], count)
    converged, rate = common.richardson(first if len(first) >= 3 else [first[0]] + first,
                                          None if len(first) >= 3 else 2.0)
    rows = {}
    for level in f["levels"]:
        scene, theory = scene_for(setting, "quadratic", "uniform", count, level, damped=False)
        window = f["periods"] * theory["period1"]
        r = simulate(scene, window, max(40, int(60 * f["periods"])), count)
        omega, misfit = fit_frequency(r["series"]["t"], r["series"]["tip_m"], theory["omega1"])
        rows[f"uniform quadratic L{level}"] = dict(omega_fit=omega, fit_rms_rel=misfit,
                                                   modal_omega=first[f["modal_levels"].index(level)]
                                                   if level in f["modal_levels"] else None,
                                                   error=omega / converged - 1.0)
        log(f"frequency L{level}: fitted {omega:.3f} rad/s, {100 * (omega / converged - 1):+.2f} % of the converged "
            f"modal {converged:.3f} (fit misfit {100 * misfit:.2f} %)")
    return dict(setting=setting, beam_theory_omega=beam_theory(base_scene(), SETTINGS[SETTINGS_BENCH[setting][0]]["E"])
                ["omega1"], modal_omega_per_level=first, converged_omega=converged, richardson_rate=rate, runs=rows)


# ---------------------------------------------------------------- fixed costs, real time, worst case
def step_overhead(cfg):
    """The fixed cost of a step: the median wall time per step of the smallest body (one cube,
    6 quadratic tets, no switching) on the serial path (several steps a launch) and on the
    parallel one (a launch a step)."""
    scene = dataclasses.replace(base_scene(), levels=dataclasses.replace(
        base_scene().levels, element="quadratic", count=1, mode="uniform", uniform_level=0))
    scene = dataclasses.replace(scene, probes={}, geometry=dataclasses.replace(
        scene.geometry, cells=(1, 1, 1), size=(0.125, 0.125, 0.125)))
    common.start_taichi()
    run = common.make_run(scene)
    default_path = "serial" if run.sim.serial_max_active > 0 else "parallel"
    out = {}
    for path, serial_max in (("serial", 10 ** 9), ("parallel", 0)):
        run.sim.serial_max_active = serial_max
        dt = run.current_dt()
        run.advance_to(run.time + 10 * dt)   # compiles this path's kernel
        per_step = []
        for _ in range(cfg["overhead_blocks"]):
            steps = cfg["overhead_steps"]
            common.sync()
            began = time.perf_counter()
            run.advance_to(run.time + steps * dt)
            common.sync()
            per_step.append((time.perf_counter() - began) / steps)
        out[f"step_overhead_ms_{path}"] = 1e3 * float(np.median(per_step))
    out["step_overhead_ms"] = out[f"step_overhead_ms_{default_path}"]   # what a run here takes
    log(f"step overhead {out['step_overhead_ms_serial']:.4f} ms serial, {out['step_overhead_ms_parallel']:.4f} ms "
        f"parallel")
    return out


def real_time(cfg):
    """Simulated seconds per wall second of each shipped scene's default run, headless: with the
    null renderer, and writing a PNG per frame with the renderer `--headless` picks. The first
    ``real_time_frames`` frames, or fewer when they take over ``real_time_wall_s`` with the null
    renderer (the same frames again with images); set-up and the first rendered frame
    (compilation) are not timed."""
    from sim.loading import load_scene, scene_files
    from sim.output import surface_frame
    from sim.render import FrameWriter, make_viewer
    paths = [p for p in scene_files() if cfg["real_time_scenes"] == "all"
             or os.path.basename(p) in cfg["real_time_scenes"]]
    null, images, frames_timed, renderer, finest_share = {}, {}, {}, None, {}
    for path in paths:
        name = os.path.basename(path)
        scene = load_scene(path)
        common.start_taichi()
        run = common.make_run(scene)
        frame_limit = min(cfg["real_time_frames"], scene.simulation.frames)
        null[name] = frames_timed[name] = None
        for with_images in (False, True):   # the same first frames twice, from the start
            run.reset()
            viewer, writer = None, None
            if with_images:
                viewer = make_viewer(renderer or "auto", scene.render, ground_height=scene.simulation.ground_height)
                renderer = viewer.name
                writer = FrameWriter(tempfile.mkdtemp(prefix="bench-frames-"), video=False,
                                     fps=round(1 / scene.simulation.frame_time))
                writer.write(viewer.render(surface_frame(run, scene.render.color_by)))   # compiles
            wall, frames, shares = 0.0, 0, []
            finest_tets = run.tree.level_tet_count[run.finest_allowed]
            while frames < (frames_timed[name] or frame_limit) and (with_images or wall < cfg["real_time_wall_s"]):
                common.sync()
                began = time.perf_counter()
                stats = run.advance_frame()
                shares.append(stats.active_per_level[run.finest_allowed] / finest_tets)
                if with_images:
                    writer.write(viewer.render(surface_frame(run, scene.render.color_by)))
                common.sync()
                wall += time.perf_counter() - began
                frames += 1
            if with_images:
                writer.finish()
                viewer.close()
                images[name] = run.time / wall
            else:
                null[name], frames_timed[name] = run.time / wall, frames
                finest_share[name] = float(np.mean(shares))
        log(f"real time {name}: {null[name]:.4f} (null renderer), {images[name]:.4f} ({renderer}, PNG) simulated s "
            f"per wall s over {frames_timed[name]} frames; mean share of the finest level active "
            f"{100 * finest_share[name]:.1f} %")
    return dict(real_time_factor=null, real_time_factor_images=images, frames=frames_timed, renderer=renderer,
                finest_level_share=finest_share)


def per_element(cfg):
    """What an element evaluation costs in an adaptive step against a uniform step of about the
    same element count, order and path. The setting's adaptive default run, stopped mid-swing,
    keeps its mixed cut (hanging vertices, several levels) with switching off and steps on it
    with global and multi-rate stepping; a uniform quadratic beam of the same cross-section, its
    level (0 or 1) and length chosen for about as many tets, steps beside it. Cost: wall time over
    element evaluations (a multi-rate step evaluates only the levels due, while every free
    vertex drifts), the median of ``repeats`` windows, on the parallel path (a launch a step)
    and on the serial one (the steps of a window in one launch)."""
    w = cfg["per_element"]
    count = cfg["count"]
    scene, theory = scene_for(w["setting"], "quadratic", "adaptive", count)
    common.start_taichi()
    run = common.make_run(scene)
    run.advance_to(w["periods"] * theory["period1"])
    cut = run.sim.state.tet_active.to_numpy().astype(bool)
    stats = run.sim.stats()
    per_level, hanging = stats["active_per_level"][:count], stats["hanging"]
    run.sim.switching = None
    # 6 tets a cube, 2 x 2 cubes across, 8 children a tet: the level and length nearest the cut's count
    level, cubes = min(((L, max(1, round(int(cut.sum()) / (24 * 8 ** L)))) for L in (0, 1)),
                       key=lambda lc: abs(24 * lc[1] * 8 ** lc[0] - int(cut.sum())))
    uniform_scene = scene_for(w["setting"], "quadratic", "uniform", 2, level)[0]
    uniform_scene = dataclasses.replace(uniform_scene, probes={}, geometry=dataclasses.replace(
        uniform_scene.geometry, cells=(cubes, 2, 2), size=(0.125 * cubes, 0.25, 0.25)))
    uniform = common.make_run(uniform_scene)

    def cost(run, prepare):
        """Median wall seconds per element evaluation over the windows."""
        sim = run.sim
        per_evaluation = []
        for _ in range(w["repeats"]):
            prepare()
            dt = run.current_dt()
            run.advance_to(run.time + 10 * dt)   # compiles this path's kernels, outside the window
            evaluations = sim.element_evaluations
            common.sync()
            began = time.perf_counter()
            run.advance_to(run.time + w["steps"] * dt)
            common.sync()
            per_evaluation.append((time.perf_counter() - began) / (sim.element_evaluations - evaluations))
        return float(np.median(per_evaluation))

    def on_the_cut(mode):
        def prepare():
            run.sim.time_stepping = dataclasses.replace(run.sim.time_stepping, mode=mode)
            run.reset()
            run.sim.set_active(cut)
        return prepare

    out = dict(setting=w["setting"], active_per_level=per_level, hanging=hanging,
               uniform_tets=int(uniform.sim.active_count), paths={})
    for path, serial_max in (("parallel", 0), ("serial", 10 ** 9)):
        run.sim.serial_max_active = uniform.sim.serial_max_active = serial_max
        ns = dict(uniform=1e9 * cost(uniform, uniform.reset),
                  adaptive_global=1e9 * cost(run, on_the_cut("global")),
                  adaptive_multirate=1e9 * cost(run, on_the_cut("multirate")))
        ns.update(ratio_global=ns["adaptive_global"] / ns["uniform"],
                  ratio_multirate=ns["adaptive_multirate"] / ns["uniform"])
        out["paths"][path] = ns
        log(f"per element, {path} path: uniform {ns['uniform']:.0f} ns ({out['uniform_tets']} tets), adaptive "
            f"{ns['adaptive_global']:.0f} ns global ({ns['ratio_global']:.2f}x), {ns['adaptive_multirate']:.0f} ns "
            f"multi-rate ({ns['ratio_multirate']:.2f}x); cut {per_level}, {hanging} hanging")
    return out


def worst_case(cfg):
    """Everything at the finest level, switching: the soft beam swinging under gravity from the
    finest level, with a recovery_tol tight enough to keep it there and coarsening allowed where
    children agree within coarsen_tol (hysteresis 1), so a few tets coarsen and refine again as
    the stress moves, rebuilds included. (Looser tolerances switch in more passes but leave much
    of the body coarse, which is no worst case: coarsen_tol 0.5 switched in 55 % of the intervals
    with half the tets coarse.) Cost per step against the uniform finest run, and how many
    switching intervals refined or coarsened something."""
    w = cfg["worst_case"]
    count = cfg["count"]
    finest = count - 1
    theory = scene_for(w["setting"], "quadratic", "uniform", count, finest)[1]
    window = w["periods"] * theory["period1"]
    scenes = {"uniform quadratic finest": scene_for(w["setting"], "quadratic", "uniform", count, finest)[0],
              "adaptive quadratic, switching": scene_for(
                  w["setting"], "quadratic", "adaptive", count, recovery_tol=w["recovery_tol"], start_level=finest,
                  coarsen_tol=w["coarsen_tol"], hysteresis=w["hysteresis"])[0]}
    out = {}
    for name, scene in scenes.items():
        common.start_taichi()
        run = common.make_run(scene)
        sim = run.sim
        rebuilds_at_start = sim.rebuild_count   # those of the set-up and warm-up
        interval = scene.levels.switch_interval
        passes = switched = 0
        wall = 0.0
        while run.time < window:
            common.sync()
            began = time.perf_counter()
            _, switches = run.advance_to(run.time + interval * run.current_dt())   # one switching interval
            common.sync()
            wall += time.perf_counter() - began
            passes += 1
            switched += switches.refined + switches.coarsened > 0
        counts = sim.active.level_active_count.to_numpy()[:count]
        out[name] = dict(steps=run.step_count, ms_per_step=1e3 * wall / run.step_count,
                         passes=passes, passes_that_switched=int(switched),
                         rebuilds=int(sim.rebuild_count - rebuilds_at_start),
                         switch_share=share(common.switching_seconds(sim), wall),
                         final_active_per_level=counts.tolist())
        log(f"worst case {name}: {out[name]['ms_per_step']:.3f} ms/step, {switched} of {passes} intervals switched")
    adaptive, uniform = out["adaptive quadratic, switching"], out["uniform quadratic finest"]
    return dict(setting=w["setting"], window_s=window, runs=out,
                ratio_to_uniform=adaptive["ms_per_step"] / uniform["ms_per_step"],
                switched_fraction=adaptive["passes_that_switched"] / max(adaptive["passes"], 1))


# ---------------------------------------------------------------- the summary
def cheapest(rows, fam, target):
    """The cheapest run of family ``fam`` within ``target`` tip error, or None."""
    return common.cheapest_within([name for name in rows if family(name) == fam], target,
                                  error=lambda name: rows[name]["tip_error"],
                                  cost=lambda name: rows[name]["wall_per_simulated_s"])


def equal_accuracy(settings):
    out = []
    for setting, res in settings.items():
        rows = res["runs"]
        for target in TARGETS:
            best = {fam: cheapest(rows, fam, target) for fam in FAMILIES}
            cost = {fam: rows[name]["wall_per_simulated_s"] if name else None for fam, name in best.items()}
            ad = cost["adaptive"]
            uniform = [c for fam, c in cost.items() if fam != "adaptive" and c is not None]
            row = dict(setting=setting, target_error=target, best_uniform_linear=best["uniform linear"],
                       best_uniform_quadratic=best["uniform quadratic"], best_adaptive=best["adaptive"],
                       speedup_vs_linear=cost["uniform linear"] / ad if ad and cost["uniform linear"] else None,
                       speedup_vs_uniform_quadratic=cost["uniform quadratic"] / ad
                       if ad and cost["uniform quadratic"] else None,
                       speedup_vs_best_uniform=min(uniform) / ad if ad and uniform else None)
            if best["adaptive"]:   # an adaptive run that stays at level 0 is uniform L0 with passes
                row["best_adaptive_never_refined"] = not any(rows[best["adaptive"]]["mean_active_per_level"][1:])
            if ad and cost["uniform linear"] is None:
                # no linear level run reaches it: the finest one run is cheaper than what would
                linear = [r["wall_per_simulated_s"] for n, r in rows.items() if family(n) == "uniform linear"]
                row["speedup_vs_linear_lower_bound"] = max(linear) / ad
            out.append(row)
    return out


def goals(result):
    """The goals, keyed by name, each with its measured figure and whether it is met (None: not
    measured)."""
    rows = {(r["setting"], r["target_error"]): r for r in result["summary"]["equal_accuracy"]}

    def ratio(setting, target, key):
        """(value, is a lower bound, the best adaptive run never refined) of a row's ratio."""
        r = rows.get((setting, target)) or {}
        if r.get(key) is not None:
            return r[key], False, r.get("best_adaptive_never_refined")
        return r.get(key + "_lower_bound"), True, r.get("best_adaptive_never_refined")
    out = []

    def goal(name, text, measured, at_least=None, at_most=None, noisy=True):
        """met: None when not measured, or when only a lower bound exists and it falls short;
        within_noise: the figure lies within NOISE of the threshold, so one run cannot decide it."""
        value, bound, never_refined = measured if isinstance(measured, tuple) else (measured, False, None)
        threshold = at_least if at_least is not None else at_most
        met = None if value is None else (value >= at_least if at_least is not None else value <= at_most)
        if bound and not met:
            met = None
        out.append(dict(name=name, goal=text, measured=value, met=met, lower_bound=bound,
                        within_noise=bool(noisy and value is not None and abs(value / threshold - 1.0) < NOISE),
                        adaptive_never_refined=never_refined))
    goal("small_2pct_vs_linear", "small, 2 %: adaptive >= 30x cheaper than the cheapest uniform linear run",
         ratio("small", 0.02, "speedup_vs_linear"), at_least=30.0)
    goal("small_2pct_vs_quadratic", "small, 2 %: adaptive no slower than the cheapest uniform quadratic run",
         ratio("small", 0.02, "speedup_vs_uniform_quadratic"), at_least=1.0)
    goal("small_coarse_base_2pct", "small_coarse_base, 2 %: adaptive >= 2x cheaper than the cheapest uniform quadratic run",
         ratio("small_coarse_base", 0.02, "speedup_vs_uniform_quadratic"), at_least=2.0)
    goal("large_5pct", "large, 5 %: adaptive >= 2x cheaper than the cheapest uniform run of either order",
         ratio("large", 0.05, "speedup_vs_best_uniform"), at_least=2.0)
    for setting, floor in (("small", 5.0), ("small_coarse_base", 7.0), ("large", 2.0)):
        goal(f"{setting}_1pct", f"{setting}, 1 %: adaptive >= {floor:g}x cheaper than the cheapest uniform run of "
             "either order", ratio(setting, 0.01, "speedup_vs_best_uniform"), at_least=floor)
    for setting in DEEPER:
        goal(f"{setting}_1pct", f"{setting}, 1 %: adaptive >= 10x cheaper than the cheapest uniform run of either "
             "order", ratio(setting, 0.01, "speedup_vs_best_uniform"), at_least=10.0)
    pe = (result["summary"].get("per_element") or {}).get("parallel")
    goal("per_element", "an adaptive step's element evaluation at most 1.2x a uniform step's (same element count, "
         "order, parallel path)", pe and pe["ratio_global"], at_most=1.2)
    wc = result.get("worst_case")
    goal("worst_case_per_step", "everything refined, switching: at most 1.1x uniform per step", wc and wc["ratio_to_uniform"], at_most=1.1)
    rt = result["summary"].get("real_time_factor", {}).get("cantilever.py")
    goal("real_time_default_cantilever_floor", "the default cantilever at 0.2x real time or faster (null renderer)",
         rt, at_least=0.2)
    goal("real_time_default_cantilever", "the default cantilever at real time or faster (null renderer)", rt, at_least=1.0)
    so = result["summary"].get("step_overhead_ms")
    goal("step_overhead", "step overhead at most 0.03 ms", so, at_most=0.03, noisy=False)
    share = result["summary"].get("max_switching_share")
    goal("switching_share", "switching passes under 15 % of the time of every dynamic adaptive run",
         share and share["share"], at_most=0.15)
    return out


def max_switching_share(settings):
    """The largest switching share among the adaptive runs of every setting, and whose it is."""
    shares = [dict(setting=setting, run=name, share=r["switch_share"])
              for setting, rows in settings.items() for name, r in rows["runs"].items()
              if family(name) == "adaptive" and r["switch_share"] is not None]
    return max(shares, key=lambda s: s["share"]) if shares else None


def summarize(result):
    fixed, rt = result.get("fixed_costs", {}), result.get("real_time", {})
    result["summary"] = dict(commit=result["commit"]["commit"], command=result["command"],
                             equal_accuracy=equal_accuracy(result["settings"]),
                             step_overhead_ms=fixed.get("step_overhead_ms"),
                             step_overhead_ms_parallel=fixed.get("step_overhead_ms_parallel"),
                             real_time_factor=rt.get("real_time_factor", {}),
                             real_time_factor_images=rt.get("real_time_factor_images", {}),
                             finest_level_share=rt.get("finest_level_share", {}),
                             worst_case_ratio_to_uniform=result.get("worst_case", {}).get("ratio_to_uniform"),
                             per_element=result.get("per_element", {}).get("paths"),
                             max_switching_share=max_switching_share(result["settings"]))
    result["summary"]["goals"] = goals(result)
    return result


# ---------------------------------------------------------------- report
def percent_text(v):
    return "-" if v is None else f"{100 * v:+.2f} %"


def share_text(v):
    return "-" if v is None else f"{100 * v:.1f} %"


def ratio_text(v):
    return "-" if v is None else f"{v:.2f}x"


def repeats_text(cfg):
    if cfg.get("timings", 1) <= 1:
        return ""
    return f" (a window under {cfg['timing_wall_s']:g} s: the median of up to {cfg['timings']} timings in a row)"


def table(header, rows):
    """Markdown lines of a table: the header, its rule, a line per row of cell texts."""
    return [f"| {' | '.join(header)} |", "|" + "---|" * len(header), *(f"| {' | '.join(row)} |" for row in rows)]


def section(title, text, header, rows):
    """Markdown lines of a section: its title, a paragraph, a table."""
    return [f"## {title}", "", text, "", *table(header, rows), ""]


def write_markdown(result, path):
    m = result["machine"]
    lines = ["# Benchmark: cost at equal accuracy, adaptive against uniform (bench/run.py)", "",
             f"Machine: {m.get('cpu_model', '?')}, {m['cpu_count']} cores, Taichi {m.get('taichi', '?')} on "
             f"{m['backend']}, {m['precision']}; {m['date']}; commit {result['commit']['commit'][:10]}"
             f"{' (with local changes)' if result['commit']['changed_files'] else ''}; command "
             f"`{result['command']}`; {result['wall_s']:.0f} s.", "",
             "Tip error: the settled tip (mean over the last fifth of the window, damped near critically) against "
             "the setting's converged reference. Cost: wall time per simulated second, switching passes included, "
             "every run in this one process, one after another" + repeats_text(result["config"]) + ". Switching share: the passes' part of it; where a "
             "small active set's marks run inside the serial steps' launch, their part is estimated "
             "(bench/common.py switching_seconds).", "", "## Goals", "",
             f"`within noise`: the figure is within {100 * NOISE:.0f} % of the goal, which one run cannot decide; "
             "`never refined`: the cheapest adaptive run stayed at level 0 (uniform L0 plus switching passes).", "",
             ]
    rows = []
    for g in result["summary"]["goals"]:
        value = "-" if g["measured"] is None else f"{'> ' if g.get('lower_bound') else ''}{g['measured']:.3g}"
        met = "-" if g["met"] is None else ("yes" if g["met"] else "no")
        notes = [n for n, on in (("within noise", g.get("within_noise")),
                                 ("the adaptive run never refined", g.get("adaptive_never_refined"))) if on]
        rows.append((g["goal"], value, f"{met}{' (' + '; '.join(notes) + ')' if notes else ''}"))
    lines += table(("goal", "measured", "met"), rows)
    lines += ["", "## Equal accuracy", "", "Cheapest run of each family within the target; speed-ups are ratios of "
              "wall time per simulated second (`>` a lower bound: no uniform linear level run reaches the target, "
              "and the finest one run costs that much).", ""]
    rows = []
    for r in result["summary"]["equal_accuracy"]:
        vs_linear = ratio_text(r["speedup_vs_linear"]) if r["speedup_vs_linear"] is not None else (
            f"> {r['speedup_vs_linear_lower_bound']:.1f}x" if r.get("speedup_vs_linear_lower_bound") else "-")
        adaptive = (r["best_adaptive"] or "-") + (" (never refined)" if r.get("best_adaptive_never_refined") else "")
        rows.append((r["setting"], f"{100 * r['target_error']:g} %", r["best_uniform_linear"] or "-",
                     r["best_uniform_quadratic"] or "-", adaptive, vs_linear,
                     ratio_text(r["speedup_vs_uniform_quadratic"]), ratio_text(r["speedup_vs_best_uniform"])))
    lines += table(("setting", "target", "best uniform linear", "best uniform quadratic", "best adaptive",
                    "vs linear", "vs uniform quadratic", "vs best uniform"), rows) + [""]
    for setting, res in result["settings"].items():
        levels = ", ".join(f"L{k}" for k in range(res.get("level_count", result["config"]["count"])))
        lines += [f"## {setting}: E = {res['E']:g} Pa, {res['cells'][1]} cube(s) across the height at level 0", "",
                  f"Reference tip {res['reference_tip_m'] * 1e3:.4f} mm: {res['reference_kind']}, rate "
                  f"{res['richardson_rate']:.2f}{'' if res.get('rate_observed', True) else ' (assumed)'}, spread of "
                  f"the pairwise extrapolations at rate 2 {100 * res['reference_spread']:.2f} %; window "
                  f"{res['window_s']:.3f} s simulated ({res['window_s'] / res['period1_beam_theory_s']:.2g} bending "
                  "periods of beam theory).", ""]
        rows = [(name + (f" ({r['note']})" if r.get("note") else ""), percent_text(r["tip_error"]),
                 f"{r['wall_per_simulated_s']:.3g}", ", ".join(f"{n:.0f}" for n in r["mean_active_per_level"]),
                 share_text(r["switch_share"])) for name, r in res["runs"].items()]
        lines += table(("run", "tip error", "wall s / simulated s", f"mean active ({levels})", "switching share"),
                       rows) + [""]
    if "frequency" in result:
        fr = result["frequency"]
        rows = [(name, f"{r['omega_fit']:.3f}", "-" if r["modal_omega"] is None else f"{r['modal_omega']:.3f}",
                 percent_text(r["error"]), f"{100 * r['fit_rms_rel']:.2f} %") for name, r in fr["runs"].items()]
        lines += section("First bending frequency",
                         f"{fr['setting']}: converged modal omega_1 = {fr['converged_omega']:.3f} rad/s (Richardson "
                         f"over uniform quadratic levels, rate {fr['richardson_rate']:.2f}; beam theory "
                         f"{fr['beam_theory_omega']:.3f}). Fitted to the undamped tip of each run:",
                         ("run", "fitted omega_1 (rad/s)", "its level's modal omega_1", "error against converged",
                          "fit misfit"), rows)
    s = result["summary"]
    lines += ["## Fixed costs and real time", ""]
    if s["step_overhead_ms"] is not None:
        fc = result["fixed_costs"]
        lines += [f"One step of the smallest body (one cube, 6 quadratic tets): {fc['step_overhead_ms_serial']:.4f} ms "
                  f"on the serial path (several steps a launch, the CPU default for small active sets), "
                  f"{fc['step_overhead_ms_parallel']:.4f} ms with a launch a step.", ""]
    if s["real_time_factor"]:
        rt = result["real_time"]
        lines += [f"Simulated seconds per wall second of each shipped scene as shipped, headless (first frames, "
                  f"set-up not counted): with the null renderer, and writing PNGs ({rt['renderer']}).", ""]
        shares = rt.get("finest_level_share", {})
        rows = [(name, f"{v:.4f}", f"{s['real_time_factor_images'][name]:.4f}", str(rt["frames"][name]),
                 "-" if shares.get(name) is None else f"{100 * shares[name]:.1f} %")
                for name, v in s["real_time_factor"].items()]
        lines += table(("scene", "null renderer", "with images", "frames timed", "finest level active (mean)"),
                       rows) + [""]
    if "per_element" in result:
        pe = result["per_element"]
        rows = [(path, f"{r['uniform']:.0f}", f"{r['adaptive_global']:.0f} ({r['ratio_global']:.2f}x)",
                 f"{r['adaptive_multirate']:.0f} ({r['ratio_multirate']:.2f}x)") for path, r in pe["paths"].items()]
        lines += section("Per element: adaptive against uniform",
                         f"{pe['setting']}'s adaptive default run, stopped mid-swing on its cut "
                         f"({', '.join(map(str, pe['active_per_level']))} active per level, {pe['hanging']} hanging "
                         f"vertices), switching off, against a uniform quadratic beam of {pe['uniform_tets']} tets: "
                         "wall ns per element evaluation.",
                         ("path", "uniform", "adaptive, global stepping", "adaptive, multi-rate"), rows)
    if "worst_case" in result:
        wc = result["worst_case"]
        lines += ["## Worst case: everything refined, switching", "",
                  f"{wc['setting']}, {wc['window_s']:.3f} s simulated: adaptive {wc['ratio_to_uniform']:.3f}x the "
                  f"uniform finest run per step; {100 * wc['switched_fraction']:.0f} % of its switching intervals "
                  "refined or coarsened something.", ""]
        rows = [(name, f"{r['ms_per_step']:.3f}", f"{r['passes_that_switched']} of {r['passes']}", str(r["rebuilds"]),
                 share_text(r["switch_share"]), str(r["final_active_per_level"])) for name, r in wc["runs"].items()]
        lines += table(("run", "ms / step", "intervals that switched", "rebuilds", "switching share",
                        "final active per level"), rows) + [""]
    lines += ["![tip error against cost](results.png)", ""]
    with open(path, "w") as handle:
        handle.write("\n".join(lines))


def pareto(points):
    """The points no other point beats in both error and cost, by increasing error."""
    front, best = [], float("inf")
    for x, y in sorted(points):
        if y < best:
            front.append((x, y))
            best = y
    return front


def plot(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    settings = list(result["settings"])
    columns = min(len(settings), 2)
    rows_of_plots = -(-len(settings) // columns)
    fig, axes = plt.subplots(rows_of_plots, columns, figsize=(6 * columns, 5 * rows_of_plots), squeeze=False)
    styles = {"uniform linear": ("tab:red", "s"), "uniform quadratic": ("tab:blue", "o"),
              "adaptive": ("tab:green", "^"), "global-step adaptive": ("tab:olive", "v")}
    for ax, setting in zip(axes.ravel(), settings):
        rows = result["settings"][setting]["runs"]
        for fam, (colour, marker) in styles.items():
            names = [n for n in rows if family(n) == fam]
            if not names:
                continue
            pts = [(max(abs(rows[n]["tip_error"]), 1e-4), rows[n]["wall_per_simulated_s"]) for n in names]
            ax.scatter(*zip(*pts), color=colour, marker=marker, label=fam, zorder=3)
            front = pareto(pts)
            ax.step(*zip(*front), where="post", color=colour, alpha=0.6, lw=1.2)
            for n, (x, y) in zip(names, pts):
                ax.annotate(n.replace(fam, "").replace("quadratic", "q").replace("linear", "lin").strip(" ,"),
                            (x, y), fontsize=6, alpha=0.7, xytext=(3, 2), textcoords="offset points")
        for target in TARGETS:
            ax.axvline(target, color="0.75", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("|tip error| against the converged reference")
        ax.set_ylabel("wall s per simulated s")
        res = result["settings"][setting]
        ax.set_title(f"{setting}: E {res['E']:g} Pa, {res['cells'][1]} cube(s) across at level 0, "
                     f"{res.get('level_count', result['config']['count'])} levels", fontsize=9)
        ax.legend(fontsize=8, title="lines: Pareto fronts", title_fontsize=7)
    for ax in axes.ravel()[len(settings):]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(result, out_dir):
    """results.json (written whole to a temporary name first), results.md, results.png."""
    path = os.path.join(out_dir, "results.json")
    text = json.dumps(common.to_jsonable(result), indent=1)   # fails before any file is touched
    with open(path + ".tmp", "w") as handle:
        handle.write(text)
    os.replace(path + ".tmp", path)
    write_markdown(result, os.path.join(out_dir, "results.md"))
    if result["settings"]:
        plot(result, os.path.join(out_dir, "results.png"))


SECTIONS = ("accuracy", "frequency", "overhead", "per_element", "real_time", "worst_case")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes and windows, output to a temporary folder")
    parser.add_argument("--report", action="store_true", help="rewrite results.md and .png from results.json")
    parser.add_argument("--out", help="output folder (default: bench/, or a temporary one with --quick)")
    parser.add_argument("--sections", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    args = parser.parse_args(argv)
    sections = [s for s in args.sections.split(",") if s]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        parser.error(f"--sections: unknown {', '.join(sorted(unknown))} (choose from {', '.join(SECTIONS)})")
    out_dir = args.out or (tempfile.mkdtemp(prefix="bench-quick-") if args.quick else HERE)
    os.makedirs(out_dir, exist_ok=True)
    if args.report:
        with open(os.path.join(out_dir, "results.json")) as handle:
            write_outputs(summarize(json.load(handle)), out_dir)
        return 0
    cfg = QUICK if args.quick else FULL
    backend = common.start_taichi()
    command = "python bench/run.py" + "".join(f" {a}" for a in (sys.argv[1:] if argv is None else argv))
    result = dict(config=cfg, machine=common.machine_info(backend),
                  commit=common.git_commit(own_files=("bench/results.",)), command=command, settings={})

    def save(section):
        """The outputs so far, after every section: a failure later loses nothing measured."""
        result["machine"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
        result["wall_s"] = time.perf_counter() - common.T0
        result["sections_done"] = result.get("sections_done", []) + [section]
        write_outputs(summarize(result), out_dir)
    if "overhead" in sections:
        result["fixed_costs"] = step_overhead(cfg)
        save("overhead")
    if "accuracy" in sections:
        for setting in cfg["settings"]:
            result["settings"][setting] = measure(setting, cfg, result["settings"])
            save(f"accuracy {setting}")
    if "frequency" in sections:
        result["frequency"] = frequency(cfg)
        save("frequency")
    if "per_element" in sections:
        result["per_element"] = per_element(cfg)
        save("per_element")
    if "worst_case" in sections:
        result["worst_case"] = worst_case(cfg)
        save("worst_case")
    if "real_time" in sections:
        result["real_time"] = real_time(cfg)
        save("real_time")
    log(f"wrote {out_dir}/results.json, .md, .png in {result['wall_s']:.0f} s")
    if not args.quick and os.path.abspath(out_dir) == HERE:
        log(f"kept as {archive(out_dir, result)}")
    return 0


def archive(out_dir, result):
    """A full run's results under bench/runs/, named by its date and commit, without the runs'
    tip series (most of results.json's size): results.{json,md,png} hold the latest run,
    runs/ every one (docs/performance.md)."""
    kept = json.loads(json.dumps(common.to_jsonable(result)))
    for setting in kept["settings"].values():
        for row in setting["runs"].values():
            row.pop("series", None)
    folder = os.path.join(out_dir, "runs")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{result['machine']['date'][:10]}_{result['commit']['commit'][:10]}.json")
    with open(path + ".tmp", "w") as handle:
        json.dump(kept, handle, indent=1)
    os.replace(path + ".tmp", path)
    return path


if __name__ == "__main__":
    sys.exit(main())
