"""Adaptive quadratic elements against uniform runs of both orders, side by side (issue 15,
DESIGN.md 6.3, 8).

    .venv/bin/python bench/adaptive.py           full run, writes bench/adaptive.{json,md,png}
    .venv/bin/python bench/adaptive.py --quick   shorter windows, writes to a temporary folder
    .venv/bin/python bench/adaptive.py --report  tables and plot again from bench/adaptive.json

Settings (issue 16's names): "small", the stiff cantilever (E = 2e7 Pa, root strain 0.6 %) with
the scene's 2 cubes across the height at level 0; "small_coarse_base", the same beam with one
cube across, where uniform quadratic level 0 is too coarse and adaptivity has to work; "large"
and "large_coarse_base", the soft beam (E = 5e5 Pa, root strain 24 %) on the same two meshes.

Every run starts at rest, is damped near critically for the first bending mode (velocity
damping 2 omega_1, beam theory) and settles under gravity. Its tip: the tip probe's mean vertical
displacement averaged over the last fifth of the window. Reference of the small settings: the
converged static tip, Richardson over uniform quadratic static solutions (tests/fem_reference.py,
levels 0-3 for small_coarse_base, 0-2 for small) at the observed rate; the settled StVK tip also
contains the small geometric nonlinearity, and the finest uniform quadratic run shows how much.
Reference of the large settings, where the linear static answer does not hold: Richardson over
the "large" setting's settled uniform quadratic runs, levels 0-2.

Cost: wall time per simulated second over the window, the switching passes included, the
reading of the samples not, all runs in this one process on this machine; switching share: time in the switching passes (marks,
apply, rebuild, momentum restore) over the total. Mean active elements per level over the window.
"""
import argparse
import dataclasses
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
import elements  # noqa: E402  (static_tips, richardson, git_commit)
import run as bench  # noqa: E402  (make_run, machine_info, to_jsonable, log)
from sim.backend import init_taichi  # noqa: E402

# setting -> (material setting of bench/cases.py, level-0 cubes along x, y, z of the same beam)
SETTINGS_BENCH = {"small": ("small", (8, 2, 2)), "small_coarse_base": ("small", (4, 1, 1)),
                  "large": ("large", (8, 2, 2)), "large_coarse_base": ("large", (4, 1, 1))}
COUNT = 3                      # levels of every run
RECOVERY_TOLS = (0.2, 0.1, 0.05)
# static_levels: uniform quadratic static solutions behind the converged tip (the default's
# level 3 would have 140k nodes: minutes in the sparse solver). The large settings have no
# linear static reference (24 % strain): their reference is Richardson over the "large"
# setting's settled uniform quadratic runs, levels 0-2, which therefore runs first.
FULL = dict(name="full", window_periods=2.0, overhead_blocks=9, overhead_steps=2000, real_time_frames=30,
            settings=("small_coarse_base", "small", "large", "large_coarse_base"),
            static_levels=dict(small_coarse_base=4, small=3))
QUICK = dict(name="quick", window_periods=0.3, overhead_blocks=3, overhead_steps=200, real_time_frames=3, settings=("small_coarse_base",), static_levels=dict(small_coarse_base=3))
SAMPLES = 200                  # samples of the tip and the active counts per window
log = bench.log


def scene_for(setting, order, mode, level=None, recovery_tol="keep", max_level=None):
    material, cells = SETTINGS_BENCH[setting]
    theory = beam_theory(base_scene(), SETTINGS[material]["E"])
    scene = variant(base_scene(), E=SETTINGS[material]["E"], count=COUNT, mode=mode, uniform_level=level,
                    recovery_tol=recovery_tol, damping=2.0 * theory["omega1"])
    levels = dataclasses.replace(scene.levels, element=order, max_level=max_level)
    geometry = dataclasses.replace(scene.geometry, cells=cells)   # the same beam
    return dataclasses.replace(scene, levels=levels, geometry=geometry), theory


def runs_of(setting):
    """name -> scene: uniform linear and quadratic at every level, adaptive quadratic with the
    scene's own defaults (labelled from the scene's values) and a sweep of the recovery
    tolerance with max level 1 and 2 (the sweep's copy of the defaults left out)."""
    out = {}
    for order in ("linear", "quadratic"):
        for level in range(COUNT):
            out[f"uniform {order} L{level}"] = scene_for(setting, order, "uniform", level)[0]
    defaults = base_scene().levels
    default_max = COUNT - 1 if defaults.max_level is None else defaults.max_level
    out[f"adaptive quadratic defaults (rt={defaults.recovery_tol:g}, max L{default_max})"] = \
        scene_for(setting, "quadratic", "adaptive")[0]
    for max_level in (1, 2):
        for rt in RECOVERY_TOLS:
            if (rt, max_level) != (defaults.recovery_tol, default_max):
                out[f"adaptive quadratic rt={rt:g} max L{max_level}"] = scene_for(
                    setting, "quadratic", "adaptive", recovery_tol=rt, max_level=max_level)[0]
    return out


