"""Adaptive quadratic elements against uniform runs of both orders, side by side (issue 15,
DESIGN.md 6.3, 8).

    .venv/bin/python bench/adaptive.py           full run, writes bench/adaptive.{json,md,png}
    .venv/bin/python bench/adaptive.py --quick   shorter windows, writes to a temporary folder
    .venv/bin/python bench/adaptive.py --report  tables and plot again from bench/adaptive.json

Settings: the stiff cantilever (E = 2e7 Pa, root strain 0.6 %) with the scene's 2 cubes across
the height at level 0 ("default"), and with one ("coarse_base"), where uniform quadratic level 0
is too coarse and adaptivity has to work.

Every run starts at rest, is damped near critically for the first bending mode (velocity
damping 2 omega_1, beam theory) and settles under gravity. Its tip: the tip probe's mean vertical
displacement averaged over the last fifth of the window. Reference: the converged static tip,
Richardson over uniform quadratic static solutions (tests/fem_reference.py, levels 0-3 for
coarse_base, 0-2 for default) at the observed rate. The settled StVK tip also contains the small geometric
nonlinearity; the finest uniform quadratic run shows how much.

Cost: wall time per simulated second over the window, the switching passes included, all runs
in this one process on this machine; switching share: time in the switching passes (marks,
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

SETTINGS_CELLS = {"default": (8, 2, 2), "coarse_base": (4, 1, 1)}
COUNT = 3                      # levels of every run
RECOVERY_TOLS = (0.2, 0.1, 0.05, 0.025)
# static_levels: uniform quadratic static solutions behind the converged tip (the default's
# level 3 would have 140k nodes: minutes in the sparse solver)
FULL = dict(name="full", window_periods=2.0, settings=("coarse_base", "default"),
            static_levels=dict(coarse_base=4, default=3))
QUICK = dict(name="quick", window_periods=0.3, settings=("coarse_base",), static_levels=dict(coarse_base=3))
SAMPLE_EVERY = 20              # steps between samples of the active counts
log = bench.log


def scene_for(setting, order, mode, level=None, recovery_tol="keep", max_level=None):
    theory = beam_theory(base_scene(), SETTINGS["small"]["E"])
    scene = variant(base_scene(), E=SETTINGS["small"]["E"], count=COUNT, mode=mode, uniform_level=level,
                    recovery_tol=recovery_tol, damping=2.0 * theory["omega1"])
    levels = dataclasses.replace(scene.levels, element=order, max_level=max_level)
    geometry = dataclasses.replace(scene.geometry, cells=SETTINGS_CELLS[setting])   # the same beam
    return dataclasses.replace(scene, levels=levels, geometry=geometry), theory


def runs_of(setting):
    """name -> scene: uniform linear and quadratic at every level, adaptive quadratic with the
    scene's own defaults and a sweep of the recovery tolerance, with max level 1 and 2."""
    out = {}
    for order in ("linear", "quadratic"):
        for level in range(COUNT):
            out[f"uniform {order} L{level}"] = scene_for(setting, order, "uniform", level)[0]
    defaults = base_scene().levels
    out[f"adaptive quadratic defaults (rt={defaults.recovery_tol:g})"] = scene_for(setting, "quadratic", "adaptive")[0]
    for max_level in (1, 2):
        for rt in RECOVERY_TOLS:
            out[f"adaptive quadratic rt={rt:g} max L{max_level}"] = scene_for(
                setting, "quadratic", "adaptive", recovery_tol=rt, max_level=max_level)[0]
    return out


def simulate(scene, window):
    """Steps one run over ``window`` simulated seconds; returns its measurements."""
    run = bench.make_run(scene)
    sim = run.sim
    tips, counts = [], []
    bench.sync()
    began = time.perf_counter()
    while run.time < window - 1e-12:
        run.step(window - run.time)
        if run.step_count % SAMPLE_EVERY == 0:
            counts.append(sim.active.level_active_count.to_numpy()[:COUNT].copy())
            if run.time >= 0.8 * window:
                tips.append(-run.probe_displacements()["tip"][1])
    bench.sync()
    wall = time.perf_counter() - began
    counts = np.array(counts, dtype=float)
    return dict(tip_m=float(np.mean(tips)), wall_s=wall, simulated_s=run.time, steps=run.step_count,
                wall_per_simulated_s=wall / run.time, switch_share=sim.switch_seconds / wall,
                mean_active_per_level=counts.mean(axis=0).tolist(), mean_active=float(counts.sum(axis=1).mean()),
                final_active_per_level=counts[-1].tolist())


