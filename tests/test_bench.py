"""The benchmark does not rot: `bench/run.py --quick` runs on tiny sizes and writes
results.json, .md and .png; the JSON has the summary block the README and the closing notes
quote, and the summary agrees with the runs it was drawn from. Nothing here is about speed:
the figures of a quick run are too short to mean anything, only their shape is checked."""
import json
import math
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT = 900   # s: about 75 s with the Taichi cache warm, several minutes cold
TARGETS = [0.10, 0.05, 0.02, 0.01]
FAMILIES = ("uniform linear", "uniform quadratic", "adaptive")


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    # the bench's own step paths (tests/conftest.py sets one launch a step for the suite's kernels)
    env = {k: v for k, v in os.environ.items() if k != "ADAPTIVE_FEM_SERIAL_MAX"}
    done = subprocess.run([sys.executable, os.path.join(ROOT, "bench", "run.py"), "--quick", "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr[-3000:]
    with open(out / "results.json") as handle:
        return out, json.load(handle)


def family(name):
    return "adaptive" if name.startswith("adaptive") else " ".join(name.split()[:2])


def positive(value):
    return isinstance(value, float) and math.isfinite(value) and value > 0


def test_the_quick_bench_writes_its_tables_and_plot(quick):
    out, _ = quick
    text = (out / "results.md").read_text()
    assert "## Equal accuracy" in text and "## Goals" in text
    assert (out / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_summary_block_has_every_key_the_issue_names(quick):
    _, result = quick
    s = result["summary"]
    assert re.fullmatch(r"[0-9a-f]{40}", s["commit"])
    assert s["command"].startswith("python bench/run.py --quick")
    assert positive(s["step_overhead_ms"])
    for key in ("real_time_factor", "real_time_factor_images"):
        assert s[key] and all(name.endswith(".py") and positive(v) for name, v in s[key].items()), key
    assert set(s["real_time_factor"]) == set(s["real_time_factor_images"])
    rows = s["equal_accuracy"]
    assert [(r["setting"], r["target_error"]) for r in rows] == [
        (setting, t) for setting in result["settings"] for t in TARGETS]
    for r in rows:
        for key in ("best_uniform_linear", "best_uniform_quadratic", "best_adaptive"):
            assert r[key] is None or isinstance(r[key], str)
        for key in ("speedup_vs_linear", "speedup_vs_best_uniform"):
            assert r[key] is None or positive(r[key])
    assert s["goals"] and all({"name", "goal", "measured", "met", "lower_bound", "within_noise"} <= set(g)
                              for g in s["goals"])
    assert len({g["name"] for g in s["goals"]}) == len(s["goals"]), "goals are keyed by name"


def test_every_setting_has_each_family_measured_against_a_reference(quick):
    _, result = quick
    assert result["settings"]
    for setting, res in result["settings"].items():
        assert positive(res["reference_tip_m"]), setting
        assert {family(n) for n in res["runs"]} == set(FAMILIES) | {"global-step adaptive"}
        assert any("defaults" in n for n in res["runs"]), "the scene's own defaults are a row"
        for name, r in res["runs"].items():
            assert math.isfinite(r["tip_error"]) and positive(r["wall_per_simulated_s"]), name
            assert math.isclose(r["tip_m"] / res["reference_tip_m"] - 1.0, r["tip_error"], rel_tol=1e-9)


def test_the_summary_picks_the_cheapest_run_within_each_target(quick):
    """Recomputed here from the runs: the best run of each family is within the target, no
    cheaper run of that family is, and the ratios are those of their costs."""
    _, result = quick
    for r in result["summary"]["equal_accuracy"]:
        runs = result["settings"][r["setting"]]["runs"]
        best = {}
        for fam, key in zip(FAMILIES, ("best_uniform_linear", "best_uniform_quadratic", "best_adaptive")):
            within = {n: x["wall_per_simulated_s"] for n, x in runs.items()
                      if family(n) == fam and abs(x["tip_error"]) <= r["target_error"]}
            assert r[key] == (min(within, key=within.get) if within else None)
            best[fam] = within.get(r[key])
        if best["adaptive"] and best["uniform linear"]:
            assert math.isclose(r["speedup_vs_linear"], best["uniform linear"] / best["adaptive"])
        uniform = [c for fam, c in best.items() if fam != "adaptive" and c]
        if best["adaptive"] and uniform:
            assert math.isclose(r["speedup_vs_best_uniform"], min(uniform) / best["adaptive"])
        else:
            assert r["speedup_vs_best_uniform"] is None


def test_the_frequency_fit_lands_near_the_modal_value(quick):
    """The quick run's undamped level-0 tip, fitted, is the first bending frequency: within 5 %
    of the modal reference (it differs by the level's discretisation and lumped mass, about 2 %)."""
    _, result = quick
    fr = result["frequency"]
    assert fr["runs"]
    for name, r in fr["runs"].items():
        assert abs(r["error"]) < 0.05, name
        assert r["fit_rms_rel"] < 0.05, name


def bench_module():
    """bench/run.py as a module (its name, run, is too common to import as is)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_run", os.path.join(ROOT, "bench", "run.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def made_up_setting(errors_and_costs):
    """A setting's runs from {name: (tip error, wall s per simulated s, mean active per level)}."""
    return dict(runs={name: dict(tip_error=e, wall_per_simulated_s=c, mean_active_per_level=a)
                      for name, (e, c, a) in errors_and_costs.items()})


def test_equal_accuracy_and_goals_on_made_up_runs():
    """The summary's logic on runs whose answer is known: the cheapest run within each target,
    the ratios, the lower bound when no linear level gets there, and goals that stay undecided
    on a bound that falls short."""
    bench = bench_module()
    settings = {"small": made_up_setting({
        "uniform linear L0": (-0.40, 0.1, [10, 0]), "uniform linear L1": (-0.08, 2.0, [0, 80]),
        "uniform quadratic L0": (-0.03, 1.0, [10, 0]), "uniform quadratic L1": (-0.004, 10.0, [0, 80]),
        "adaptive quadratic, condition alone": (-0.03, 1.2, [10, 0]),
        "adaptive quadratic rt=0.1": (-0.009, 2.5, [5, 20])})}
    rows = {r["target_error"]: r for r in bench.equal_accuracy(settings)}
    assert (rows[0.1]["best_uniform_linear"], rows[0.1]["best_uniform_quadratic"], rows[0.1]["best_adaptive"]) == (
        "uniform linear L1", "uniform quadratic L0", "adaptive quadratic, condition alone")
    assert rows[0.1]["best_adaptive_never_refined"] is True
    assert math.isclose(rows[0.1]["speedup_vs_linear"], 2.0 / 1.2)
    assert math.isclose(rows[0.1]["speedup_vs_best_uniform"], 1.0 / 1.2)
    assert rows[0.05]["best_uniform_linear"] is None and rows[0.05]["speedup_vs_linear"] is None
    assert math.isclose(rows[0.05]["speedup_vs_linear_lower_bound"], 2.0 / 1.2)
    assert rows[0.01]["best_adaptive"] == "adaptive quadratic rt=0.1"
    assert rows[0.01]["best_adaptive_never_refined"] is False
    assert math.isclose(rows[0.01]["speedup_vs_uniform_quadratic"], 10.0 / 2.5)
    assert rows[0.01]["best_uniform_linear"] is None
    for name, run in settings["small"]["runs"].items():   # the switching shares, None where not measured
        run["switch_share"] = {"adaptive quadratic rt=0.1": 0.18, "adaptive quadratic, condition alone": None}.get(
            name, 0.0)
    share = bench.max_switching_share(settings)
    assert (share["run"], share["share"]) == ("adaptive quadratic rt=0.1", 0.18)
    result = dict(summary=dict(equal_accuracy=list(rows.values()), step_overhead_ms=0.01,
                               real_time_factor={"cantilever.py": 0.5}, max_switching_share=share))
    by_name = {g["name"]: g for g in bench.goals(result)}
    assert by_name["switching_share"]["met"] is False
    linear = by_name["small_2pct_vs_linear"]
    assert linear["lower_bound"] and linear["met"] is None, "a bound of 1.7x neither meets nor misses 30x"
    assert by_name["step_overhead"]["met"] is True
    assert by_name["real_time_default_cantilever"]["met"] is False
    assert by_name["large_5pct"]["met"] is None
