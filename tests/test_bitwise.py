"""Runs repeat bitwise: the default cantilever against a recorded reference, and after ``reset``.

The reference (tests/data/cantilever_30_frames.npz) is 30 frames of the default cantilever
with the paper's linear elements, adaptive, multi-rate. Any change that alters a result of
that path shows up here. Bitwise holds for one build on one processor (Taichi compiles with
fast math for the host's instruction set), so on another processor the run is compared with
a tolerance instead, and the test says so. Regenerate deliberately, when a change is meant
to alter results, with ``python tests/test_bitwise.py --record`` and say why in the commit
(the history of the reference is in the commit log).
"""
import csv
import dataclasses
import hashlib
import json
import os
import platform
import sys
import tempfile

import numpy as np
import pytest
import taichi as ti

from sim.backend import init_taichi
from sim.simulator import SERIAL_MAX_ACTIVE

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REFERENCE = os.path.join(ROOT, "tests", "data", "cantilever_30_frames.npz")
FRAMES = 30
# Another processor: the tip may differ by round-off amplified over 8,000 steps and by a
# switch decided a step apart (2.9e-3 measured between an Intel Xeon and an AMD EPYC); on the
# reference's own processor every bit is compared.
OTHER_MACHINE_TIP_TOL = 1e-2   # of the largest tip deflection


def machine_signature():
    """Processor model and instruction-set flags, Taichi and Python versions: what the bits depend on."""
    cpu = ""
    try:
        with open("/proc/cpuinfo") as handle:
            lines = handle.read().splitlines()
        cpu = next((l for l in lines if l.startswith("model name")), "") + next((l for l in lines if l.startswith("flags")), "")
    except OSError:
        cpu = platform.processor()
    text = f"{cpu}|{ti.__version__}|{platform.python_version()}|{np.__version__}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def linear(scene):
    """The scene with the paper's linear elements (the reference's element order)."""
    return dataclasses.replace(scene, levels=dataclasses.replace(scene.levels, element="linear"))


def run_rows(run, frames):
    """Stats rows of ``frames`` frames without the wall-time column."""
    rows = []
    for _ in range(frames):
        row = run.advance_frame().row()
        row.pop("step_ms")
        rows.append(row)
    return rows


@pytest.fixture(scope="module")
def cantilever():
    init_taichi("cpu", "f32")
    from sim.loading import load_scene
    from sim.runner import Run
    scene = linear(load_scene(os.path.join(ROOT, "scenes", "cantilever.py")))
    run = Run(scene, os.path.join(ROOT, "scenes"), cache_dir=tempfile.mkdtemp(prefix="bitwise-cache-"),
              log=lambda *a: None)
    run.sim.serial_max_active = SERIAL_MAX_ACTIVE   # the CPU default (tests/conftest.py sets 0)
    return run


def tip_series(rows):
    return np.array([float(r["tip_dy"]) for r in rows])


def test_default_cantilever_matches_the_recorded_reference(cantilever):
    run = cantilever
    run.reset()
    rows = run_rows(run, FRAMES)
    snap = run.snapshot()
    ref = np.load(REFERENCE)
    ref_rows = json.loads(str(ref["rows"]))
    rows = [{key: row[key] for key in ref_rows[0]} for row in rows]   # the columns it recorded (stats.csv grows)
    if str(ref["machine"]) == machine_signature():
        assert rows == ref_rows, next(f"frame {a['frame']}: {a} != {b}" for a, b in zip(rows, ref_rows) if a != b)
        assert np.array_equal(snap.x, ref["x"]), f"positions differ by up to {np.abs(snap.x - ref['x']).max():.3g} m"
        assert np.array_equal(snap.v, ref["v"]), f"velocities differ by up to {np.abs(snap.v - ref['v']).max():.3g} m/s"
    else:
        tip, ref_tip = tip_series(rows), tip_series(ref_rows)
        error = np.abs(tip - ref_tip).max() / np.abs(ref_tip).max()
        print(f"another processor than the reference's: tip differs by {error:.2e} of its largest value")
        assert error < OTHER_MACHINE_TIP_TOL


