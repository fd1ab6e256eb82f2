"""Linear against quadratic tetrahedra on the stiff cantilever, side by side (docs/method.md).

    .venv/bin/python bench/elements.py           full run (about 5 min on 2 CPU cores), writes bench/elements.*
    .venv/bin/python bench/elements.py --quick   fewer levels and steps, writes to a temporary folder

1. Static accuracy: the tip deflection (mean vertical displacement of the free end face's nodes)
   under self weight, uniform levels of both orders, from the independent small-strain solver
   reference/fem.py on exactly the project's mesh with the project's lumped gravity load
   (tests/test_quadratic.py shows the project's own forces balance that solution to 1e-3 of the
   load). Converged value: Richardson over the quadratic levels with the observed rate.
2. Cost per step: median wall time of run.step() in interleaved blocks after warm-up, the stable
   dt of each level, so wall time per simulated second; element and quadrature-point updates/s.
3. Equal accuracy: the cheapest uniform run of each order reaching a static error, and the ratio
   of their wall time per simulated second (linear / quadratic).
Outputs: elements.json (all numbers), elements.md (tables), elements.png.
"""
import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
from cases import DENSITY, GRAVITY, ROOT, SETTINGS, base_scene, variant  # noqa: E402  (puts ROOT on sys.path)
import common as bench  # noqa: E402  (bench/common.py: make_run, machine_info, quartiles, to_jsonable, log)
from sim.backend import init_taichi  # noqa: E402

ORDERS = ("linear", "quadratic")
TARGETS = (0.10, 0.05, 0.02, 0.01)   # static tip errors for the equal-accuracy comparison
FULL = dict(name="full", static_levels=dict(linear=4, quadratic=3), timed_levels=dict(linear=4, quadratic=3),
            blocks=31, block_seconds=0.25, warmup_steps=60)
QUICK = dict(name="quick", static_levels=dict(linear=3, quadratic=3), timed_levels=dict(linear=2, quadratic=2),
             blocks=4, block_seconds=0.05, warmup_steps=20)
log = bench.log


def scene_for(order, level, count, cells=None):
    """The stiff cantilever (E of SETTINGS['small']) in uniform mode at ``level`` of ``count``
    levels; cells: level-0 cubes along (x, y, z) of the same beam, None: the scene's 8 x 2 x 2."""
    scene = variant(base_scene(), E=SETTINGS["small"]["E"], count=count, mode="uniform", uniform_level=level)
    if cells is not None:
        scene = dataclasses.replace(scene, geometry=dataclasses.replace(scene.geometry, cells=tuple(cells)))
    return dataclasses.replace(scene, levels=dataclasses.replace(scene.levels, element=order))


# ---------------------------------------------------------------- statics
def static_tips(order, count, cells=None):
    """Static tip deflection (m, positive down) of each uniform level 0..count-1, one tree."""
    from hierarchy.tree import build_hierarchy
    from sim.body import level0_mesh
    from sim.elements.shape import HRZ_MASS_FRACTIONS
    from sim.scene import fixed_mask
    from reference.fem import static_displacement
    scene = scene_for(order, 0, count, cells)
    quadratic = order == "quadratic"
    vertices, tets, _, _ = level0_mesh(scene.geometry)
    tree = build_hierarchy(vertices, tets, count, quadratic=quadratic)
    X = tree.vertex_rest
    fixed = fixed_mask(scene, X)
    end = X[:, 0] >= scene.geometry.size[0] - 1e-9
    rows = []
    for level in range(count):
        t0 = time.perf_counter()
        in_level = tree.tet_level == level
        nodes = tree.tet_nodes[in_level] if quadratic else tree.tet_vertices[in_level]
        fractions = HRZ_MASS_FRACTIONS if quadratic else np.full(4, 0.25)
        load = np.zeros_like(X)   # the project's lumped gravity, N
        np.add.at(load[:, 1], nodes, -GRAVITY * DENSITY * tree.tet_rest_volume[in_level, None] * fractions)
        u = static_displacement(X, tree.tet_vertices[in_level], scene.material.C, load, fixed,
                                order=2 if quadratic else 1, edge_nodes=nodes[:, 4:] if quadratic else None)
        face = np.intersect1d(np.flatnonzero(end), nodes)
        probe = np.flatnonzero(end[:tree.level_vertex_start[1]])   # the scene's "tip" probe: level-0 vertices
        rows.append(dict(order=order, level=level, elements=int(in_level.sum()), nodes=int(len(np.unique(nodes))),
                         cubes_across_height=int(scene.geometry.cells[1] * 2 ** level),
                         tip_m=float(-u[face, 1].mean()), tip_probe_m=float(-u[probe, 1].mean()),
                         face_nodes=int(len(face)), solve_s=time.perf_counter() - t0))
        log(f"static {order} L{level}: tip {rows[-1]['tip_m'] * 1e3:.4f} mm ({rows[-1]['nodes']} nodes, "
            f"{rows[-1]['solve_s']:.1f} s)")
    return rows


