"""Tables (paper.md) and plots (tradeoff, active_levels, tip, scale) from the benchmark's results dict."""
import os

import numpy as np

TARGET_SMALL_SPEEDUP, TARGET_SMALL_ERROR = 10.0, 0.02
TARGET_LARGE_RATIO = 1.15
TARGET_UPDATES = 10e6
DEFAULT_VARIANT = "recovery rt=0.25"     # the scene default: Levels(recovery_tol=0.25)
GPU_BACKENDS = ("cuda", "vulkan", "metal", "opengl", "gles", "dx11", "dx12", "amdgpu")


def _ms(x):
    return "n/a" if x is None else f"{1e3 * x:.3f}"


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.2f} %"


def _x(x, digits=2):
    return "n/a" if x is None else f"{x:.{digits}f}x"


def _groups(results):
    return results.get("dynamics", [])


def _adaptive(group):
    return {n: r for n, r in group["runs"].items() if r["kind"] != "uniform"}


def _rebuild_seconds(results, count):
    """Measured time of one active-set rebuild of a ``count``-level hierarchy (overhead section), s."""
    for e in results.get("overhead") or []:
        if e["count"] == count:
            for k in e["kernels"].values():
                if "rebuild" in k:
                    return k["rebuild"]
    return None


def _rebuilds(r, rebuild_s):
    per100 = r.get("rebuilds_per_100_steps")
    if per100 is None:
        return ""
    if rebuild_s is None or not r["step"]["median"]:
        return f"{per100:.1f}"
    return f"{per100:.1f} [{100 * per100 / 100 * rebuild_s / r['step']['median']:.0f} %]"


def target_rows(results):
    rows = []
    for g in _groups(results):
        label = f"{g['count']} levels ({g['finest_tets']} finest tets)"
        ad = _adaptive(g)
        if g["setting"] == "small":
            ok = [(n, r) for n, r in ad.items() if r.get("tip_error") is not None and r["tip_error"] <= TARGET_SMALL_ERROR]
            if ok:
                n, r = max(ok, key=lambda nr: nr[1]["speedup_step"])
                measured = (f"best with tip error <= 2 %: {n}, {_x(r['speedup_step'])} per step "
                            f"({_x(r['speedup_sim_s'])} per simulated s), tip error {_pct(r['tip_error'])}")
                met = r["speedup_step"] >= TARGET_SMALL_SPEEDUP
            else:
                best = min(ad.items(), key=lambda nr: nr[1].get("tip_error") or 1e9) if ad else None
                measured = "no adaptive variant reaches 2 %" + (
                    f"; smallest error {best[0]}: {_pct(best[1].get('tip_error'))} at {_x(best[1].get('speedup_step'))}"
                    if best else "")
                met = False
            rows.append((f"small deformation, {label}: >= 10x per step at tip error <= 2 %", measured,
                         "yes" if met else "no"))
        else:
            ok = {n: r for n, r in ad.items() if r.get("speedup_step")}
            failed = [n for n in ad if n not in ok]
            default = DEFAULT_VARIANT if DEFAULT_VARIANT in ok else (next(iter(ok)) if ok else None)
            if default is None:
                rows.append((f"large deformation, {label}: adaptive <= 1.15x uniform per step", "all failed", "no"))
                continue
            worst = max(ok, key=lambda n: 1.0 / ok[n]["speedup_step"])
            d, w = ok[default], ok[worst]
            measured = (f"default {default}: {1 / d['speedup_step']:.2f}x uniform per step (tip error "
                        f"{_pct(d.get('tip_error'))}); slowest variant {worst}: {1 / w['speedup_step']:.2f}x "
                        f"(tip error {_pct(w.get('tip_error'))})" + (f"; failed: {', '.join(failed)}" if failed else ""))
            met = ("yes" if 1 / d["speedup_step"] <= TARGET_LARGE_RATIO else "no") + (
                "" if 1 / w["speedup_step"] <= TARGET_LARGE_RATIO else f" (not for {worst})")
            rows.append((f"large deformation, {label}: adaptive <= 1.15x uniform per step", measured, met))
    for e in results.get("overhead") or []:
        parts, met = [], True
        for n, v in e["variants"].items():
            if n == "uniform":
                continue
            parts.append(f"{n}: {v['ratio_to_uniform']['median']:.2f}x")
            met = met and v["ratio_to_uniform"]["median"] <= TARGET_LARGE_RATIO
        rows.append((f"worst case, everything at the finest level, {e['count']} levels ({e['finest_tets']} tets): "
                     "adaptive <= 1.15x uniform per step", "; ".join(parts), "yes" if met else "no"))
    scale = [r for r in results.get("scale", []) if "tet_updates_per_s" in r]
    if scale:
        best = max(scale, key=lambda r: r["tet_updates_per_s"])
        rows.append(("uniform pipeline >= 10M tet updates/s",
                     f"best {best['tet_updates_per_s'] / 1e6:.2f} M/s at {best['tets']} tets; "
                     + ", ".join(f"{r['tets']}: {r['tet_updates_per_s'] / 1e6:.2f} M/s" for r in scale),
                     "yes" if best["tet_updates_per_s"] >= TARGET_UPDATES else "no"))
    return rows