def simulate(scene, window):
    """Steps one run over ``window`` simulated seconds; returns its measurements. The wall
    clock runs only while the body steps, not while the samples are read."""
    run = bench.make_run(scene)
    sim = run.sim
    tips, counts = [], []
    wall = 0.0
    for k in range(1, SAMPLES + 1):
        bench.sync()
        began = time.perf_counter()
        run.advance_to(window * k / SAMPLES)
        bench.sync()
        wall += time.perf_counter() - began
        counts.append(sim.active.level_active_count.to_numpy()[:COUNT].copy())
        if run.time >= 0.8 * window - 1e-12:
            tips.append(-run.probe_displacements()["tip"][1])
    counts = np.array(counts, dtype=float)
    return dict(tip_m=float(np.mean(tips)), wall_s=wall, simulated_s=run.time, steps=run.step_count,
                wall_per_simulated_s=wall / run.time, switch_share=sim.switch_seconds / wall,
                mean_active_per_level=counts.mean(axis=0).tolist(), mean_active=float(counts.sum(axis=1).mean()),
                final_active_per_level=counts[-1].tolist())


def measure(setting, cfg, large_reference=None):
    """One setting's runs. The small settings' reference is the converged static tip; the large
    ones' is ``large_reference`` (from the "large" setting's own uniform quadratic runs when None)."""
    material, cells = SETTINGS_BENCH[setting]
    theory = scene_for(setting, "quadratic", "uniform", 0)[1]
    window = cfg["window_periods"] * theory["period1"]
    rows = {}
    for name, scene in runs_of(setting).items():
        t0 = time.perf_counter()
        rows[name] = r = simulate(scene, window)
        log(f"{setting} {name}: tip {1e3 * r['tip_m']:.4f} mm, {r['wall_per_simulated_s']:.2f} s per "
            f"simulated s, mean active {r['mean_active']:.0f}, switching {100 * r['switch_share']:.1f} % "
            f"({time.perf_counter() - t0:.1f} s)")
    out = dict(cells=cells, material=material, E=SETTINGS[material]["E"], window_s=window, runs=rows)
    if material == "small":
        static = [r["tip_m"] for r in elements.static_tips("quadratic", cfg["static_levels"][setting], cells)]
        reference, rate = elements.richardson(static)
        out.update(reference_kind="converged static tip (Richardson over uniform quadratic static solutions)",
                   static_quadratic_tips_m=static)
    elif large_reference is None:
        dynamic = [rows[f"uniform quadratic L{L}"]["tip_m"] for L in range(COUNT)]
        monotone = (dynamic[1] - dynamic[0]) * (dynamic[2] - dynamic[1]) > 0
        # not converging monotonically (no observed rate): the clamped edges' cap, 2
        reference, rate = elements.richardson(dynamic, None if monotone else 2.0)
        out.update(reference_kind="Richardson over this setting's settled uniform quadratic runs L0-L2",
                   dynamic_quadratic_tips_m=dynamic)
    else:
        reference, rate = large_reference
        out.update(reference_kind="the large setting's reference (the same beam)")
    out.update(reference_tip_m=reference, richardson_rate=rate)
    for r in rows.values():
        r["tip_error"] = r["tip_m"] / reference - 1.0
    for name, r in rows.items():
        log(f"{setting} {name}: tip error {100 * r['tip_error']:+.2f} %")
    return out