def test_reset_then_run_repeats_the_first_run_bitwise(cantilever):
    """reset clears all state (strains and switching scratch included): a second run repeats the first."""
    run = cantilever
    runs = []
    for _ in range(2):
        run.reset()
        rows = run_rows(run, 12)
        runs.append((rows, run.snapshot().x.copy(), run.snapshot().v.copy()))
    (rows_a, x_a, v_a), (rows_b, x_b, v_b) = runs
    assert rows_a == rows_b
    assert np.array_equal(x_a, x_b) and np.array_equal(v_a, v_b)


def test_use_levels_takes_effect_and_going_back_repeats_the_run_bitwise(cantilever):
    """Run.use_levels (the benchmark's sweep on one Run): other switching options change the run,
    the built ones again repeat it bitwise, and what the kernels were built from cannot change."""
    run = cantilever
    built = run.scene.levels
    run.reset()
    first = run_rows(run, 6)
    run.use_levels(dataclasses.replace(built, recovery_tol=0.05, max_level=1))
    other = run_rows(run, 6)
    assert all(r["active_L2"] == 0 for r in other) and other != first
    run.use_levels(built)
    assert run_rows(run, 6) == first
    with pytest.raises(ValueError, match="element"):
        run.use_levels(dataclasses.replace(built, element="quadratic"))
    assert run.scene.levels == built


def test_serial_steps_repeat_the_parallel_ones_bitwise(cantilever):
    """A CPU run of a small active set takes several steps per serial launch (Simulator
    advance_serial); one parallel launch per step must give the same bits. The serial run is
    serial throughout, whatever the active count reaches."""
    run = cantilever
    runs = []
    for serial_max in (10 ** 9, 0):
        run.sim.serial_max_active = serial_max
        run.reset()
        rows = run_rows(run, 8)
        runs.append((rows, run.snapshot().x.copy(), run.snapshot().v.copy()))
    run.sim.serial_max_active = SERIAL_MAX_ACTIVE
    (rows_a, x_a, v_a), (rows_b, x_b, v_b) = runs
    assert sum(r["steps"] for r in rows_a) > 1000 and sum(r["refinements"] for r in rows_a) > 0   # it switched
    assert rows_a == rows_b
    assert np.array_equal(x_a, x_b) and np.array_equal(v_a, v_b)


# A soft block thrown onto the ground: contact, friction and refinement at the impact (12
# refinements measured, no coarsening in 100 frames), adaptive quadratic elements.
DROP_SCENE = """\
from sim.materials import isotropic
from sim.scene import Box, Levels, Scene, Simulation
SCENE = Scene(
    name="drop",
    geometry=Box(cells=(2, 1, 1), size=(0.2, 0.1, 0.1), origin=(0.0, 0.03, 0.0)),
    material=isotropic(E=2.0e4, nu=0.3, density=1000.0, shear_viscosity=0.5),
    simulation=Simulation(frames=100, ground_height=0.0, ground_friction=0.4, initial_velocity=(0.6, -0.5, 0.0)),
    levels=Levels(count=2, recovery_tol=0.05),
)
"""


def test_thread_count_changes_no_bit(tmp_path):
    """What is promised: on one machine and one build, a CPU run gives the same bits whatever
    the thread count (sums are gathered in a fixed order, nothing depends on scheduling). Checked
    with 1, 2 and 4 threads (TI_CPU_MAX_NUM_THREADS; 4 on 2 cores too), adaptive quadratic with
    ground contact and friction, 100 frames: every stats.csv value and the last frame's volume
    mesh (positions, velocities, levels) agree bitwise, and the run did switch and touch down."""
    import subprocess

    import meshio

    scene = tmp_path / "drop.py"
    scene.write_text(DROP_SCENE)
    results, processes = [], {}
    for threads in (1, 2, 4):   # side by side: most of a run is one thread building kernels
        env = dict(os.environ, TI_CPU_MAX_NUM_THREADS=str(threads))
        with open(tmp_path / f"threads_{threads}.err", "w") as err:   # a file: a full pipe would stall a run
            processes[threads] = subprocess.Popen(
                [sys.executable, os.path.join(ROOT, "main.py"), str(scene), "--headless", "--renderer", "null",
                 "--no-video", "--export", "vtu", "--out", str(tmp_path / f"threads_{threads}")],
                env=env, stdout=subprocess.DEVNULL, stderr=err)
    for threads, process in processes.items():
        assert process.wait(timeout=600) == 0, (tmp_path / f"threads_{threads}.err").read_text()[-3000:]
    for threads in (1, 2, 4):
        out = tmp_path / f"threads_{threads}"
        with open(out / "stats.csv") as handle:
            rows = [{k: v for k, v in row.items() if k != "step_ms"} for row in csv.DictReader(handle)]
        last = meshio.read(out / "volume" / "volume_00100.vtu")
        results.append((rows, last))
    (rows, mesh), others = results[0], results[1:]
    assert len(rows) == 100
    assert sum(int(r["refinements"]) for r in rows) > 0, "the run never switched: the test would not cover switching"
    assert min(float(r["momentum_y"]) for r in rows) < 0 < max(float(r["momentum_y"]) for r in rows), \
        "the block never bounced off the ground"
    for threads, (other_rows, other_mesh) in zip((2, 4), others):
        assert other_rows == rows, next(f"{threads} threads, frame {a['frame']}: {a} != {b}"
                                        for a, b in zip(other_rows, rows) if a != b)
        assert np.array_equal(other_mesh.points, mesh.points), threads
        assert np.array_equal(other_mesh.point_data["velocity"], mesh.point_data["velocity"]), threads
        assert np.array_equal(other_mesh.cell_data["level"][0], mesh.cell_data["level"][0]), threads