def write_markdown(results, path):
    m = results["machine"]
    L = []
    add = L.append
    add("# Benchmark: adaptive vs uniform (conventional) FEM, cantilever\n")
    add(f"Generated by `python bench/paper.py{' --quick' if results['config']['name'] == 'quick' else ''}` "
        f"on {m['date']}; total wall time {results['wall_s']:.0f} s.\n")
    add(f"- Machine: {m.get('cpu_model', m['processor'])}, {m['cpu_count']} logical CPUs, {m['platform']}, "
        f"Python {m['python']}, Taichi {m.get('taichi', '?')}, numpy {m['numpy']}")
    add(f"- Backend: **{m['backend']}** (requested {m['requested']}), precision {m['precision']}"
        + (f"; note: {m['note']}" if m.get("note") else ""))
    la0, la1 = m.get("load_average_start"), m.get("load_average_end")
    if la0:
        add(f"- Load average (1, 5, 15 min) at start {', '.join(f'{v:.2f}' for v in la0)}, at end "
            f"{', '.join(f'{v:.2f}' for v in la1 or [])}: with a load above the core count the absolute times are "
            "noisy; the ratios come from runs stepped in lockstep and are the figures to quote.")
    if m["backend"] not in GPU_BACKENDS:
        add("- **GPU: no GPU figure exists yet** (no GPU was available); `python bench/paper.py --arch cuda` "
            "produces one on a CUDA machine.")
    add("")
    rows = target_rows(results)
    if rows:
        add("## Targets\n")
        add("| target | measured | met |")
        add("|---|---|---|")
        for t, meas, met in rows:
            add(f"| {t} | {meas} | {met} |")
        add("")

    add("## Method\n")
    add("- Conventional method = the same code with every tet of one level active and switching off (`mode=\"uniform\"`). "
        "Adaptive: paper section 5 condition alone (`recovery_tol=None`, named `paper lt=<linear_tol>`) and with "
        "the recovery indicator (`recovery rt=<recovery_tol>`, linear_tol 0.05). Defaults otherwise "
        "(coarsen_tol 0.25, hysteresis 0.7, switch_interval 8, dt = 0.4 x the stable limit of the finest active level).")
    add("- All runs of one setting are built, warmed up (JIT excluded), reset, then advanced one frame each in "
        "a rotating order. Per-step time = wall time of a frame / its steps (includes switching and rebuilds); "
        "the median over frames is quoted with its interquartile range (IQR). Speed-up per step = median uniform "
        "finest / median adaptive; `paired IQR` is the IQR of the per-frame ratios of frames run back to back. "
        "Speed-up per simulated second = total step wall time ratio over the same simulated time (the adaptive dt "
        "follows its finest active level).")
    add("- Tip error = max over frames |tip_y - tip_y(uniform finest)| / max |tip_y(uniform finest)|, tip = mean "
        "displacement of the free end face. Cost at equal accuracy: against the coarsest uniform level whose tip "
        "error is no larger than the adaptive run's (the finest level has 0 by definition).")
    add("")

    st = results.get("static")
    if st:
        th = st["theory"]
        add("## Static deflection against beam theory (stiff beam)\n")
        add(f"E = {st['E']:.3g} Pa, nu = 0.3, rho = 1000 kg/m^3, g = 9.81 m/s^2, L x h x w = 1 x 0.25 x 0.25 m. "
            f"Euler-Bernoulli delta = q L^4 / (8 E I) = {th['euler_bernoulli'] * 1e3:.3f} mm; Timoshenko (with shear) "
            f"{th['timoshenko'] * 1e3:.3f} mm; root strain {100 * th['root_strain']:.2f} %; omega_1 = {th['omega1']:.2f} rad/s. "
            f"Damping {st['damping_per_s']:.1f} 1/s ({st['note']}).\n")
        add("| uniform level | tets | cubes across height | tip deflection (mm) | / Euler-Bernoulli | / Timoshenko | settled (1/omega_1) | converged |")
        add("|---|---|---|---|---|---|---|---|")
        for r in st["levels"]:
            add(f"| L{r['level']} | {r['tets']} | {r['cubes_across_height']} | {r['tip_deflection_m'] * 1e3:.3f} | "
                f"{r['ratio_euler_bernoulli']:.3f} | {r['ratio_timoshenko']:.3f} | {r['settled_in_omega1']:.1f} | "
                f"{'yes' if r['converged'] else 'no (change %.1e)' % r['last_window_change']} |")
        add("")

    for g in _groups(results):
        add(f"## Dynamics: {g['count']} levels ({g['finest_tets']} finest tets), {g['setting']} deformation, E = {g['E']:.3g} Pa\n")
        add(f"{g['sim_time_s']:.3f} s simulated (first bending period by beam theory {g['theory']['period1']:.3f} s) "
            f"in {g['frames']} frames; reference {g['reference']}. `tip error` is over the whole run, "
            f"`first {g['common_window_s']:.3f} s` over the window shared with the other hierarchy size, "
            f"`peak` compares the largest |tip deflection| only (insensitive to phase). "
            f"`rebuilds` = switching passes that changed the active set, per 100 steps.\n")
        add("| run | ms/step median [IQR] | speed-up per step [paired IQR] | speed-up per sim. s | wall s per sim. s | "
            "median dt (s) | mean active tets | final active per level | rebuilds /100 steps [est. share of step time] | tip error | "
            f"tip error, first {g['common_window_s']:.3f} s | peak error | "
            "equal accuracy: vs uniform level, per step / per sim. s |")
        add("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        rebuild_s = _rebuild_seconds(results, g["count"])
        for n, r in g["runs"].items():
            s = r["step"]
            p = r.get("speedup_step_paired") or {}
            eq = r.get("equal_accuracy")
            eqs = (f"L{eq['uniform_level']} ({_pct(eq['uniform_tip_error'])}): {_x(eq['speedup_step'])} / "
                   f"{_x(eq['speedup_sim_s'])}") if eq else ""
            fail = f" **failed: {r['failed']}**" if r.get("failed") else ""
            add(f"| {n}{fail} | {_ms(s['median'])} [{_ms(s['q1'])}, {_ms(s['q3'])}] | {_x(r.get('speedup_step'))} "
                f"[{_x(p.get('q1'))}, {_x(p.get('q3'))}] | {_x(r.get('speedup_sim_s'))} | {r['wall_per_sim_s']:.2f} | "
                f"{r['dt_median']:.3g} | {r['mean_active']:.0f} | {r['final_active_per_level']} | "
                f"{_rebuilds(r, rebuild_s)} | "
                f"{_pct(r.get('tip_error'))} | {_pct(r.get('tip_error_common'))} | {_pct(r.get('peak_error'))} | {eqs} |")
        add("")

    ov = results.get("overhead")
    if ov:
        add("## Overhead of level switching (adaptive forced to the finest level vs uniform)\n")
        add("Adaptive runs start at the finest level with coarsen_tol = 1e-12 (they never coarsen), so the active set "
            "equals the uniform one; all start from the same slightly bent shape (1 mm tip sag, so strains are not "
            "exactly zero); blocks of steps (whole switching intervals) interleaved; stiff beam.\n")
        add("| levels | finest tets | run | ms/step median [IQR] | ratio to uniform median [IQR] | tet updates/s |")
        add("|---|---|---|---|---|---|")
        for e in ov:
            for n, v in e["variants"].items():
                s, q = v["step"], v["ratio_to_uniform"]
                stay = "" if v.get("stayed_at_finest", True) else " (**left the finest level**)"
                add(f"| {e['count']} | {e['finest_tets']} | {n}{stay} | {_ms(s['median'])} [{_ms(s['q1'])}, {_ms(s['q3'])}] | "
                    f"{q['median']:.3f} [{q['q1']:.3f}, {q['q3']:.3f}] | {v['tet_updates_per_s'] / 1e6:.2f} M |")
        add("\nKernel breakdown (ms per call, synchronised):\n")
        names = ["element_forces", "gather_to_parents", "integrate", "resolve_hanging", "sim_step",
                 "switch_levels_pass", "recover_nodal_strain", "mark_refinements", "mark_coarsenings",
                 "read_switch_counts", "rebuild"]
        add("| levels | run | " + " | ".join(names) + " |")
        add("|---|---|" + "---|" * len(names))
        for e in ov:
            for n, k in e["kernels"].items():
                add(f"| {e['count']} | {n} | " + " | ".join(_ms(k.get(c)) if c in k else "" for c in names) + " |")
        add("")

    sc = results.get("scale")
    if sc:
        add("## Scale: uniform pipeline\n")
        add("| Box cells | levels | tets (active) | vertices (all levels) | ms/step median [IQR] | tet updates/s (M) [IQR] | "
            "element_forces ms | sim.step ms | set-up s |")
        add("|---|---|---|---|---|---|---|---|---|")
        for r in sc:
            if "failed" in r:
                add(f"| {tuple(r['cells'])} | {r['count']} | failed: {r['failed']} | | | | | | |")
                continue
            s, k = r["step"], r["kernels"]
            lo, hi = r["tet_updates_per_s_iqr"]
            add(f"| {tuple(r['cells'])} | {r['count']} | {r['tets']} | {r['vertices']} | {_ms(s['median'])} "
                f"[{_ms(s['q1'])}, {_ms(s['q3'])}] | {r['tet_updates_per_s'] / 1e6:.2f} [{lo / 1e6:.2f}, {hi / 1e6:.2f}] | "
                f"{_ms(k['element_forces'])} | {_ms(k['sim_step'])} | {r['setup_s']:.1f} |")
        add("")

    sp = results.get("scatter_probe")
    if sp and "ms" in sp:
        ms = sp["ms"]
        add(f"Scatter probe ({sp['tets']} active tets, uniform), ms per call: a float-atomic scatter of 4 corners x 3 "
            f"floats to the vertices (trivial arithmetic) {ms['scatter_vec3_atomic']:.2f}, the same values written to a "
            f"per-tet buffer {ms['write_per_tet_buffer']:.2f}, an atomic scatter of 4 x (6 + 1) floats (the recovery "
            f"pass's old pattern) {ms['scatter_vec6_weight_atomic']:.2f}; for scale, element_forces "
            f"{ms['element_forces']:.2f} and recover_nodal_strain {ms['recover_nodal_strain']:.2f}.\n")
    pc = results.get("precompute")
    if pc:
        add("## Precompute per scene file\n")
        add("| scene | levels | tets per level | distinct sub-problems | cold (s) | cached (s) | set-up total cold / cached (s) |")
        add("|---|---|---|---|---|---|---|")
        for r in pc:
            if "failed" in r:
                add(f"| {r['scene']} | failed: {r['failed']} | | | | | |")
                continue
            add(f"| {r['scene']} | {r['levels']} | {r['tets']} | {r['distinct_problems']} | {r['cold_s']:.3f} | "
                f"{r['cached_s']:.4f}{'' if r['cached_cache_hit'] else ' (no hit!)'} | "
                f"{r['cold_setup_total_s']:.2f} / {r['cached_setup_total_s']:.2f} |")
        add("")
    with open(path, "w") as handle:
        handle.write("\n".join(L) + "\n")


# ---------------------------------------------------------------- plots
STYLE = {"paper": dict(color="tab:blue", marker="o"), "recovery": dict(color="tab:orange", marker="s"),
         "uniform": dict(color="0.3", marker="^")}
LEVEL_COLORS = ["#4c72b0", "#55a868", "#c44e52", "#8172b2", "#ccb974", "#64b5cd"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_tradeoff(results, path):
    plt = _plt()
    groups = _groups(results)
    if not groups:
        return
    cols = 2 if len(groups) > 1 else 1
    rows = int(np.ceil(len(groups) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.6 * cols, 4.4 * rows + 0.6), squeeze=False)
    for ax in axes.flat[len(groups):]:
        ax.axis("off")
    for ax, g in zip(axes.flat, groups):
        runs = g["runs"]
        for kind, label in (("paper", "paper condition alone (vary linear_tol)"),
                            ("recovery", "with recovery indicator (vary recovery_tol)"),
                            ("uniform", "uniform coarser levels")):
            pts = [(r.get("tip_error"), r.get("speedup_step"), n) for n, r in runs.items()
                   if r["kind"] == kind and r.get("tip_error") is not None and n != g["reference"]]
            if kind != "uniform":
                key = "linear_tol" if kind == "paper" else "recovery_tol"
                pts.sort(key=lambda p: runs[p[2]][key])
            if not pts:
                continue
            e = [max(100 * p[0], 1e-3) for p in pts]
            s = [p[1] for p in pts]
            ax.plot(e, s, linestyle="-" if kind != "uniform" else "none", label=label, **STYLE[kind])
            # one label per cluster of (nearly) coincident points
            clusters = []
            for xi, yi, (_, _, n) in zip(e, s, pts):
                for c in clusters:
                    if abs(np.log(xi / c[0])) < 0.08 and abs(np.log(yi / c[1])) < 0.08:
                        c[2].append(n.split()[-1])
                        break
                else:
                    clusters.append([xi, yi, [n.split()[-1]]])
            for xi, yi, names in clusters:
                text = names[0] if len(names) == 1 else names[0].split("=")[0] + "=" + ",".join(
                    v.split("=")[-1] for v in names)
                ax.annotate(text, (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=7)
        ax.axhline(1.0, color="k", lw=0.8, ls=":")
        if g["setting"] == "small":
            ax.axhline(TARGET_SMALL_SPEEDUP, color="tab:green", lw=0.8, ls="--")
            ax.axvline(100 * TARGET_SMALL_ERROR, color="tab:green", lw=0.8, ls="--")
            ax.text(100 * TARGET_SMALL_ERROR, TARGET_SMALL_SPEEDUP, " target", color="tab:green", fontsize=7, va="bottom")
        else:
            ax.axhline(1 / TARGET_LARGE_RATIO, color="tab:green", lw=0.8, ls="--")
            ax.text(0.01, 1 / TARGET_LARGE_RATIO, "target: speed-up >= 1/1.15", color="tab:green",
                    fontsize=7, va="top", transform=ax.get_yaxis_transform())
        ax.set_xscale("log")
        ax.set_yscale("log")
        _plain_log_ticks(ax)
        ax.set_xlabel("tip deflection error vs uniform finest (%)")
        ax.set_ylabel("per-step speed-up vs uniform finest (x)")
        ax.set_title(f"{g['setting']} deformation, {g['count']} levels\n({g['finest_tets']} finest tets)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Per-step speed-up vs tip error (labels: linear_tol lt, recovery_tol rt, uniform level L)", fontsize=10)
    fig.tight_layout(rect=(0, 0.6 / (4.4 * rows + 0.6), 1, 0.97))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plain_log_ticks(ax):
    from matplotlib.ticker import FuncFormatter, NullFormatter
    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(fmt)
        axis.set_minor_formatter(NullFormatter())


def _pick(group, kind):
    names = [n for n, r in group["runs"].items() if r["kind"] == kind]
    if kind == "recovery":
        pref = [n for n in names if n.endswith("rt=0.25")]
        names = pref or names
    if kind == "paper":
        pref = [n for n in names if n.endswith("lt=0.05")]
        names = pref or names
    return names[0] if names else None


def plot_active_levels(results, path):
    plt = _plt()
    groups = _groups(results)
    if not groups:
        return
    panels = [(g, kind) for g in groups for kind in ("paper", "recovery") if _pick(g, kind)]
    cols = 4
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (g, kind) in zip(axes.flat, panels):
        name = _pick(g, kind)
        s = g["series"][name]
        t = np.asarray(s["t"])
        act = np.asarray(s["active"], dtype=float)
        ax.stackplot(t, act.T, labels=[f"level {i}" for i in range(act.shape[1])],
                     colors=LEVEL_COLORS[:act.shape[1]], alpha=0.85)
        ax.axhline(g["finest_tets"], color="k", ls="--", lw=0.8, label="uniform finest")
        ax.set_yscale("symlog", linthresh=100)
        ax.set_ylim(0, g["finest_tets"] * 1.5)
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel("active tets (stacked by level)")
        err = g["runs"][name].get("tip_error")
        ax.set_title(f"{g['setting']}, {g['count']} levels: {name}\ntip error {_pct(err)}", fontsize=8)
        ax.grid(True, alpha=0.3)
    richest = max(range(len(panels)), key=lambda i: len(panels[i][0]["series"][_pick(*panels[i])]["active"][0]))
    handles, labels = axes.flat[richest].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle("Active tets per level over time (stacked; log scale above 100)", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tip(results, path):
    plt = _plt()
    groups = _groups(results)
    if not groups:
        return
    cols = 2
    rows = int(np.ceil(len(groups) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(groups):]:
        ax.axis("off")
    for ax, g in zip(axes.flat, groups):
        ref = g["reference"]
        for n, r in g["runs"].items():
            s = g["series"][n]
            t, y = np.asarray(s["t"]), 1e3 * np.asarray(s["tip_y"])
            if n == ref:
                ax.plot(t, y, color="k", lw=2.2, label=f"{n} (reference)")
            elif r["kind"] == "uniform":
                ax.plot(t, y, color="0.6", lw=1.0, ls="--", label=f"{n} ({_pct(r.get('tip_error'))})")
        for kind in ("paper", "recovery"):
            n = _pick(g, kind)
            if n:
                s = g["series"][n]
                ax.plot(s["t"], 1e3 * np.asarray(s["tip_y"]), lw=1.4, color=STYLE[kind]["color"],
                        label=f"adaptive {n} ({_pct(g['runs'][n].get('tip_error'))})")
        ax.set_xlabel("simulated time (s)")
        ax.set_ylabel("tip vertical displacement (mm)")
        ax.set_title(f"{g['setting']} deformation (E = {g['E']:.3g} Pa), {g['count']} levels", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_scale(results, path):
    plt = _plt()
    sc = [r for r in results.get("scale", []) if "tet_updates_per_s" in r]
    if not sc:
        return
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    tets = np.array([r["tets"] for r in sc], dtype=float)
    ups = np.array([r["tet_updates_per_s"] for r in sc]) / 1e6
    iqr = np.array([r["tet_updates_per_s_iqr"] for r in sc]).T / 1e6
    order = np.argsort(tets)
    ax.errorbar(tets[order], ups[order], yerr=[ups[order] - iqr[0][order], iqr[1][order] - ups[order]],
                marker="o", capsize=3, color="tab:blue", label="uniform pipeline (median, IQR)")
    for r, x, y in zip(sc, tets, ups):
        ax.annotate(f"{tuple(r['cells'])}x{r['count']}L", (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ov = results.get("overhead") or []
    for e in ov:
        for n, v in e["variants"].items():
            for prefix, style, label in (("adaptive (paper", dict(marker="o", color="tab:blue", mfc="none"),
                                          "adaptive forced to finest, paper condition"),
                                         ("adaptive (recovery", dict(marker="s", color="tab:orange"),
                                          "adaptive forced to finest, recovery on")):
                if n.startswith(prefix):
                    ax.plot(e["finest_tets"], v["tet_updates_per_s"] / 1e6, ls="none", **style,
                            label=label if e is ov[0] else None)
    ax.axhline(TARGET_UPDATES / 1e6, color="tab:green", ls="--", lw=1, label="target 10 M/s")
    ax.set_xscale("log")
    ax.set_xlabel("active tets (uniform finest level)")
    ax.set_ylabel("tet updates per second (millions)")
    m = results["machine"]
    ax.set_title(f"Throughput on {m['backend']} ({m['cpu_count']} CPUs)", fontsize=9)
    ax.set_ylim(bottom=0)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plots(results, out_dir):
    plot_tradeoff(results, os.path.join(out_dir, "tradeoff.png"))
    plot_active_levels(results, os.path.join(out_dir, "active_levels.png"))
    plot_tip(results, os.path.join(out_dir, "tip.png"))
    plot_scale(results, os.path.join(out_dir, "scale.png"))


if __name__ == "__main__":   # re-draw tables and plots from a paper.json
    import json
    import sys
    folder = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(folder, "paper.json")) as handle:
        res = json.load(handle)
    write_markdown(res, os.path.join(folder, "paper.md"))
    plots(res, folder)