def converged(static):
    """The converged static tip: Richardson over the quadratic levels at their observed rate.
    Its spread: the extrapolations at rate 2 (the clamped edges' cap) from each pair of levels;
    the linear levels' own extrapolation is an independent but pre-asymptotic check (locking)."""
    quad = [r["tip_m"] for r in static["quadratic"]]
    lin = [r["tip_m"] for r in static["linear"]]
    value, rate = bench.richardson(quad)
    pairs = {f"quadratic L{L - 1}-L{L} at rate 2": bench.richardson(quad[:L + 1], 2.0)[0] for L in range(1, len(quad))}
    out = dict(tip_m=value, quadratic_rate=rate, pairs_m=pairs,
               spread_rel={k: v / value - 1.0 for k, v in pairs.items()})
    out["max_spread_rel"] = max(abs(v) for v in out["spread_rel"].values())
    if len(lin) >= 3:
        tip, linear_rate = bench.richardson(lin)
        out["linear_check"] = dict(levels=f"L{len(lin) - 3}-L{len(lin) - 1}", tip_m=tip, rate=linear_rate,
                                   rel=tip / value - 1.0)
    return out


# ---------------------------------------------------------------- cost per step
def time_runs(cfg):
    """Median wall time per step of every uniform run, in interleaved blocks sized to
    cfg['block_seconds'] per run, so that a burst of load hits all runs alike."""
    runs = {}
    for order in ORDERS:
        count = cfg["timed_levels"][order]
        for level in range(count):
            t0 = time.perf_counter()
            runs[(order, level)] = r = bench.make_run(scene_for(order, level, count))
            for _ in range(cfg["warmup_steps"]):
                r.step(r.current_dt())
            bench.sync()
            log(f"built and warmed up {order} L{level} in {time.perf_counter() - t0:.1f} s")
    block = {}
    for key, r in runs.items():
        probe = bench.time_call(lambda: r.step(r.current_dt()), 5)
        block[key] = max(1, round(cfg["block_seconds"] / probe))
    per = {key: [] for key in runs}
    keys = list(runs)
    for b in range(cfg["blocks"]):
        k = b % len(keys)
        for key in keys[k:] + keys[:k]:
            r = runs[key]
            bench.sync()
            t0 = time.perf_counter()
            for _ in range(block[key]):
                r.step(r.current_dt())
            bench.sync()
            per[key].append((time.perf_counter() - t0) / block[key])
    rows = []
    for (order, level), r in runs.items():
        step = bench.quartiles(per[(order, level)])
        elements = int(r.sim.stats()["active"])
        dt = float(r.current_dt())
        rows.append(dict(order=order, level=level, elements=elements, step=step, steps=block[(order, level)] * cfg["blocks"],
                         dt_s=dt, dt_limit_s=float(r.level_dt_limit[level]), dt_safety=r.scene.simulation.dt_safety,
                         wall_per_sim_s=step["median"] / dt, element_updates_per_s=elements / step["median"],
                         point_updates_per_s=4 * elements / step["median"] if order == "quadratic" else None,
                         finite=bool(np.all(np.isfinite(r.sim.state.x.to_numpy())))))
        log(f"cost {order} L{level}: {step['median'] * 1e3:.3f} ms/step, dt {dt:.3g} s, "
            f"{rows[-1]['wall_per_sim_s']:.3g} s per simulated s, {rows[-1]['element_updates_per_s'] / 1e6:.2f} M el/s")
    del runs
    return rows


