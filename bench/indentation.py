"""Indentation: the force on a pressed sphere against what it costs, uniform and adaptive.

    .venv/bin/python bench/indentation.py           full run (about 13 min on 2 CPU cores), writes bench/indentation.*
    .venv/bin/python bench/indentation.py --quick   levels 0-1 and a short press, writes to a temporary folder

The scene is scenes/indentation.py as a quarter model: the block's x >= 0, z >= 0 quarter
(2 x 2 x 2 level-0 cubes of the scene's size) with symmetry planes x = 0 and z = 0
(Simulation.fixed_components; tests/test_contact.py shows a quarter gives the whole model's
force within 1 %). A quarter makes uniform quadratic level 3 affordable, and with it a reference.

Measured per run: the sphere's force during the hold at full depth (t in HOLD_WINDOW, the mean of
the frames' mean forces, times 4 for the whole block), and the wall time of the stepping per
simulated second, from the first frame to the end of the window (compilation excluded: bench/common.py
make_run warms every kernel up first). The press is slow (0.8 s against the block's first period
of about 0.03 s) and damped, so the force in the hold is the quasi-static one.

Reference: Richardson extrapolation over uniform quadratic levels 1, 2 and 3 with the observed
rate. Hertz does not apply at this depth (d/R = 0.4, a block 3.3 sphere radii wide and glued at
its base) and is checked in the small-strain range by tests/test_contact.py.
Outputs: indentation.json (all numbers), indentation.md (table), indentation.png (plot).
"""
import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
from cases import ROOT, SCENES_DIR  # noqa: E402  (puts ROOT on sys.path)
import common as bench  # noqa: E402  (bench/common.py: make_run, machine_info, to_jsonable, log)
from sim.backend import init_taichi  # noqa: E402

INDENTATION = os.path.join(SCENES_DIR, "indentation.py")
# force errors for the equal-accuracy comparison; at 1 % the reference (uniform quadratic L3) resolves
# about 0.6 % (its last level's change), which the table says
TARGETS = (0.10, 0.05, 0.02, 0.01)
FULL = dict(name="full", levels=4, adaptive_counts=(3, 4), hold_window=(0.9, 1.0))
QUICK = dict(name="quick", levels=2, adaptive_counts=(2,), hold_window=(0.3, 0.35))
log = bench.log


