"""The paper's method (linear elements) against the uniform (conventional) method on the
cantilever: the first round of the benchmark (DESIGN.md 8, issue 8). `make bench` (bench/run.py)
is the second round, at equal accuracy against converged references and with both orders.

    python bench/paper.py             full run (about 10-15 min on 2 idle CPU cores), writes bench/paper.*
    python bench/paper.py --quick     small sizes, few steps (about 2 min), writes to a temporary folder
    python bench/paper.py --arch cuda the same on a GPU (falls back to the CPU with a note)
    python bench/paper.py --sections static,scale   only some sections (paper.json holds only those)

Everything that is compared is measured in this one process on this one machine, and
adaptive vs uniform runs of one setting are stepped in lockstep (one frame each, in a
rotating order), so that load from other processes hits both alike; ratios are quoted.
Outputs: paper.json (all numbers), paper.md (tables), tradeoff.png, active_levels.png,
tip.png, scale.png.
"""
import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
import cases  # noqa: E402  (puts the repository root on sys.path)
from cases import ROOT, SCENES_DIR, SETTINGS, base_scene, beam_theory, finest_tets, variant  # noqa: E402
from common import T0, log, make_run, machine_info, quartiles, quiet, sync, time_call, to_jsonable  # noqa: E402
from sim.backend import init_taichi  # noqa: E402

SECTIONS = ("static", "dynamics", "overhead", "scale", "precompute")


