"""How long the kernels take to compile, cold and cached, and what a launch costs.

    python bench/compile_times.py [--element quadratic] [--precision f32] [--arch cpu]

Every kernel of one configuration (element order, precision, backend) is called once on a small
body, in a fresh process with an empty Taichi offline cache (cold), then again in a fresh
process on the cache it left (warm). A kernel's first call is split into Taichi building its
IR from Python (materialize) and the rest (compiling, or loading from the cache, and running).
Kernels do not depend on the mesh, so a small box exercises every one of them: the features
(colliders, surface samples, loads, moved vertices, pressure) are run-time data. Then: the
set-up of the default cantilever from ``main.py``'s start to its first step and to the end of
its first frame, cold and warm; and the launch cost of a kernel with 40 ndarray arguments
called through Taichi and through sim.launch. (That another mesh compiles nothing, in the
same process or in another, is tests/test_compile_once.py's.)
Writes bench/compile_times.json and prints a table.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PYTHON = sys.executable


def kernel_calls(element, precision, arch):
    """In this process: every kernel of the configuration once; returns [(kernel, materialize s, first call s)]."""
    import dataclasses

    import numpy as np
    from taichi.lang import kernel_impl

    records = {}
    original_call, original_materialize = kernel_impl.Kernel.__call__, kernel_impl.Kernel.materialize

    def materialize(self, key=None, args=None, arg_features=None):
        fresh = key not in self.compiled_kernels
        began = time.perf_counter()
        result = original_materialize(self, key, args, arg_features)
        if fresh:
            records.setdefault(self.func.__name__ + f"#{key[1] if key else 0}", [0.0, 0.0])[0] += \
                time.perf_counter() - began
        return result

    def call(self, *args, **kwargs):
        instance, _ = self.mapper.lookup(kernel_impl._process_args(self, args, kwargs))
        name = self.func.__name__ + f"#{instance}"
        began = time.perf_counter()
        result = original_call(self, *args, **kwargs)
        if name not in records or records[name][1] == 0.0:
            records.setdefault(name, [0.0, 0.0])[1] = time.perf_counter() - began
        return result

    kernel_impl.Kernel.materialize, kernel_impl.Kernel.__call__ = materialize, call

    sys.path.insert(0, ROOT)
    from sim.backend import init_taichi
    init_taichi(arch, precision)
    from sim.colliders import PointLoad, SphereCollider, SurfacePressure
    from sim.loading import load_scene
    from sim.runner import Run
    scene = load_scene(os.path.join(ROOT, "scenes", "cantilever.py"))
    simulation = dataclasses.replace(
        scene.simulation, frames=2, loads=(PointLoad("tip", lambda x: x[:, 0] > 0.99, (0.0, -1.0, 0.0)),
                                           SurfacePressure("top", lambda x: x[:, 1] > 0.249, 10.0)),
        prescribed=((lambda x: x[:, 0] <= 1e-9, lambda t: (0.0, 0.001 * t, 0.0)),))
    scene = dataclasses.replace(scene, geometry=dataclasses.replace(scene.geometry, cells=(4, 1, 1)),
                                levels=dataclasses.replace(scene.levels, element=element, count=2),
                                simulation=simulation,
                                colliders=(SphereCollider("ball", motion=lambda t: (0.5, 0.4 - t, 0.1), radius=0.1),))
    run = Run(scene, os.path.join(ROOT, "scenes"), cache_dir=None, log=lambda *a: None)
    sim = run.sim
    run.advance_frame()                      # the serial steps with their passes
    sim.serial_max_active = 0
    run.advance_frame()                      # one parallel launch a step, passes from the host
    sim.warm_up()                            # the mark kernel both ways, apply
    sim.switch_levels(full=False)
    run.solve_static(max_steps=32)           # a static solve's steps
    sim.compute_forces()
    sim.constrained_forces()
    sim.elastic_energy()
    sim.set_positions(sim.state.x.to_numpy())
    sim.set_active(np.asarray(run.tree.tet_level == 0))
    return [(name, values[0], values[1]) for name, values in records.items()]


def child(args):
    """``--child``: print the kernel calls of this process as JSON on the last line."""
    rows = kernel_calls(args.element, args.precision, args.arch)
    print(json.dumps(rows))


def run_child(args, cache):
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
    began = time.perf_counter()
    out = subprocess.run([PYTHON, __file__, "--child", "--element", args.element, "--precision", args.precision,
                          "--arch", args.arch], env=env, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1]), time.perf_counter() - began


FIRST_STEP_SCRIPT = """
import sys, time
sys.argv = ["main.py"] + sys.argv[1:]
sys.path.insert(0, {root!r})
import sim.runner as runner
original = runner.Run.advance_frame
def advance_frame(self):
    first = not getattr(runner, "_first_step_reported", False)
    if first:
        runner._first_step_reported = True
        print("FIRST_STEP", time.time(), flush=True)
    result = original(self)
    if first:
        print("FIRST_FRAME", time.time(), flush=True)
    return result