def measure(setting, cfg):
    cells = SETTINGS_CELLS[setting]
    static = [r["tip_m"] for r in elements.static_tips("quadratic", cfg["static_levels"][setting], cells)]
    reference, rate = elements.richardson(static)
    theory = scene_for(setting, "quadratic", "uniform", 0)[1]
    window = cfg["window_periods"] * theory["period1"]
    rows = {}
    for name, scene in runs_of(setting).items():
        t0 = time.perf_counter()
        rows[name] = r = simulate(scene, window)
        r["tip_error"] = r["tip_m"] / reference - 1.0
        log(f"{setting} {name}: tip error {100 * r['tip_error']:+.2f} %, {r['wall_per_simulated_s']:.2f} s per "
            f"simulated s, mean active {r['mean_active']:.0f}, switching {100 * r['switch_share']:.1f} % "
            f"({time.perf_counter() - t0:.1f} s)")
    return dict(cells=cells, window_s=window, static_quadratic_tips_m=static, reference_tip_m=reference,
                richardson_rate=rate, runs=rows)


def cheapest(rows, prefix, target):
    """The cheapest run whose name starts with ``prefix`` within ``target`` tip error, or None."""
    ok = [(r["wall_per_simulated_s"], name) for name, r in rows.items()
          if name.startswith(prefix) and abs(r["tip_error"]) <= target]
    return min(ok)[1] if ok else None


def equal_accuracy(result, targets=(0.05, 0.02, 0.01, 0.005, 0.004)):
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
             "Tip error: the settled tip (mean over the last fifth of the window) against the converged static tip "
             "(Richardson over uniform quadratic levels). Cost: wall time per simulated second, switching passes "
             "included, all runs side by side in one process.", ""]
    for setting, res in result["settings"].items():
        lines += [f"## {setting}: {res['cells'][1]} cube(s) across the height at level 0", "",
                  f"Converged static tip {res['reference_tip_m'] * 1e3:.4f} mm (observed rate "
                  f"{res['richardson_rate']:.2f}); window {res['window_s']:.3f} s simulated.", "",
                  "| run | tip error | wall s / simulated s | mean active (L0, L1, L2) | switching share |",
                  "|---|---|---|---|---|"]
        for name, r in res["runs"].items():
            per = ", ".join(f"{n:.0f}" for n in r["mean_active_per_level"])
            lines.append(f"| {name} | {100 * r['tip_error']:+.2f} % | {r['wall_per_simulated_s']:.2f} | {per} | "
                         f"{100 * r['switch_share']:.1f} % |")
        lines.append("")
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
    fig, axes = plt.subplots(1, len(settings), figsize=(6.5 * len(settings), 5), squeeze=False)
    for ax, setting in zip(axes[0], settings):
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
        ax.set_xlabel("|tip error| against the converged static tip")
        ax.set_ylabel("wall time per simulated second (s)")
        ax.set_title(f"{setting} ({result['settings'][setting]['cells'][1]} cube(s) across at level 0)")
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
    result = dict(config=cfg, machine=bench.machine_info(backend), commit=elements.git_commit(),
                  command="python bench/adaptive.py" + (" --quick" if args.quick else ""), settings={})
    for setting in cfg["settings"]:
        result["settings"][setting] = measure(setting, cfg)
    result["equal_accuracy"] = equal_accuracy(result)
    with open(os.path.join(out_dir, "adaptive.json"), "w") as handle:
        json.dump(bench.to_jsonable(result), handle, indent=1)
    write_markdown(result, os.path.join(out_dir, "adaptive.md"))
    plot(result, os.path.join(out_dir, "adaptive.png"))
    log(f"wrote {out_dir}/adaptive.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
