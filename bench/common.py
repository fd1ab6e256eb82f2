"""What every benchmark script shares: the log, Taichi synchronisation, a compiled and reset
Run, Taichi for each run, Richardson extrapolation, quartiles, timing, machine and
commit information, JSON."""
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)
from cases import ROOT, SCENES_DIR  # noqa: E402  (puts the repository root on sys.path)

T0 = time.perf_counter()


def log(*parts):
    print(f"[{time.perf_counter() - T0:7.1f} s]", *parts, file=sys.stderr, flush=True)


def quiet(*_):
    pass


# ---------------------------------------------------------------- Taichi
def start_taichi(arch="cpu", precision="f32"):
    """Taichi for the next run: the running program, its built kernels kept (sim.backend.init_taichi
    starts one when none runs with these arguments), after the last run's arrays are collected."""
    import gc

    from sim.backend import init_taichi
    gc.collect()
    return init_taichi(arch, precision)


def sync():
    import taichi as ti
    ti.sync()


def make_run(scene):
    """A Run, compiled and reset: a few warm-up steps (and the switching kernels) are run
    and thrown away so that no timed frame includes JIT compilation."""
    from sim.runner import Run
    return warm_up(Run(scene, SCENES_DIR, log=quiet))


class Runs:
    """The last scene's Run, handed out again for the next scene of the same body (the caller's
    ``body`` key: the same setting, element order and mode) with its level options (Run.use_levels)
    and warmed up again; any other scene gets a new Run (its kernels are the last one's: they
    do not depend on the body). A Run's build takes seconds, many bench windows under one."""

    def __init__(self):
        self.run, self.body = None, None

    def get(self, scene, body):
        if self.run is not None and body == self.body:
            self.run.use_levels(scene.levels)
            return warm_up(self.run)
        self.run, self.body = make_run(scene), body
        return self.run


def warm_up(run):
    """``run`` after warm-up steps and the switching kernels, thrown away with a reset."""
    scene = run.scene
    for _ in range(2 * scene.levels.switch_interval):
        run.step(run.current_dt())
    run.sim.warm_up()   # the pass kernels and both step paths: the active count may cross SERIAL_MAX_ACTIVE
    run.sim.stats()
    run.probe_displacements()
    run.reset()   # clears the warm-up's strains too, so the first switch pass sees none
    sync()
    return run


def switching_seconds(sim, blocks=5):
    """Wall seconds a run spent switching: its passes run from the host (sim.switch_seconds), and
    an estimate for those whose marks ran inside the serial steps' launch (sim.passes_in_launch),
    which no clock can split from the steps: their number times the cost of a pass measured on the
    run's final active set (full and light passes in the run's proportion), as the difference
    between the steps with their passes inside the launch and the plain serial steps (blocks
    alternated, medians). None when the measurement switched something (the launch stops
    there), so the estimate is missing rather than wrong."""
    from sim.simulator import NEVER

    if not sim.passes_in_launch:
        return sim.switch_seconds
    dt, interval, cycle = sim.last_dt, sim.switch_interval, sim.cycle_steps
    steps = cycle * -(-8 * interval // cycle)   # whole cycles
    multirate = int(sim.time_stepping is not None and sim.time_stepping.mode == "multirate")
    serial = sim.kernels["advance_serial"]
    plain, fused = [], []
    for _ in range(blocks):
        plain.append(time_call(lambda: serial(dt, steps, 0, 0, multirate, 0, NEVER, interval, 0, 1), 1))
        began = time.perf_counter()
        taken, _, _, passes, _ = serial(dt, steps, 0, 0, multirate, 0, 0, interval, sim.pass_count,
                                        sim.switching.full_every)
        sync()
        fused.append(time.perf_counter() - began)
        if taken < steps:
            return None
    per_pass = (np.median(fused) - np.median(plain)) / passes
    return sim.switch_seconds + sim.passes_in_launch * max(per_pass, 0.0)


def richardson(q, rate=None):
    """(extrapolation of q[-1] from its last pair of levels, the rate used) for values at halving
    mesh sizes; rate None: observed from the last three."""
    observed = math.log2((q[-2] - q[-3]) / (q[-1] - q[-2])) if rate is None else rate
    return q[-1] + (q[-1] - q[-2]) / (2.0 ** observed - 1.0), observed


def quartiles(values):
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return dict(median=float("nan"), q1=float("nan"), q3=float("nan"))
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return dict(median=float(med), q1=float(q1), q3=float(q3))


def time_call(fn, repeat):
    sync()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    sync()
    return (time.perf_counter() - t0) / repeat


def machine_info(backend):
    info = dict(date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                platform=platform.platform(), processor=platform.processor() or platform.machine(),
                python=platform.python_version(), cpu_count=os.cpu_count(), numpy=np.__version__, **backend)
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    if hasattr(os, "getloadavg"):
        info["load_average_start"] = list(os.getloadavg())
    return info


def git_commit(own_files=()):
    """HEAD and the files changed against it, leaving out ``own_files`` (path prefixes: the
    benchmark's outputs, which a run rewrites)."""
    git = lambda *a: subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout  # noqa: E731
    changed = [line[3:] for line in git("status", "--porcelain").splitlines()
               if not any(line[3:].startswith(p) for p in own_files)]
    return dict(commit=git("rev-parse", "HEAD").strip(), changed_files=changed)


def cheapest_within(runs, target, error, cost):
    """The run of ``runs`` of least ``cost(run)`` whose ``|error(run)|`` is within ``target``, or None:
    the equal-accuracy selection of every benchmark."""
    reaching = [run for run in runs if abs(error(run)) <= target]
    return min(reaching, key=cost) if reaching else None


def write_results(out_dir, name, results, write_markdown, plot):
    """``results`` as ``out_dir/name.json``, with its ``name.md`` and ``name.png``."""
    results = to_jsonable(results)
    with open(os.path.join(out_dir, f"{name}.json"), "w") as handle:
        json.dump(results, handle, indent=1)
    write_markdown(results, os.path.join(out_dir, f"{name}.md"))
    plot(results, os.path.join(out_dir, f"{name}.png"))
    return results


def to_jsonable(value):
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.generic):   # numpy scalars: bool_, integers, floats
        return to_jsonable(value.item())
    if isinstance(value, float):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    return value