runner.Run.advance_frame = advance_frame
import main
sys.exit(main.main(sys.argv[1:]))
"""


def first_step_seconds(cache, extra=()):
    """Seconds from launching ``main.py`` (the default cantilever, headless, null renderer, one
    frame) to its first step (the set-up) and to the end of its first frame (the kernels a
    frame needs compiled or loaded, and its steps run), with Taichi's cache in ``cache``; and
    whether it printed the compile line."""
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
    began = time.time()
    out = subprocess.run([PYTHON, "-c", FIRST_STEP_SCRIPT.format(root=ROOT), "scenes/cantilever.py", "--headless",
                          "--frames", "1", "--renderer", "null", "--out", os.path.join(cache, "out"), *extra],
                         env=env, capture_output=True, text=True, check=True, cwd=ROOT)
    def stamp(tag):
        return next(float(line.split()[1]) for line in out.stdout.splitlines() if line.startswith(tag))
    return stamp("FIRST_STEP") - began, stamp("FIRST_FRAME") - began, "compiling kernels" in out.stdout


def launch_overhead(arrays=40, calls=2000):
    """(us a launch through Taichi, us through sim.launch) of a kernel with ``arrays`` ndarrays."""
    code = f"""
import sys, time
sys.path.insert(0, {ROOT!r})
import taichi as ti
from sim.backend import init_taichi
init_taichi("cpu", "f32")
from sim.launch import Launch
source = "import taichi as ti\\n@ti.kernel\\ndef touch(" + ", ".join(f"a{{i}}: ti.types.ndarray()" for i in range({arrays})) + \\
    ", s: ti.f32):\\n    a0[0] += s\\n"
import tempfile, importlib, os
folder = tempfile.mkdtemp()
open(os.path.join(folder, "touch_module.py"), "w").write(source)
sys.path.insert(0, folder)
touch = importlib.import_module("touch_module").touch
arrays = {{f"a{{i}}": ti.ndarray(ti.f32, 4) for i in range({arrays})}}
bound = Launch(touch, arrays)
plain = lambda: touch(*arrays.values(), 1.0)
fast = lambda: bound(1.0)
for f in (plain, fast):
    f(); f()
best = {{}}
for name, f in (("plain", plain), ("fast", fast)):
    for _ in range(5):
        t = time.perf_counter()
        for _ in range({calls}):
            f()
        ti.sync()
        best[name] = min(best.get(name, 1e9), (time.perf_counter() - t) / {calls} * 1e6)
print(best["plain"], best["fast"])
"""
    out = subprocess.run([PYTHON, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    plain, fast = (float(v) for v in out.stdout.strip().splitlines()[-1].split())
    return plain, fast


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--element", default="quadratic", choices=["linear", "quadratic"])
    parser.add_argument("--precision", default="f32", choices=["f32", "f64"])
    parser.add_argument("--arch", default="cpu")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--out", default=os.path.join(HERE, "compile_times.json"))
    args = parser.parse_args()
    if args.child:
        return child(args)
    cache = tempfile.mkdtemp(prefix="compile-times-")
    cold, cold_wall = run_child(args, cache)
    warm, warm_wall = run_child(args, cache)
    demo_cache = tempfile.mkdtemp(prefix="compile-times-demo-")
    demo_cold, frame_cold, printed_cold = first_step_seconds(demo_cache)
    demo_warm, frame_warm, printed_warm = first_step_seconds(demo_cache)
    plain, fast = launch_overhead()
    warm_by_name = {name: (m, t) for name, m, t in warm}
    rows = sorted(((t, m, name) for name, m, t in cold), reverse=True)
    import common   # bench/common.py, beside this script
    result = dict(configuration=dict(element=args.element, precision=args.precision, arch=args.arch),
                  machine=common.machine_info(dict(arch=args.arch)),
                  git=common.git_commit(own_files=("bench/compile_times.",)),
                  kernels=[dict(kernel=name, cold_first_call_s=t, cold_materialize_s=m,
                                warm_first_call_s=warm_by_name.get(name, (0, 0))[1],
                                warm_materialize_s=warm_by_name.get(name, (0, 0))[0]) for t, m, name in rows],
                  cold_total_s=sum(t for t, _, _ in rows), warm_total_s=sum(t for _, _, t in warm),
                  cold_process_s=cold_wall, warm_process_s=warm_wall,
                  demo_first_step_cold_s=demo_cold, demo_first_step_warm_s=demo_warm,
                  demo_first_frame_cold_s=frame_cold, demo_first_frame_warm_s=frame_warm,
                  demo_compile_line_cold=printed_cold, demo_compile_line_warm=printed_warm,
                  launch_us_plain_40_arrays=plain, launch_us_bound_40_arrays=fast)
    with open(args.out, "w") as handle:
        json.dump(result, handle, indent=1)
    print(f"{args.element}, {args.precision}, {args.arch}: every kernel's first call, cold "
          f"{result['cold_total_s']:.1f} s, warm {result['warm_total_s']:.1f} s")
    print(f"{'kernel':32s} {'cold s':>8s} {'(IR from Python)':>17s} {'warm s':>8s}")
    for row in result["kernels"][:12]:
        print(f"{row['kernel']:32s} {row['cold_first_call_s']:8.2f} {row['cold_materialize_s']:17.2f} "
              f"{row['warm_first_call_s']:8.2f}")
    print(f"main.py to the cantilever's first step: cold {demo_cold:.1f} s (compile line: {printed_cold}), "
          f"warm {demo_warm:.1f} s (compile line: {printed_warm})")
    print(f"main.py to the end of the cantilever's first frame: cold {frame_cold:.1f} s, warm {frame_warm:.1f} s")
    print(f"a launch with 40 ndarrays: {plain:.0f} us through Taichi, {fast:.0f} us bound (sim.launch)")


if __name__ == "__main__":
    sys.exit(main())