# ---------------------------------------------------------------- equal accuracy
def equal_accuracy(static, cost, reference, beyond=3):
    """Per target: the cheapest run of each order reaching it. An order that misses the
    smallest target on its timed levels gets up to ``beyond`` extrapolated levels: cost x8
    and dt / 2 per level (wall time per simulated second x16), the error solved where the
    statics went that far, else extrapolated at the order's observed rate."""
    points = {}
    for order in ORDERS:
        timed = {c["level"]: c["wall_per_sim_s"] for c in cost if c["order"] == order}
        errors = {r["level"]: abs(r["tip_m"] / reference - 1.0) for r in static[order]}
        points[order] = [dict(level=L, error=errors[L], wall_per_sim_s=w, extrapolated=False, error_extrapolated=False)
                         for L, w in sorted(timed.items())]
        top, last = max(timed), max(errors)
        rate = math.log2(errors[last - 1] / errors[last])
        for level in range(top + 1, top + 1 + beyond):
            if min(p["error"] for p in points[order]) <= min(TARGETS):
                break
            error = errors.get(level, errors[last] / 2.0 ** (rate * (level - last)))
            points[order].append(dict(level=level, error=error, wall_per_sim_s=timed[top] * 16.0 ** (level - top),
                                      extrapolated=True, error_extrapolated=level not in errors, rate=rate))
    rows = []
    for target in TARGETS:
        row = dict(target=target)
        for order in ORDERS:
            row[order] = bench.cheapest_within(points[order], target, error=lambda p: p["error"],
                                               cost=lambda p: p["wall_per_sim_s"])
        if row["linear"] and row["quadratic"]:
            row["ratio_linear_over_quadratic"] = row["linear"]["wall_per_sim_s"] / row["quadratic"]["wall_per_sim_s"]
        rows.append(row)
    return points, rows


# ---------------------------------------------------------------- report
def git_commit():
    return bench.git_commit(own_files=("bench/elements.",))


def fmt_point(p):
    if p is None:
        return "not reached", "-"
    tag = " (extrapolated)" if p["extrapolated"] else ""
    return f"L{p['level']}, {100 * p['error']:.2f} %{' (extrap.)' if p['error_extrapolated'] else ''}", \
        f"{p['wall_per_sim_s']:.3g}{tag}"