# ---------------------------------------------------------------- lockstep trajectories
def lockstep(runs, frames, label):
    """Advance every run one frame at a time, in a rotating order, for ``frames`` frames.
    Returns {name: record}; a run that blows up is dropped and marked."""
    from sim.runner import BlowUp
    names = list(runs)
    rec = {n: dict(t=[0.0], tip=[[0.0, 0.0, 0.0]], steps=[], dt=[], step_s=[], active=[],
                   refinements=[], coarsenings=[], hanging=[], rebuilds=[], failed=None) for n in names}
    for n in names:
        rec[n]["active"].append(runs[n].sim.stats()["active_per_level"])
    alive = list(names)
    started = time.perf_counter()
    for f in range(frames):
        k = f % len(alive) if alive else 0
        for n in alive[k:] + alive[:k]:
            run = runs[n]
            before = run.sim.rebuild_count
            stats = run.advance_frame()
            r = rec[n]
            r["rebuilds"].append(run.sim.rebuild_count - before)
            r["t"].append(stats.time)
            r["tip"].append([float(v) for v in stats.probes["tip"]])
            r["steps"].append(stats.steps)
            r["dt"].append(stats.dt)
            r["step_s"].append(stats.step_seconds)
            r["active"].append(list(stats.active_per_level))
            r["refinements"].append(stats.refinements)
            r["coarsenings"].append(stats.coarsenings)
            r["hanging"].append(stats.hanging)
            if f % 10 == 9 or f == frames - 1 or not np.all(np.isfinite(stats.probes["tip"])):
                try:
                    run.check_health(stats)
                except BlowUp as error:
                    r["failed"] = str(error)
                    log(f"  {label} {n}: BLOW-UP {error}")
        alive = [n for n in alive if rec[n]["failed"] is None]
        if f % max(1, frames // 4) == max(1, frames // 4) - 1:
            log(f"  {label}: frame {f + 1}/{frames} ({time.perf_counter() - started:.0f} s)")
    return rec


def tip_error(rec, ref, until=None):
    """max |y - y_ref| / max |y_ref| over the frames up to ``until`` (s; None: all)."""
    n = min(len(rec["tip"]), len(ref["tip"]))
    t = np.asarray(ref["t"])[:n]
    keep = t <= until + 1e-9 if until is not None else np.ones(n, dtype=bool)
    y, y_ref = np.asarray(rec["tip"])[:n, 1][keep], np.asarray(ref["tip"])[:n, 1][keep]
    return float(np.max(np.abs(y - y_ref)) / max(np.max(np.abs(y_ref)), 1e-300))


def summarize(rec, ref, common_s=None):
    """Per-step and per-simulated-second cost and the tip error of one run against ``ref``."""
    steps = np.asarray(rec["steps"], dtype=float)
    step_s = np.asarray(rec["step_s"], dtype=float)
    wall = float(np.sum(steps * step_s))
    sim_time = float(rec["t"][-1])
    out = dict(step=quartiles(step_s), steps=int(steps.sum()), wall_s=wall, sim_time_s=sim_time,
               wall_per_sim_s=wall / sim_time if sim_time > 0 else float("nan"),
               dt_median=float(np.median(rec["dt"])) if rec["dt"] else float("nan"),
               mean_active=float(np.mean([sum(a) for a in rec["active"][1:]])) if rec["active"][1:] else 0.0,
               final_active_per_level=rec["active"][-1], refinements=int(np.sum(rec["refinements"])),
               coarsenings=int(np.sum(rec["coarsenings"])), max_hanging=int(max(rec["hanging"] or [0])),
               failed=rec["failed"])
    if rec["rebuilds"]:
        out["rebuilds"] = int(np.sum(rec["rebuilds"]))
        out["rebuilds_per_100_steps"] = 100.0 * out["rebuilds"] / max(out["steps"], 1)
    if ref is not None and rec["failed"] is None and ref["failed"] is None:
        out["tip_error"] = tip_error(rec, ref)
        if common_s is not None:
            out["tip_error_common"] = tip_error(rec, ref, common_s)
        peak, peak_ref = np.max(np.abs(np.asarray(rec["tip"])[:, 1])), np.max(np.abs(np.asarray(ref["tip"])[:, 1]))
        out["peak_error"] = float(abs(peak - peak_ref) / max(peak_ref, 1e-300))
        ref_steps = np.asarray(ref["step_s"], dtype=float)
        m = min(len(step_s), len(ref_steps))
        paired = ref_steps[:m] / step_s[:m]        # frame i of both ran back to back
        out["speedup_step"] = float(np.median(ref_steps) / np.median(step_s))
        out["speedup_step_paired"] = quartiles(paired)
        ref_wall = float(np.sum(np.asarray(ref["steps"], dtype=float) * ref_steps))
        out["speedup_sim_s"] = ref_wall / wall if wall > 0 else float("nan")
    return out


def window(cfg, setting, big, theory):
    """Simulated seconds of a dynamic run."""
    periods = (cfg["big_periods"] if big else cfg["base_periods"])[setting]
    return periods * theory["period1"] if periods else (cfg["big_seconds"] if big else cfg["base_seconds"])[setting]


def dynamics_group(cfg, count, setting, big):
    """Uniform levels and adaptive variants of one setting, stepped in lockstep."""
    scene = base_scene()
    E = SETTINGS[setting]["E"]
    theory = beam_theory(scene, E)
    sim_time = window(cfg, setting, big, theory)
    common_s = min(window(cfg, setting, b, theory) for b in (False, True)
                   if not b or setting in cfg["big_settings"])
    frames = cfg["big_frames"] if big else cfg["frames"]
    frame_time = sim_time / frames
    finest = count - 1
    common = dict(E=E, count=count, frame_time=frame_time)
    specs = {f"uniform L{finest}": dict(kind="uniform", level=finest,
                                        scene=variant(scene, mode="uniform", uniform_level=finest, **common))}
    for level in range(finest - 1, -1, -1):
        specs[f"uniform L{level}"] = dict(kind="uniform", level=level,
                                          scene=variant(scene, mode="uniform", uniform_level=level, **common))
    linear_tols = [scene.levels.linear_tol] if big else cfg["sweep_linear_tol"]
    for lt in linear_tols:
        specs[f"paper lt={lt:g}"] = dict(kind="paper", linear_tol=lt, recovery_tol=None, scene=variant(
            scene, mode="adaptive", recovery_tol=None, linear_tol=lt, **common))
    for rt in (cfg["big_recovery_tol"] if big else cfg["sweep_recovery_tol"]):
        specs[f"recovery rt={rt:g}"] = dict(kind="recovery", linear_tol=scene.levels.linear_tol, recovery_tol=rt,
                                            scene=variant(scene, mode="adaptive", recovery_tol=rt, **common))
    label = f"{count}-level {setting}"
    log(f"{label}: {len(specs)} runs, {sim_time:.3f} s simulated in {frames} frames "
        f"(first bending period {theory['period1']:.3f} s)")
    runs = {}
    for name, spec in specs.items():
        runs[name] = make_run(spec["scene"])
    log(f"  {label}: runs built and warmed up")
    rec = lockstep(runs, frames, label)
    ref_name = f"uniform L{finest}"
    results = {}
    for name, spec in specs.items():
        meta = {k: v for k, v in spec.items() if k != "scene"}
        s = summarize(rec[name], rec[ref_name], common_s)
        s["level_dt_limit"] = [float(v) for v in runs[name].level_dt_limit]
        results[name] = dict(meta, **s)
    # cost at equal accuracy: the coarsest uniform level whose tip error is no larger
    for name, r in results.items():
        if r["kind"] == "uniform" or "tip_error" not in r:
            continue
        match = None
        for level in range(0, finest + 1):
            u = results[f"uniform L{level}"]
            if u.get("tip_error", float("inf")) <= r["tip_error"] + 1e-12:
                match = level
                break
        u = results[f"uniform L{match}"]
        r["equal_accuracy"] = dict(uniform_level=match, uniform_tip_error=u.get("tip_error"),
                                   speedup_step=u["step"]["median"] / r["step"]["median"],
                                   speedup_sim_s=u["wall_per_sim_s"] / r["wall_per_sim_s"])
    series = {name: dict(t=rec[name]["t"], tip_y=[p[1] for p in rec[name]["tip"]], active=rec[name]["active"],
                         step_s=rec[name]["step_s"]) for name in specs}
    del runs
    return dict(setting=setting, count=count, E=E, finest_tets=int(results[ref_name]["final_active_per_level"][finest]),
                sim_time_s=sim_time, common_window_s=common_s, frames=frames, frame_time_s=frame_time,
                theory=theory, reference=ref_name,
                runs=results, series=series)


# ---------------------------------------------------------------- static deflection
def static_deflection(cfg):
    """Settle each uniform level of the stiff beam with critical damping of mode 1 and compare
    the tip deflection with beam theory. Level l starts from level l-1's settled shape."""
    scene = base_scene()
    E = SETTINGS["small"]["E"]
    theory = beam_theory(scene, E)
    omega = theory["omega1"]
    damping = 2.0 * omega
    count = cfg["static_levels"]
    frame_time = 0.25 / omega
    window = max(1, int(round(1.0 / (omega * frame_time))))   # frames per 1/omega
    rows = []
    previous_x = None
    for level in range(count):
        sc = variant(scene, E=E, count=count, mode="uniform", uniform_level=level, frame_time=frame_time,
                     damping=damping)
        run = make_run(sc)
        if previous_x is not None:   # warm start: the coarser level's shape, interpolated
            run.set_positions(run.tree.fill_edge_midpoints(previous_x))
        history = [run.probe_displacements()["tip"][1]]
        started = time.perf_counter()
        steps = 0
        converged = False
        while run.time < cfg["static_settle"] / omega:
            stats = run.advance_frame()
            steps += stats.steps
            history.append(float(stats.probes["tip"][1]))
            if len(history) > 2 * window + 1:
                y = history[-1]
                d1 = abs(history[-1] - history[-1 - window])
                d2 = abs(history[-1 - window] - history[-1 - 2 * window])
                if max(d1, d2) < cfg["static_tol"] * abs(y):
                    converged = True
                    break
        run.check_health(stats)
        delta = -history[-1]
        previous_x = run.sim.state.x.to_numpy().astype(np.float64)
        rows.append(dict(level=level, tets=int(run.tree.level_tet_count[level]),
                         cubes_across_height=int(scene.geometry.cells[1] * 2 ** level),
                         tip_deflection_m=delta, ratio_euler_bernoulli=delta / theory["euler_bernoulli"],
                         ratio_timoshenko=delta / theory["timoshenko"], settled_time_s=run.time,
                         settled_in_omega1=run.time * omega, steps=steps, converged=converged,
                         last_window_change=abs(history[-1] - history[-1 - window]) / abs(history[-1]),
                         wall_s=time.perf_counter() - started))
        log(f"static L{level}: tip {delta * 1e3:.3f} mm = {delta / theory['euler_bernoulli']:.3f} x EB "
            f"({run.time * omega:.1f}/omega1, {steps} steps, converged={converged})")
        del run
    return dict(E=E, damping_per_s=damping, theory=theory, tol=cfg["static_tol"], levels=rows,
                note="Simulation.velocity_damping = 2 omega_1 (critical for mode 1); level l starts from level l-1's "
                     "settled shape; settled when the tip moved less than tol x |tip| over two windows of 1/omega_1")


# ---------------------------------------------------------------- block timing
def time_blocks(runs, total_steps, block, dt):
    """Per-step wall time of run.step(dt) in blocks of ``block`` steps, runs interleaved by block."""
    names = list(runs)
    per = {n: [] for n in names}
    blocks = max(1, total_steps // block)
    for b in range(blocks):
        k = b % len(names)
        for n in names[k:] + names[:k]:
            run = runs[n]
            sync()
            t0 = time.perf_counter()
            for _ in range(block):
                run.step(dt[n])
            sync()
            per[n].append((time.perf_counter() - t0) / block)
    return per


def kernel_breakdown(run, repeat):
    """Median wall time of one synchronised call of each kernel of a step (and, adaptive, of a
    switching pass, its parts and a rebuild); the calls are interleaved, ``repeat`` rounds."""
    sim = run.sim
    dt = run.current_dt()
    switcher = sim.switcher
    fns = dict(element_forces=sim.forces.compute_kernel,
               gather_to_masters=lambda: sim.active.gather_to_masters_kernel(sim.forces.f),
               resolve_hanging=sim.active.resolve_hanging_kernel, sim_step=lambda: sim.advance(dt))
    out = {}
    if run.adaptive:
        o = sim.switching
        rt = o.recovery_tol or 0.0
        fns["switch_levels_pass"] = lambda: sim.switch_levels(o)
        parts = dict(recover_nodal_strain=lambda: switcher.recover_nodal_strain(),
                     mark_refinements=lambda: switcher.mark_refinements(o.max_level, rt, o.recovery_floor),
                     mark_coarsenings=lambda: switcher.mark_coarsenings(o.hysteresis, o.coarsen_tol, rt,
                                                                        o.recovery_floor),
                     read_switch_counts=lambda: switcher.tally.to_numpy())
        try:   # the parts of a switching pass (no switch happens in the forced-finest state)
            for fn in parts.values():
                fn()
            sim.switch_levels(o)      # leaves no marks behind
            fns.update(parts)
        except (AttributeError, TypeError) as error:   # the simulator changed: skip the parts
            out["parts_error"] = str(error)
        fns["rebuild"] = sim.active.rebuild
    for k in list(fns):   # a kernel the simulator no longer has (or calls differently) is left out
        try:
            fns[k]()
        except (AttributeError, TypeError) as error:
            out.setdefault("skipped", {})[k] = str(error)
            del fns[k]
    times = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            times[k].append(time_call(fn, 1))
    if run.adaptive:
        sim.switch_levels()
    out.update({k: float(np.median(v)) for k, v in times.items()})
    return out


PRE_DEFORM = 1e-3   # m: tip sag of the bending shape the overhead runs start from


def pre_deform(run, sag=PRE_DEFORM):
    """Start from a bent shape (tip sag ``sag``, y = -sag (x/L)^2) with its strains in tet_strain:
    at rest every strain is exactly zero, so children and parent agree exactly and even a tiny
    coarsen_tol would coarsen everything at the first switch pass."""
    X = run.tree.vertex_rest
    x = np.array(X, dtype=np.float64)
    L = float(np.ptp(X[:, 0]))
    x[:, 1] -= sag * ((X[:, 0] - X[:, 0].min()) / L) ** 2
    run.set_positions(x)
    run.sim.compute_forces()       # fills tet_strain of the active tets
    sync()


def overhead(cfg):
    """Adaptive pipeline forced to the finest level (it can only coarsen, and coarsen_tol is tiny so
    it never does) against the uniform pipeline, per step."""
    scene = base_scene()
    E = SETTINGS["small"]["E"]
    rows = []
    for count, steps in cfg["overhead_steps"].items():
        finest = count - 1
        common = dict(E=E, count=count)
        specs = {"uniform": variant(scene, mode="uniform", **common),
                 "adaptive (paper) at finest": variant(scene, mode="adaptive", start_level=finest, coarsen_tol=1e-12,
                                                       recovery_tol=None, **common),
                 "adaptive (recovery 0.25) at finest": variant(scene, mode="adaptive", start_level=finest,
                                                               coarsen_tol=1e-12, recovery_tol=0.25, **common)}
        runs = {n: make_run(s) for n, s in specs.items()}
        for r in runs.values():
            pre_deform(r)
        dt = {n: r.current_dt() for n, r in runs.items()}
        block = 4 * max(1, steps // 40)          # whole switching intervals
        per = time_blocks(runs, steps, block, dt)
        uni = quartiles(per["uniform"])
        entry = dict(count=count, finest_tets=finest_tets(scene.geometry.cells, count), steps=steps, block=block,
                     uniform=uni, variants={}, pre_deformation_m=PRE_DEFORM)
        for n in specs:
            q = quartiles(per[n])
            m = min(len(per[n]), len(per["uniform"]))
            ratio = quartiles(np.asarray(per[n][:m]) / np.asarray(per["uniform"][:m]))
            stats = runs[n].sim.stats()
            entry["variants"][n] = dict(step=q, ratio_to_uniform=ratio, active=stats["active"],
                                        stayed_at_finest=stats["active_per_level"][finest] == entry["finest_tets"],
                                        tet_updates_per_s=stats["active"] / q["median"])
        entry["kernels"] = {n: kernel_breakdown(runs[n], repeat=cfg["kernel_repeat"])
                            for n in ("uniform", "adaptive (recovery 0.25) at finest")}
        rows.append(entry)
        log(f"overhead {count}-level: uniform {uni['median'] * 1e3:.3f} ms/step; " + ", ".join(
            f"{n} x{entry['variants'][n]['ratio_to_uniform']['median']:.3f}" for n in specs if n != "uniform"))
        del runs
    return rows


def scale(cfg):
    """Per-step time and tet updates per second of the uniform pipeline at several sizes; all sizes
    are built first and timed in interleaved blocks (so a burst of load hits all of them)."""
    scene = base_scene()
    rows, runs, setup = {}, {}, {}
    for cells, count in cfg["scale_sizes"]:
        key = f"{cells}x{count}"
        t0 = time.perf_counter()
        sc = variant(scene, E=SETTINGS["small"]["E"], count=count, mode="uniform", cells=cells)
        try:
            runs[key] = make_run(sc)
        except Exception as error:  # e.g. memory: report and go on
            rows[key] = dict(cells=list(cells), count=count, failed=f"{type(error).__name__}: {error}")
            log(f"scale {key}: failed ({error})")
            continue
        setup[key] = time.perf_counter() - t0
        log(f"scale {key}: built in {setup[key]:.1f} s")
    dt = {k: r.current_dt() for k, r in runs.items()}
    blocks = cfg["scale_blocks"]
    block = {}
    for k, r in runs.items():
        probe = time_call(lambda: r.step(dt[k]), 3)
        block[k] = int(max(1, min(cfg["scale_max_steps"] // blocks, round(cfg["scale_seconds"] / blocks / probe))))
    per = {k: [] for k in runs}
    for b in range(blocks):
        names = list(runs)
        j = b % len(names)
        for k in names[j:] + names[:j]:
            sync()
            t0 = time.perf_counter()
            for _ in range(block[k]):
                runs[k].step(dt[k])
            sync()
            per[k].append((time.perf_counter() - t0) / block[k])
    for (cells, count) in cfg["scale_sizes"]:
        key = f"{cells}x{count}"
        if key not in runs:
            continue
        run = runs[key]
        q = quartiles(per[key])
        active = run.sim.stats()["active"]
        kern = kernel_breakdown(run, repeat=max(3, min(cfg["kernel_repeat"], int(0.5 / max(q["median"], 1e-9)))))
        rows[key] = dict(cells=list(cells), count=count, tets=int(active), vertices=int(run.tree.vertex_count),
                         all_level_tets=int(run.tree.tet_count), setup_s=setup[key], steps=blocks * block[key],
                         block=block[key], step=q, tet_updates_per_s=active / q["median"],
                         tet_updates_per_s_iqr=[active / q["q3"], active / q["q1"]], kernels=kern)
        log(f"scale {key}: {active} tets, {q['median'] * 1e3:.3f} ms/step, "
            f"{active / q['median'] / 1e6:.2f} M tet updates/s")
    del runs
    return [rows[f"{c}x{n}"] for c, n in cfg["scale_sizes"] if f"{c}x{n}" in rows]


def scatter_probe(cfg):
    """How much of the force and recovery passes is the float-atomic scatter to vertices: the same
    scatter with trivial arithmetic, against writing the same values to a per-tet buffer."""
    import taichi as ti

    from sim.active_set import Count
    count = cfg["big_levels"]
    run = make_run(variant(base_scene(), E=SETTINGS["small"]["E"], count=count, mode="uniform"))
    sim = run.sim
    try:
        buf = ti.Vector.field(3, float, (sim.model.tet_vertices.shape[0], 4))

        @ti.kernel
        def scatter_vec3():
            for k in range(sim.active.counts[Count.ACTIVE]):
                t = sim.active.active_list[k]
                for j in ti.static(range(4)):
                    sim.forces.f[sim.model.tet_vertices[t][j]] += 1e-9 * sim.state.x[sim.model.tet_vertices[t][j]]

        @ti.kernel
        def write_per_tet():
            for k in range(sim.active.counts[Count.ACTIVE]):
                t = sim.active.active_list[k]
                for j in ti.static(range(4)):
                    buf[t, j] = 1e-9 * sim.state.x[sim.model.tet_vertices[t][j]]

        @ti.kernel
        def scatter_vec6_weight():
            for k in range(sim.active.counts[Count.ACTIVE]):
                t = sim.active.active_list[k]
                for j in ti.static(range(4)):
                    i = sim.model.tet_vertices[t][j]
                    sim.switcher.node_strain[i] += sim.state.tet_strain[t]
                    sim.switcher.node_weight[i] += 1.0

        fns = dict(element_forces=sim.forces.compute_kernel, recover_nodal_strain=sim.switcher.recover_nodal_strain,
                   scatter_vec3_atomic=scatter_vec3, write_per_tet_buffer=write_per_tet,
                   scatter_vec6_weight_atomic=scatter_vec6_weight)
        for fn in fns.values():
            fn()
    except Exception as error:   # the simulator's fields changed: skip
        return dict(failed=f"{type(error).__name__}: {error}")
    times = {k: [] for k in fns}
    for _ in range(cfg["kernel_repeat"]):
        for k, fn in fns.items():
            times[k].append(time_call(fn, 1))
    active = sim.stats()["active"]
    out = dict(count=count, tets=int(active), ms={k: 1e3 * float(np.median(v)) for k, v in times.items()})
    log("scatter probe: " + ", ".join(f"{k} {v:.2f} ms" for k, v in out["ms"].items()))
    return out


def precompute(cfg):
    """Cold (fresh cache folder) and cached precompute time of each scene file."""
    from sim.loading import load_scene, scene_files
    from sim.runner import prepare_body
    paths = scene_files()
    if cfg["precompute_scenes"] != "all":
        paths = [p for p in paths if os.path.basename(p) in cfg["precompute_scenes"]]
    rows = []
    for path in paths:
        name = os.path.basename(path)
        with tempfile.TemporaryDirectory(prefix="bench_cache_") as tmp:
            try:
                scene = load_scene(path)
                t0 = time.perf_counter()
                tree, _, cold = prepare_body(scene, SCENES_DIR, cache_dir=tmp, log=quiet)
                cold_total = time.perf_counter() - t0
                t0 = time.perf_counter()
                _, _, warm = prepare_body(scene, SCENES_DIR, cache_dir=tmp, log=quiet)
                warm_total = time.perf_counter() - t0
            except Exception as error:
                rows.append(dict(scene=name, failed=f"{type(error).__name__}: {error}"))
                log(f"precompute {name}: failed ({error})")
                continue
        rows.append(dict(scene=name, levels=int(tree.level_count), tets=[int(c) for c in tree.level_tet_count],
                         distinct_problems=int(getattr(cold, "distinct_problems", -1)),
                         cold_s=float(cold.seconds), cold_cache_hit=bool(cold.cache_hit),
                         cached_s=float(warm.seconds), cached_cache_hit=bool(warm.cache_hit),
                         cold_setup_total_s=cold_total, cached_setup_total_s=warm_total))
        log(f"precompute {name}: cold {cold.seconds:.2f} s, cached {warm.seconds:.3f} s "
            f"(set-up {cold_total:.2f} / {warm_total:.2f} s)")
    return rows


# ---------------------------------------------------------------- main
def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small sizes and few steps (a smoke test, ~2 min)")
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "metal"], default="cpu", help="Taichi backend")
    p.add_argument("--precision", choices=["f32", "f64"], default="f32", help="floating point of the fields")
    p.add_argument("--sections", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    p.add_argument("--out", help="output folder (default: bench/, or a temporary folder with --quick)")
    p.add_argument("--static-levels", type=int, help="uniform levels settled against beam theory "
                   "(default 3; 4 adds the 98304-tet level, several minutes more)")
    args = p.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        p.error(f"--sections: unknown {', '.join(bad)} (choose from {', '.join(SECTIONS)})")
    args.sections = sections
    return args


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    os.chdir(ROOT)
    cfg = dict(cases.QUICK if args.quick else cases.FULL)
    if args.static_levels:
        cfg["static_levels"] = args.static_levels
    out_dir = args.out or (os.path.join(tempfile.gettempdir(), "adaptive_fem_paper_quick") if args.quick else HERE)
    os.makedirs(out_dir, exist_ok=True)
    backend = init_taichi(args.arch, args.precision)
    results = dict(machine=machine_info(backend), config={k: v for k, v in cfg.items()}, sections=args.sections)
    log(f"benchmark ({cfg['name']}) on {backend['backend']} ({results['machine'].get('cpu_model', '')}, "
        f"{os.cpu_count()} cores); output {out_dir}")
    if "precompute" in args.sections:    # first: no precompute of this process has run yet
        results["precompute"] = precompute(cfg)
    if "static" in args.sections:
        results["static"] = static_deflection(cfg)
    if "dynamics" in args.sections:
        results["dynamics"] = []
        for big in (False, True):
            count = cfg["big_levels"] if big else cfg["base_levels"]
            for setting in (cfg["big_settings"] if big else ("small", "large")):
                results["dynamics"].append(dynamics_group(cfg, count, setting, big))
    if "overhead" in args.sections:
        results["overhead"] = overhead(cfg)
    if "scale" in args.sections:
        results["scale"] = scale(cfg)
        results["scatter_probe"] = scatter_probe(cfg)
    results["machine"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    results["wall_s"] = time.perf_counter() - T0
    results = to_jsonable(results)
    with open(os.path.join(out_dir, "paper.json"), "w") as handle:
        json.dump(results, handle, indent=1)
    import paper_report
    paper_report.write_markdown(results, os.path.join(out_dir, "paper.md"))
    paper_report.plots(results, out_dir)
    log(f"done in {results['wall_s']:.0f} s: {out_dir}/paper.json, paper.md and plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