# A small cantilever: 4 x 1 x 1 cubes, two levels, adaptive quadratic, 20 frames of sagging.
SMALL_CANTILEVER = """\
from sim.materials import isotropic
from sim.scene import Box, Levels, Scene, Simulation
SCENE = Scene(
    name="small_cantilever",
    geometry=Box(cells=(4, 1, 1), size=(1.0, 0.25, 0.25)),
    material=isotropic(E=5.0e5, nu=0.3, density=1000.0, shear_viscosity=2.0),
    simulation=Simulation(frames=20, fixed=lambda X: X[:, 0] <= 1e-9),
    levels=Levels(count=2),
    probes={"tip": lambda X: X[:, 0] >= 1.0 - 1e-9},
)
"""
# f32 against f64: round-off, amplified over the run's steps (measured 4.0e-7 here, the same
# 23 refinements); the margin is for a switch decided a step apart on another machine.
PRECISION_TIP_TOL = 1e-3   # of the largest tip deflection


def test_f32_agrees_with_f64(tmp_path):
    """The production path (f32) against f64, the physics tests' precision: the tip's deflection
    over 20 frames agrees within PRECISION_TIP_TOL of its largest value, and both refine."""
    import subprocess

    scene = tmp_path / "small_cantilever.py"
    scene.write_text(SMALL_CANTILEVER)
    tips, refinements = {}, {}
    for precision in ("f32", "f64"):
        out = tmp_path / precision
        done = subprocess.run([sys.executable, os.path.join(ROOT, "main.py"), str(scene), "--headless", "--renderer",
                               "null", "--no-video", "--precision", precision, "--out", str(out)],
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        with open(out / "stats.csv") as handle:
            rows = list(csv.DictReader(handle))
        tips[precision] = np.array([float(r["tip_dy"]) for r in rows])
        refinements[precision] = sum(int(r["refinements"]) for r in rows)
    error = np.abs(tips["f32"] - tips["f64"]).max() / np.abs(tips["f64"]).max()
    print(f"f32 against f64: tip differs by {error:.2e} of its largest deflection {np.abs(tips['f64']).max():.4f} m; "
          f"refinements {refinements}")
    assert np.abs(tips["f64"]).max() > 0.01 and refinements["f64"] > 0
    assert error < PRECISION_TIP_TOL


def record():
    init_taichi("cpu", "f32")
    sys.path.insert(0, ROOT)
    from sim.loading import load_scene
    from sim.runner import Run
    scene = linear(load_scene(os.path.join(ROOT, "scenes", "cantilever.py")))
    run = Run(scene, os.path.join(ROOT, "scenes"), cache_dir=tempfile.mkdtemp(), log=lambda *a: None)
    rows = run_rows(run, FRAMES)
    snap = run.snapshot()
    np.savez(REFERENCE, x=snap.x, v=snap.v, rows=json.dumps(rows), machine=machine_signature())
    print(f"wrote {REFERENCE}: tip {rows[-1]['tip_dy']} m after {FRAMES} frames")


if __name__ == "__main__":
    if "--record" in sys.argv:
        record()