def fixed_costs(cfg):
    """The fixed cost of a step: the median wall time per step of the smallest body (one cube,
    6 quadratic tets, no switching) on the serial path (several steps a launch) and on the
    parallel one (a launch a step); and the real-time factor of the default cantilever scene as
    shipped (simulated seconds per wall second, no renderer, the first ``real_time_frames``)."""
    from sim.loading import load_scene
    scene = dataclasses.replace(base_scene(), levels=dataclasses.replace(
        base_scene().levels, element="quadratic", count=1, mode="uniform", uniform_level=0))
    scene = dataclasses.replace(scene, probes={}, geometry=dataclasses.replace(
        scene.geometry, cells=(1, 1, 1), size=(0.125, 0.125, 0.125)))
    run = bench.make_run(scene)
    default_max = run.sim.serial_max_active
    default_path = "serial" if default_max > 0 else "parallel"
    out = {}
    for path, serial_max in (("serial", 10 ** 9), ("parallel", 0)):
        run.sim.serial_max_active = serial_max
        dt = run.current_dt()
        run.advance_to(run.time + 10 * dt)   # compiles this path's kernel
        per_step = []
        for _ in range(cfg["overhead_blocks"]):
            steps = cfg["overhead_steps"]
            bench.sync()
            began = time.perf_counter()
            run.advance_to(run.time + steps * dt)
            bench.sync()
            per_step.append((time.perf_counter() - began) / steps)
        out[f"step_overhead_ms_{path}"] = 1e3 * float(np.median(per_step))
    run.sim.serial_max_active = default_max
    out["step_overhead_ms"] = out[f"step_overhead_ms_{default_path}"]   # what a run here takes
    cantilever = load_scene(os.path.join(bench.SCENES_DIR, "cantilever.py"))
    run = bench.make_run(cantilever)
    frames = cfg["real_time_frames"]
    bench.sync()
    began = time.perf_counter()
    for _ in range(frames):
        run.advance_frame()
    bench.sync()
    wall = time.perf_counter() - began
    out["real_time_factor"] = {"cantilever.py": run.time / wall}
    out["real_time_frames"] = frames
    log(f"step overhead {out['step_overhead_ms_serial']:.4f} ms serial, {out['step_overhead_ms_parallel']:.4f} ms "
        f"parallel; default cantilever {out['real_time_factor']['cantilever.py']:.3f} simulated s per wall s")
    return out


def cheapest(rows, prefix, target):
    """The cheapest run whose name starts with ``prefix`` within ``target`` tip error, or None."""
    ok = [(r["wall_per_simulated_s"], name) for name, r in rows.items()
          if name.startswith(prefix) and abs(r["tip_error"]) <= target]
    return min(ok)[1] if ok else None


def equal_accuracy(result, targets=(0.1, 0.05, 0.02, 0.01, 0.005)):
    out = []
    for setting, res in result["settings"].items():
        rows = res["runs"]
        for target in targets:
            best = {kind: cheapest(rows, f"{kind} ", target) for kind in ("uniform linear", "uniform quadratic",
                                                                          "adaptive quadratic")}
            cost = {kind: rows[name]["wall_per_simulated_s"] if name else None for kind, name in best.items()}
            ad = cost["adaptive quadratic"]
            out.append(dict(setting=setting, target_error=target, **{k.replace(" ", "_"): v for k, v in best.items()},
                            speedup_vs_linear=(cost["uniform linear"] / ad) if ad and cost["uniform linear"] else None,
                            speedup_vs_uniform_quadratic=(cost["uniform quadratic"] / ad)
                            if ad and cost["uniform quadratic"] else None))
    return out


