"""Kernels compile once per configuration, whatever the body (docs/performance.md, "Compiling").

- In this process: bodies of two mesh sizes, two level counts, one and three materials, with
  and without a collider and a point load are built and stepped; from the second body on no
  kernel is materialized again (Taichi's tables of compiled kernel instances do not grow).
  No kernel and no real function calls more than one real function directly.
- Across processes, with a temporary offline cache: main.py runs the cantilever, then the same
  scene with other cells; the second run adds no file to the cache, and prints no compile line.
"""
import os
import subprocess
import sys

import numpy as np
from taichi.lang import impl

from sim.backend import direct_real_calls, init_taichi
from sim.colliders import PointLoad, SphereCollider
from sim.materials import isotropic
from sim.runner import Run
from sim.scene import Box, Levels, Scene, Simulation, regions

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def compiled_instances():
    """How many kernel instances the running Taichi program has materialized (compiled or
    loaded from the offline cache)."""
    return sum(len(kernel.compiled_kernels) for kernel in impl.get_runtime().kernels)


SOFT = isotropic(E=2.0e6, nu=0.3, density=1000.0, shear_viscosity=20.0)
STIFF = isotropic(E=8.0e6, nu=0.3, density=1200.0, name="stiff")
DENSE = isotropic(E=4.0e6, nu=0.25, density=2000.0, name="dense")


def body(cells, levels, materials=1, collider=False, load=False):
    """A cantilever scene of ``cells`` cubes and ``levels`` levels, quadratic, adaptive."""
    material = SOFT if materials == 1 else regions([SOFT, STIFF, DENSE], lambda x: np.minimum(2, (3 * x[:, 0]).astype(int)))
    simulation = Simulation(frames=2, fixed=lambda X: X[:, 0] <= 1e-9,
                            loads=(PointLoad("tip", lambda x: x[:, 0] > 0.99, (0.0, -2.0, 0.0)),) if load else ())
    colliders = (SphereCollider("ball", motion=(0.8, -0.15, 0.125), radius=0.1),) if collider else ()
    return Scene(name="reuse", geometry=Box(cells=cells, size=(1.0, 0.25, 0.25)), material=material,
                 simulation=simulation, levels=Levels(count=levels), colliders=colliders,
                 probes={"tip": lambda X: X[:, 0] >= 1.0 - 1e-9})


def step_both_paths(run):
    """Two frames: the serial steps with their passes, then one parallel launch a step."""
    run.advance_frame()
    serial = run.sim.serial_max_active
    run.sim.serial_max_active = 0
    run.advance_frame()
    run.sim.serial_max_active = serial
    return run.snapshot()


def test_a_second_body_compiles_nothing_in_the_same_process(tmp_path):
    """The first body, with a collider and a point load, compiles (or loads) every kernel a run
    uses, Taichi's own to_numpy kernels of each array type among them; then five other bodies
    (other mesh size, level count, material count, with and without the collider and the load)
    must materialize no kernel instance: the count of compiled instances stays where the first
    body left it. A fresh ti.init first, so no earlier test's kernels count."""
    init_taichi("cpu", "f32", fresh=True)
    first = Run(body((4, 1, 1), 2, collider=True, load=True), cache_dir=str(tmp_path), log=lambda *a: None)
    step_both_paths(first)
    first.sim.warm_up()
    after_first = compiled_instances()
    assert after_first > 0
    # a kernel's cache key lists its real functions in address order (sim.backend.shared_func)
    calls = direct_real_calls()
    assert calls, "the element forces are a real function on the CPU"
    several = {caller: names for caller, names in calls.items() if len(names) > 1}
    assert not several, f"callers of more than one real function, whose cache keys vary from run to run: {several}"
    for cells, levels, materials, collider, load in (((6, 2, 1), 2, 1, False, False), ((4, 1, 1), 3, 1, False, False),
                                                     ((3, 1, 1), 2, 3, False, False), ((5, 1, 1), 2, 1, True, False),
                                                     ((5, 1, 2), 2, 1, False, True)):
        run = Run(body(cells, levels, materials, collider, load), cache_dir=str(tmp_path), log=lambda *a: None)
        snapshot = step_both_paths(run)
        run.sim.warm_up()
        assert np.isfinite(snapshot.x).all()
        assert compiled_instances() == after_first, (
            f"cells {cells}, {levels} levels, {materials} materials, collider {collider}, load {load}: "
            f"{compiled_instances() - after_first} kernel instance(s) more")


SCENE_WITH_CELLS = """\
import dataclasses
from sim.loading import load_scene
from sim.scene import Box
BASE = load_scene({path!r})
SCENE = dataclasses.replace(BASE, geometry=dataclasses.replace(BASE.geometry, cells={cells}))
"""


def run_main(scene, cache, out):
    env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=str(cache))
    result = subprocess.run([sys.executable, os.path.join(ROOT, "main.py"), str(scene), "--headless", "--frames", "1",
                             "--renderer", "null", "--out", str(out)], env=env, capture_output=True, text=True,
                            timeout=600, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def cache_files(cache):
    return {path.name for path in cache.rglob("*.tic")}


def test_another_mesh_size_compiles_nothing_in_another_process(tmp_path):
    """main.py runs the default cantilever with an empty offline cache (it compiles, printing the
    compile line first), then the same scene at 12 x 3 x 3 cubes: that run adds no file to the
    cache and prints no compile line."""
    cache = tmp_path / "ticache"
    cantilever = os.path.join(ROOT, "scenes", "cantilever.py")
    first = run_main(cantilever, cache, tmp_path / "first")
    assert "compiling kernels (quadratic, f32, cpu)" in first
    files = cache_files(cache)
    assert files, "the first run must leave its kernels in the cache"
    bigger = tmp_path / "bigger.py"
    bigger.write_text(SCENE_WITH_CELLS.format(path=cantilever, cells=(12, 3, 3)))
    second = run_main(bigger, cache, tmp_path / "second")
    assert "compiling kernels" not in second
    assert cache_files(cache) == files, f"new kernels in the cache: {sorted(cache_files(cache) - files)}"
