"""Per-step time of this tree against another commit, measured side by side.

    python bench/step_ab.py --base HEAD~1 [--alternations 5] [--frames 6]

Three cases of the default cantilever: uniform quadratic level 1 (1536 tets: the parallel
path, one launch a step), the adaptive default run (its active set crosses between the
paths), and uniform quadratic level 0 (192 tets: the serial path, many steps a launch). Each
measurement is a fresh process that builds the case, takes one frame (compiling or loading
the kernels), then ``--frames`` frames whose median wall time per step is the measure. The
two trees alternate, case by case, ``--alternations`` times, so that the machine's slow
minutes fall on both; the ratio of the medians is reported (< 1: this tree is faster).
Taichi's runtimes differ from one process to the next by up to 1.5x here: read ratios
within 0.05 of 1 over 5 alternations as equal.
The base tree is a git worktree of ``--base`` made beside the repository (or ``--base-dir``).
Writes bench/step_ab.json.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

CASES = {
    "uniform_quadratic_L1_parallel": dict(mode="uniform", uniform_level=1),
    "adaptive_default": dict(),
    "uniform_quadratic_L0_serial": dict(mode="uniform", uniform_level=0),
}

MEASURE = """
import dataclasses, json, os, sys, time
sys.path.insert(0, os.getcwd())
from sim.backend import init_taichi
init_taichi("cpu", "f32")
from sim.loading import load_scene
from sim.runner import Run
scene = load_scene("scenes/cantilever.py")
levels = json.loads(sys.argv[1])
if levels:
    scene = dataclasses.replace(scene, levels=dataclasses.replace(scene.levels, **levels))
run = Run(scene, "scenes", log=lambda *a: None)
run.advance_frame()
steps, seconds = [], []
for _ in range(int(sys.argv[2])):
    stats = run.advance_frame()
    seconds.append(stats.step_seconds)
    steps.append(stats.steps)
print("STEP", json.dumps(dict(median_step_s=sorted(seconds)[len(seconds) // 2], steps=sum(steps),
                               active=sum(stats.active_per_level), tip=float(run.probe_displacements()["tip"][1]))))
"""


def measure(tree, levels, frames, cache):
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache, ADAPTIVE_FEM_CACHE=os.path.join(cache, "precompute"))
    env.pop("ADAPTIVE_FEM_SERIAL_MAX", None)
    out = subprocess.run([sys.executable, "-c", MEASURE, json.dumps(levels), str(frames)], cwd=tree, env=env,
                         capture_output=True, text=True, check=True)
    line = next(line for line in out.stdout.splitlines() if line.startswith("STEP "))
    return json.loads(line[len("STEP "):])


def base_tree(base, base_dir):
    if base_dir:
        return base_dir
    folder = os.path.join(tempfile.gettempdir(), f"step-ab-{base.replace('/', '_')}")
    if not os.path.isdir(folder):
        subprocess.run(["git", "worktree", "add", "--detach", folder, base], cwd=ROOT, check=True,
                       capture_output=True)
    return folder


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="HEAD~1", help="the commit to compare with")
    parser.add_argument("--base-dir", help="an existing checkout of it instead of a new worktree")
    parser.add_argument("--alternations", type=int, default=5)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--this-cache", help="Taichi offline cache of this tree (default: a new folder)")
    parser.add_argument("--base-cache", help="Taichi offline cache of the base tree (default: a new folder)")
    parser.add_argument("--out", default=os.path.join(HERE, "step_ab.json"))
    args = parser.parse_args()
    trees = dict(this=ROOT, base=base_tree(args.base, args.base_dir))
    caches = dict(this=args.this_cache or tempfile.mkdtemp(prefix="step-ab-this-"),
                  base=args.base_cache or tempfile.mkdtemp(prefix="step-ab-base-"))
    for name, tree in trees.items():   # compile once each, outside the timings
        for case in args.cases:
            measure(tree, CASES[case], 1, caches[name])
    samples = {case: dict(this=[], base=[]) for case in args.cases}
    details = {case: {} for case in args.cases}
    for alternation in range(args.alternations):
        for case in args.cases:
            order = ("this", "base") if alternation % 2 == 0 else ("base", "this")
            for name in order:
                result = measure(trees[name], CASES[case], args.frames, caches[name])
                samples[case][name].append(result["median_step_s"])
                details[case][name] = result
            print(f"alternation {alternation + 1}: {case}: this {1e3 * samples[case]['this'][-1]:.4f} ms, "
                  f"base {1e3 * samples[case]['base'][-1]:.4f} ms", file=sys.stderr, flush=True)
    summary = {}
    for case in args.cases:
        this, base = statistics.median(samples[case]["this"]), statistics.median(samples[case]["base"])
        summary[case] = dict(this_ms=1e3 * this, base_ms=1e3 * base, ratio=this / base,
                             samples_this_ms=[1e3 * v for v in samples[case]["this"]],
                             samples_base_ms=[1e3 * v for v in samples[case]["base"]], details=details[case])
    with open(args.out, "w") as handle:
        json.dump(dict(base=args.base, alternations=args.alternations, frames=args.frames, cases=summary), handle,
                  indent=1)
    print(f"{'case':32s} {'this ms':>9s} {'base ms':>9s} {'ratio':>6s}")
    for case, row in summary.items():
        print(f"{case:32s} {row['this_ms']:9.4f} {row['base_ms']:9.4f} {row['ratio']:6.3f}")


if __name__ == "__main__":
    sys.exit(main())