def write_markdown(result, path):
    lines = ["# Adaptive quadratic elements against uniform runs (bench/adaptive.py)", "",
             f"Machine: {result['machine'].get('cpu_model', '?')}, {result['machine']['cpu_count']} cores, "
             f"Taichi on {result['machine']['backend']}, {result['machine']['precision']}; commit "
             f"{result['commit']['commit'][:10]}; "
             f"command `{result['command']}`.", "",
             "Tip error: the settled tip (mean over the last fifth of the window) against the setting's reference "
             "(small: the converged static tip; large, 24 % root strain where the linear static answer does not "
             "hold: Richardson over the settled uniform quadratic runs). Cost: wall time per simulated second, "
             "switching passes included, all runs side by side in one process.", ""]
    for setting, res in result["settings"].items():
        lines += [f"## {setting}: E = {res['E']:g} Pa, {res['cells'][1]} cube(s) across the height at level 0", "",
                  f"Reference tip {res['reference_tip_m'] * 1e3:.4f} mm: {res['reference_kind']}, observed rate "
                  f"{res['richardson_rate']:.2f}; window {res['window_s']:.3f} s simulated.", "",
                  "| run | tip error | wall s / simulated s | mean active (L0, L1, L2) | switching share |",
                  "|---|---|---|---|---|"]
        for name, r in res["runs"].items():
            per = ", ".join(f"{n:.0f}" for n in r["mean_active_per_level"])
            lines.append(f"| {name} | {100 * r['tip_error']:+.2f} % | {r['wall_per_simulated_s']:.2f} | {per} | "
                         f"{100 * r['switch_share']:.1f} % |")
        lines.append("")
    if "fixed_costs" in result:
        fc = result["fixed_costs"]
        lines += ["## Fixed costs", "",
                  f"One step of the smallest body (one cube, 6 quadratic tets): {fc['step_overhead_ms_serial']:.4f} ms "
                  f"on the serial path (several steps a launch, the CPU default up to "
                  f"{result.get('serial_max_active', '?')} active tets), {fc['step_overhead_ms_parallel']:.4f} ms with a "
                  f"launch a step. The default cantilever scene as shipped runs at "
                  f"{fc['real_time_factor']['cantilever.py']:.3f} simulated seconds per wall second (first "
                  f"{fc['real_time_frames']} frames, no renderer).", ""]
    lines += ["## Equal accuracy", "", "| setting | target | best uniform linear | best uniform quadratic | "
              "best adaptive | speed-up vs linear | vs uniform quadratic |", "|---|---|---|---|---|---|---|"]
    for row in result["equal_accuracy"]:
        def fmt(v):
            return "-" if v is None else f"{v:.2f}x"
        lines.append(f"| {row['setting']} | {100 * row['target_error']:g} % | {row['uniform_linear'] or '-'} | "
                     f"{row['uniform_quadratic'] or '-'} | {row['adaptive_quadratic'] or '-'} | "
                     f"{fmt(row['speedup_vs_linear'])} | {fmt(row['speedup_vs_uniform_quadratic'])} |")
    with open(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")


def plot(result, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    settings = list(result["settings"])
    columns = min(2, len(settings))
    rows_of_axes = (len(settings) + columns - 1) // columns
    fig, axes = plt.subplots(rows_of_axes, columns, figsize=(6.5 * columns, 5 * rows_of_axes), squeeze=False)
    for ax, setting in zip(axes.ravel(), settings):
        rows = result["settings"][setting]["runs"]
        for kind, style in (("uniform linear", "s-"), ("uniform quadratic", "o-"), ("adaptive quadratic", "^")):
            names = [n for n in rows if n.startswith(kind)]
            x = [max(abs(rows[n]["tip_error"]), 1e-4) for n in names]
            y = [rows[n]["wall_per_simulated_s"] for n in names]
            ax.plot(x, y, style, label=kind)
            for n, xi, yi in zip(names, x, y):
                ax.annotate(n.replace(kind, "").strip(), (xi, yi), fontsize=6, alpha=0.7)
        ax.axvline(0.02, color="0.6", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("|tip error| against the reference")
        ax.set_ylabel("wall time per simulated second (s)")
        ax.set_title(f"{setting} (E {result['settings'][setting]['E']:g} Pa, "
                     f"{result['settings'][setting]['cells'][1]} cube(s) across at level 0)", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short windows, output to a temporary folder")
    parser.add_argument("--report", action="store_true", help="rewrite adaptive.md and .png from adaptive.json")
    args = parser.parse_args(argv)
    if args.report:
        with open(os.path.join(HERE, "adaptive.json")) as handle:
            result = json.load(handle)
        result["equal_accuracy"] = equal_accuracy(result)
        with open(os.path.join(HERE, "adaptive.json"), "w") as handle:
            json.dump(result, handle, indent=1)
        write_markdown(result, os.path.join(HERE, "adaptive.md"))
        plot(result, os.path.join(HERE, "adaptive.png"))
        return 0
    cfg = QUICK if args.quick else FULL
    out_dir = tempfile.mkdtemp(prefix="bench-adaptive-") if args.quick else HERE
    backend = init_taichi("cpu", "f32")
    from sim.simulator import SERIAL_MAX_ACTIVE
    result = dict(config=cfg, machine=bench.machine_info(backend), commit=elements.git_commit(),
                  serial_max_active=SERIAL_MAX_ACTIVE,
                  command="python bench/adaptive.py" + (" --quick" if args.quick else ""), settings={})
    result["fixed_costs"] = fixed_costs(cfg)
    large_reference = None
    for setting in cfg["settings"]:
        result["settings"][setting] = res = measure(setting, cfg, large_reference)
        if setting == "large":
            large_reference = (res["reference_tip_m"], res["richardson_rate"])
    result["equal_accuracy"] = equal_accuracy(result)
    with open(os.path.join(out_dir, "adaptive.json"), "w") as handle:
        json.dump(bench.to_jsonable(result), handle, indent=1)
    write_markdown(result, os.path.join(out_dir, "adaptive.md"))
    plot(result, os.path.join(out_dir, "adaptive.png"))
    log(f"wrote {out_dir}/adaptive.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