def write_markdown(res, path):
    m, ref = res["machine"], res["reference"]
    lines = [
        "# Linear vs quadratic tetrahedra: static accuracy and cost (bench/elements.py)", "",
        f"Machine: {m.get('cpu_model', m['processor'])}, {m['cpu_count']} cores; Taichi {m['taichi']}, backend "
        f"{m['backend']}, {m['precision']}; {m['date']}; commit {res['git']['commit']}"
        f"{' with uncommitted changes to ' + ', '.join(res['git']['changed_files']) if res['git']['changed_files'] else ''}; "
        f"configuration {res['config']['name']}, {res['wall_s']:.0f} s; load average (1 min) "
        f"{m['load_average_start'][0]:.2f} at the start, {m['load_average_end'][0]:.2f} at the end.", "",
        f"Scene: the bench cantilever ({res['scene']['size']} m, {res['scene']['cells']} cubes at level 0, Kuhn split), "
        f"E = {res['scene']['E']:.3g} Pa, nu = 0.3, rho = 1000 kg/m^3, clamped at x = 0, self weight.", "",
        "## 1. Static tip deflection", "",
        "Small-strain static solution (reference/fem.py, scikit-fem) on exactly the project's mesh with the "
        "project's lumped gravity load (linear: rho V / 4 per corner; quadratic: HRZ, rho V / 36 per corner, "
        "4 rho V / 27 per edge node). Tip = mean vertical displacement of the free end face's nodes of that level; "
        "the last column uses the scene's `tip` probe instead (the end face's level-0 vertices).", "",
        f"Converged tip (Richardson over quadratic L0-L2, observed rate {ref['quadratic_rate']:.2f}): "
        f"**{ref['tip_m'] * 1e3:.4f} mm**. Other extrapolations, relative to it:", ""]
    for k, v in ref["spread_rel"].items():
        lines.append(f"- {k}: {ref['pairs_m'][k] * 1e3:.4f} mm ({100 * v:+.3f} %)")
    if "linear_check" in ref:
        c = ref["linear_check"]
        lines.append(f"- linear {c['levels']} at their observed rate {c['rate']:.2f}: {c['tip_m'] * 1e3:.4f} mm "
                     f"({100 * c['rel']:+.2f} %; pre-asymptotic: linear tets lock in bending)")
    lines += ["", "| order | level | cubes across height | elements | nodes | tip (mm) | tip / converged | "
              "level-0 probe / converged |", "|---|---|---|---|---|---|---|---|"]
    for order in ORDERS:
        for r in res["static"][order]:
            lines.append(f"| {order} | {r['level']} | {r['cubes_across_height']} | {r['elements']} | {r['nodes']} | "
                         f"{r['tip_m'] * 1e3:.4f} | {r['ratio']:.4f} | {r['tip_probe_m'] / ref['tip_m']:.4f} |")
    lines += ["", "## 2. Cost per step (uniform mode)", "",
              "Median wall time of `run.step()` over interleaved blocks after JIT warm-up (quartiles in the JSON); "
              "dt = dt_safety x the level's stable limit (`run.current_dt()`).", "",
              "| order | level | elements | ms / step | dt (s) | wall s / simulated s | M element updates/s | "
              "M quadrature-point updates/s | quadratic / linear per element |", "|---|---|---|---|---|---|---|---|---|"]
    for c in res["cost"]:
        points, ratio = c["point_updates_per_s"], c.get("cost_ratio_per_element")
        lines.append(f"| {c['order']} | {c['level']} | {c['elements']} | {c['step']['median'] * 1e3:.3f} | "
                     f"{c['dt_s']:.3g} | {c['wall_per_sim_s']:.3g} | {c['element_updates_per_s'] / 1e6:.2f} | "
                     f"{f'{points / 1e6:.2f}' if points else '-'} | {f'{ratio:.2f}x' if ratio else '-'} |")
    lines += ["", "The goal: a quadratic element costs at most 6x a linear tet per step (same level, same "
              "element count: the ratio of the step times). Quadrature points: 4 per quadratic element.", "",
              "## 3. Cost at equal static accuracy", "",
              "Cheapest uniform run of each order whose static tip error is within the target, in wall time per "
              "simulated second. *Extrapolated*: a linear level beyond those timed, cost x8 and dt / 2 per level "
              "(x16 per simulated second); its error, where not solved, extrapolated at the observed linear rate.", "",
              "| target error | linear: level, error | linear wall s / sim s | quadratic: level, error | "
              "quadratic wall s / sim s | linear / quadratic |", "|---|---|---|---|---|---|"]
    for row in res["equal_accuracy"]:
        (la, lb), (qa, qb) = fmt_point(row["linear"]), fmt_point(row["quadratic"])
        ratio = row.get("ratio_linear_over_quadratic")
        extrap = row["linear"] and row["linear"]["extrapolated"]
        lines.append(f"| {100 * row['target']:g} % | {la} | {lb} | {qa} | {qb} | "
                     f"{f'{ratio:.3g}' if ratio else '-'}{' (extrapolated)' if extrap else ''} |")
    lines += ["", "![static error vs cost](elements.png)", ""]
    with open(path, "w") as handle:
        handle.write("\n".join(lines))