def quarter_scene(element, mode, count, uniform_level=None):
    """scenes/indentation.py cut to its x >= 0, z >= 0 quarter, held normal to both cuts."""
    from sim.loading import load_scene
    scene = load_scene(INDENTATION)
    width, depth = scene.geometry.size[0], scene.geometry.size[1]
    cells = scene.geometry.cells
    geometry = dataclasses.replace(scene.geometry, cells=(cells[0] // 2, cells[1], cells[2] // 2),
                                   size=(width / 2, depth, width / 2), origin=(0.0, -depth, 0.0))
    held = ((lambda X: X[:, 0] <= 1e-9, "x"), (lambda X: X[:, 2] <= 1e-9, "z"))
    simulation = dataclasses.replace(scene.simulation, fixed_components=held)
    levels = dataclasses.replace(scene.levels, element=element, mode=mode, count=count, uniform_level=uniform_level)
    label = f"uniform {element} L{uniform_level}" if mode == "uniform" else f"adaptive {element} ({count} levels)"
    return dataclasses.replace(scene, geometry=geometry, simulation=simulation, levels=levels, probes={}), label


def press(scene, label, window):
    """Runs the press to the end of ``window`` (s): the hold's force and the cost."""
    run = bench.make_run(scene)
    frame_time = scene.simulation.frame_time
    frames = int(math.ceil(window[1] / frame_time - 1e-9))
    forces, wall, steps, finest_active = [], 0.0, 0, []
    for _ in range(frames):
        stats = run.advance_frame()
        wall += stats.step_seconds * stats.steps
        steps += stats.steps
        if stats.time >= window[0] - 1e-9:
            forces.append(4.0 * stats.collider_forces["tool"][1])
        finest_active.append(stats.active_per_level)
    force = float(np.mean(forces))
    per_level = np.asarray(finest_active)
    row = dict(run=label, element=scene.levels.element, mode=scene.levels.mode, count=scene.levels.count,
               uniform_level=scene.levels.uniform_level, force=force, force_spread=float(np.ptp(forces)),
               simulated_s=float(run.time), steps=steps, wall_s=wall, wall_per_simulated_s=wall / float(run.time),
               median_step_ms=1e3 * wall / max(steps, 1), dt=run.current_dt(),
               active_tets_at_hold=[int(n) for n in per_level[-1]], most_active_tets=int(per_level.sum(axis=1).max()))
    log(f"  {label:32s} force {force:8.2f} N   {row['wall_per_simulated_s']:8.2f} s per simulated s   "
        f"{steps} steps, active at hold {row['active_tets_at_hold']}")
    return row


def richardson(forces):
    """Converged force from the three finest levels (h halving) with the observed rate, or the
    finest level's where they do not converge monotonically; uncertainty: the last change."""
    f1, f2, f3 = forces[-3:]
    uncertainty = abs(f3 - f2)
    if (f1 - f2) * (f2 - f3) <= 0:
        return dict(force=f3, rate=None, correction=0.0, uncertainty=uncertainty)
    converged, rate = bench.richardson(forces)
    return dict(force=converged, rate=rate, correction=converged - f3, uncertainty=uncertainty)


def equal_accuracy(rows, reference):
    """The cheapest run of each kind within each target, and the adaptive run's speed-up."""
    kinds = {"uniform linear": lambda r: r["mode"] == "uniform" and r["element"] == "linear",
             "uniform quadratic": lambda r: r["mode"] == "uniform" and r["element"] == "quadratic",
             "adaptive": lambda r: r["mode"] == "adaptive"}
    out = []
    for target in TARGETS:
        entry = dict(target_error=target)
        for kind, select in kinds.items():
            best = bench.cheapest_within([r for r in rows if select(r)], target, error=lambda r: r["force"] / reference - 1,
                                         cost=lambda r: r["wall_per_simulated_s"])
            entry[kind] = best["run"] if best else None
        cost = {r["run"]: r["wall_per_simulated_s"] for r in rows}
        uniform = [entry[k] for k in ("uniform linear", "uniform quadratic") if entry[k]]
        best_uniform = min(uniform, key=cost.get) if uniform else None
        entry["best_uniform"] = best_uniform
        entry["speedup_vs_best_uniform"] = (cost[best_uniform] / cost[entry["adaptive"]]
                                            if best_uniform and entry["adaptive"] else None)
        out.append(entry)
    return out


def reference_line(results):
    ref, levels = results["reference"], results["reference_levels"]
    spread = f"{100 * ref['uncertainty'] / ref['force']:.2f} %"
    if ref["rate"] is None and len(levels) < 3:   # --quick
        return (f"Reference: {ref['force']:.2f} N, uniform quadratic level {levels[-1]}, the finer of two levels "
                f"(too few for Richardson extrapolation); their difference, {spread}, bounds what it resolves.")
    if ref["rate"] is None:
        return (f"Reference: {ref['force']:.2f} N, uniform quadratic level {levels[-1]}. Levels {levels} do not "
                f"converge monotonically, so no Richardson extrapolation; the last level's change, {spread}, "
                "bounds what the reference resolves.")
    return (f"Reference: {ref['force']:.2f} N, Richardson over uniform quadratic levels {levels} (observed rate "
            f"{ref['rate']:.2f}, extrapolation {ref['correction']:+.2f} N from the finest; last change {spread}).")


def write_markdown(results, path):
    ref = results["reference"]
    lines = [f"# Indentation: force at full depth against cost ({results['config']['name']} run)", "",
             f"Machine: {results['machine'].get('cpu_model', '?')}, {results['machine'].get('backend', '?')}. "
             f"Written by `bench/indentation.py`; the quarter model of `scenes/indentation.py`, forces x 4.", "",
             reference_line(results), "",
             "| run | force at full depth, N | error | wall s per simulated s | steps | median step, ms | active tets at hold (per level) |",
             "|---|---|---|---|---|---|---|"]
    for r in results["runs"]:
        lines.append(f"| {r['run']} | {r['force']:.2f} | {100 * (r['force'] / ref['force'] - 1):+.2f} % | "
                     f"{r['wall_per_simulated_s']:.2f} | {r['steps']} | {r['median_step_ms']:.3f} | "
                     f"{r['active_tets_at_hold']} |")
    lines += ["", "Cheapest run within each error of the reference (wall time per simulated second):", "",
              "| target | uniform linear | uniform quadratic | adaptive | adaptive speed-up vs best uniform |",
              "|---|---|---|---|---|"]
    for e in results["equal_accuracy"]:
        speed = f"{e['speedup_vs_best_uniform']:.2f}x" if e["speedup_vs_best_uniform"] else "-"
        lines.append(f"| {100 * e['target_error']:.0f} % | {e['uniform linear'] or '-'} | "
                     f"{e['uniform quadratic'] or '-'} | {e['adaptive'] or '-'} | {speed} |")
    with open(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ref = results["reference"]["force"]
    floor = 100 * results["reference"]["uncertainty"] / ref   # errors below this are not resolved
    runs = [r for r in results["runs"] if abs(r["force"] / ref - 1) > 1e-12]   # the reference itself has none
    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    ax.axhspan(1e-3, floor, color="grey", alpha=0.15, label=f"below the reference's resolution ({floor:.2f} %)")
    styles = {("uniform", "linear"): ("o-", "tab:blue", "uniform linear"),
              ("uniform", "quadratic"): ("s-", "tab:orange", "uniform quadratic")}
    for (mode, element), (marker, color, label) in styles.items():
        rows = [r for r in runs if r["mode"] == mode and r["element"] == element]
        ax.plot([r["wall_per_simulated_s"] for r in rows], [100 * abs(r["force"] / ref - 1) for r in rows],
                marker, color=color, label=label)
        for r in rows:
            ax.annotate(f"L{r['uniform_level']}", (r["wall_per_simulated_s"], 100 * abs(r["force"] / ref - 1)),
                        textcoords="offset points", xytext=(4, 4), fontsize=8, color=color)
    for r in (r for r in runs if r["mode"] == "adaptive"):
        ax.plot([r["wall_per_simulated_s"]], [100 * abs(r["force"] / ref - 1)], "*", color="tab:green",
                markersize=13, label=r["run"])
        ax.annotate(f"{r['count']} levels", (r["wall_per_simulated_s"], 100 * abs(r["force"] / ref - 1)),
                    textcoords="offset points", xytext=(6, -10), fontsize=8, color="tab:green")
    ax.axhline(5.0, color="grey", lw=0.8, ls="--")
    for r in results["runs"]:
        if abs(r["force"] / ref - 1) <= 1e-12:   # the reference run: its cost, as a line
            ax.axvline(r["wall_per_simulated_s"], color="tab:orange", lw=0.8, ls=":",
                       label=f"reference: {r['run']}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(0.5 * min([floor] + [100 * abs(r["force"] / ref - 1) for r in runs]), None)
    ax.set_xlabel("wall time per simulated second, s (2 CPU cores)")
    ax.set_ylabel("|force error| against the reference, %")
    ax.set_title("Sphere pressed 6 cm into a foam block: accuracy against cost")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="levels 0-1 and a short press, to a temporary folder")
    parser.add_argument("--out", help="output folder (default: bench/, or a temporary one with --quick)")
    parser.add_argument("--arch", default="cpu")
    parser.add_argument("--replot", action="store_true", help="recompute the comparison and rewrite the table and plot from indentation.json")
    args = parser.parse_args(argv)
    if args.replot:
        folder = args.out or HERE
        with open(os.path.join(folder, "indentation.json")) as handle:
            results = json.load(handle)
        results["equal_accuracy"] = equal_accuracy(results["runs"], results["reference"]["force"])   # TARGETS as now
        bench.write_results(folder, "indentation", results, write_markdown, plot)
        return 0
    cfg = QUICK if args.quick else FULL
    out_dir = args.out or (os.path.join(tempfile.gettempdir(), "adaptive_fem_indentation_quick") if args.quick else HERE)
    os.makedirs(out_dir, exist_ok=True)
    backend = init_taichi(args.arch, "f32")
    start = time.perf_counter()
    log(f"indentation benchmark ({cfg['name']}), output {out_dir}")
    rows = []
    for element in ("linear", "quadratic"):
        for level in range(cfg["levels"]):
            rows.append(press(*quarter_scene(element, "uniform", cfg["levels"], level), cfg["hold_window"]))
    for count in cfg["adaptive_counts"]:
        rows.append(press(*quarter_scene("quadratic", "adaptive", count), cfg["hold_window"]))
    quadratic = [r["force"] for r in rows if r["mode"] == "uniform" and r["element"] == "quadratic"]
    reference = (richardson(quadratic) if len(quadratic) >= 3 else   # --quick: two levels
                 dict(force=quadratic[-1], rate=None, correction=0.0, uncertainty=abs(quadratic[-1] - quadratic[0])))
    results = dict(machine=bench.machine_info(backend), config=cfg,
                   git=bench.git_commit(own_files=("bench/indentation.",)), command=" ".join(sys.argv),
                   reference=reference, reference_levels=list(range(max(0, cfg["levels"] - 3), cfg["levels"])),
                   runs=rows, equal_accuracy=equal_accuracy(rows, reference["force"]),
                   wall_s=time.perf_counter() - start)
    results = bench.write_results(out_dir, "indentation", results, write_markdown, plot)
    log(f"done in {results['wall_s']:.0f} s: {out_dir}/indentation.json, .md and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