def plot(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for order, color in zip(ORDERS, ("tab:blue", "tab:red")):
        pts = res["accuracy_points"][order]
        meas = [p for p in pts if not p["extrapolated"]]
        ax.loglog([p["wall_per_sim_s"] for p in meas], [p["error"] for p in meas], "o-", color=color,
                  label=f"{order} (measured)")
        for p in meas:
            ax.annotate(f"L{p['level']}", (p["wall_per_sim_s"], p["error"]), textcoords="offset points",
                        xytext=(5, 4), fontsize=8, color=color)
        ext = [p for p in pts if p["extrapolated"]]
        if ext:
            chain = meas[-1:] + ext
            ax.loglog([p["wall_per_sim_s"] for p in chain], [p["error"] for p in chain], "o--", color=color,
                      mfc="none", label=f"{order} (extrapolated: cost x16 / level)")
            for p in ext:
                ax.annotate(f"L{p['level']}", (p["wall_per_sim_s"], p["error"]), textcoords="offset points",
                            xytext=(5, 4), fontsize=8, color=color)
    for t in TARGETS:
        ax.axhline(t, color="0.8", lw=0.8, ls=":")
    ax.set_xlabel("wall time per simulated second (s / s)")
    ax.set_ylabel("static tip error |tip / converged - 1|")
    ax.set_title(f"Stiff cantilever, uniform levels ({res['machine']['backend']}, {res['machine']['cpu_count']} cores)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer levels and steps (a smoke test)")
    p.add_argument("--out", help="output folder (default bench/, or a temporary folder with --quick)")
    args = p.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    out = args.out or (os.path.join(tempfile.gettempdir(), "adaptive_fem_elements_quick") if args.quick else HERE)
    os.makedirs(out, exist_ok=True)
    os.chdir(ROOT)
    backend = init_taichi("cpu", "f32")
    scene = scene_for("linear", 0, 1)
    res = dict(machine=bench.machine_info(backend), git=git_commit(), config=cfg,
               scene=dict(size=list(scene.geometry.size), cells=list(scene.geometry.cells), E=SETTINGS["small"]["E"]))
    log(f"elements benchmark ({cfg['name']}) on {backend['backend']}, output {out}")
    res["static"] = {order: static_tips(order, cfg["static_levels"][order]) for order in ORDERS}
    res["reference"] = ref = converged(res["static"])
    for order in ORDERS:
        for r in res["static"][order]:
            r["ratio"] = r["tip_m"] / ref["tip_m"]
    log(f"converged tip {ref['tip_m'] * 1e3:.4f} mm (rate {ref['quadratic_rate']:.2f}, spread "
        f"{100 * ref['max_spread_rel']:.3f} %)")
    res["cost"] = time_runs(cfg)
    linear = {c["level"]: c for c in res["cost"] if c["order"] == "linear"}
    for c in res["cost"]:
        if c["order"] == "quadratic" and c["level"] in linear:
            c["cost_ratio_per_element"] = c["step"]["median"] / linear[c["level"]]["step"]["median"]
    res["accuracy_points"], res["equal_accuracy"] = equal_accuracy(res["static"], res["cost"], ref["tip_m"])
    res["machine"]["load_average_end"] = list(os.getloadavg())
    res["wall_s"] = time.perf_counter() - bench.T0
    res = bench.write_results(out, "elements", res, write_markdown, plot)
    log(f"done in {res['wall_s']:.0f} s: {out}/elements.json, elements.md, elements.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
