"""The kernels on a GPU-style backend: Vulkan (Mesa's lavapipe on a machine without a GPU).

Nothing in the pipeline may assume the CPU: no real functions (shared functions are inlined
there), no serial launches (one parallel launch a step), other float rounding. A uniform
quadratic body and an adaptive quadratic body pressed by a collider run 2 frames on
``--arch vulkan`` in a process of their own, and on the CPU. Expected: the uniform tip equals the
CPU run's within 1e-4 relative (the same arithmetic in another order: f32 round-off over
about 150 steps); the adaptive run stays finite and its tip is within 1 % of the CPU run's
deflection (switching decided a step apart amplifies round-off).

Skips only where no Vulkan driver is installed and CI is unset; under CI (.ci/run installs
lavapipe) a missing driver fails, as the GGUI tests do.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from sim.backend import init_taichi
from tests.system import require_vulkan

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

def run_bodies():
    """Both bodies' tip displacements over 2 frames of 1/60 s on the running backend."""
    from sim.colliders import SphereCollider
    from sim.materials import isotropic
    from sim.runner import Run
    from sim.scene import Box, Levels, Scene, Simulation
    results = {}
    ball = SphereCollider("ball", motion=(0.85, -0.12, 0.125), radius=0.1)   # the tip reaches it in the first frame
    for name, levels, colliders in (("uniform", Levels(count=2, mode="uniform", uniform_level=1), ()),
                                    ("adaptive", Levels(count=2), (ball,))):
        scene = Scene(name=name, geometry=Box(cells=(4, 1, 1), size=(1.0, 0.25, 0.25)),
                      material=isotropic(E=2.0e6, nu=0.3, density=1000.0, shear_viscosity=20.0),
                      simulation=Simulation(frames=2, frame_time=1 / 60, fixed=lambda X: X[:, 0] <= 1e-9,
                                            gravity=(0.0, -120.0, 0.0)),
                      levels=levels, colliders=colliders, probes={"tip": lambda X: X[:, 0] >= 1.0 - 1e-9})
        run = Run(scene, cache_dir=None, log=lambda *a: None)
        for _ in range(2):
            run.advance_frame()
        x = run.snapshot().x
        results[name] = dict(tip=[float(v) for v in run.probe_displacements()["tip"]], finite=bool((x == x).all()),
                             active=int(run.snapshot().tet_active.sum()))
    return results


# The Vulkan run in its own process: a Taichi program runs one backend.
SCRIPT = """
import json, sys
sys.path.insert(0, {root!r})
from sim.backend import init_taichi
info = init_taichi("vulkan", "f32")
from tests.test_vulkan import run_bodies
print("RESULT", json.dumps(dict(run_bodies(), backend=info["backend"])))
"""


@pytest.fixture(scope="module")
def vulkan_and_cpu():
    require_vulkan()
    out = subprocess.run([sys.executable, "-c", SCRIPT.format(root=ROOT)], capture_output=True, text=True,
                         timeout=900, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    vulkan = json.loads(next(line for line in out.stdout.splitlines() if line.startswith("RESULT "))[len("RESULT "):])
    assert vulkan["backend"] == "vulkan", f"Taichi fell back to {vulkan['backend']}: no Vulkan device"
    init_taichi("cpu", "f32")
    return vulkan, run_bodies()


def test_uniform_run_on_vulkan_matches_the_cpu(vulkan_and_cpu):
    vulkan, cpu = vulkan_and_cpu
    a, b = np.array(vulkan["uniform"]["tip"]), np.array(cpu["uniform"]["tip"])
    assert np.abs(b[1]) > 1e-3, "the beam must have bent for the comparison to mean anything"
    assert np.abs(a - b).max() <= 1e-4 * np.abs(b).max(), (a, b)


def test_adaptive_run_with_a_collider_on_vulkan_stays_within_1_percent_of_the_cpu(vulkan_and_cpu):
    vulkan, cpu = vulkan_and_cpu
    assert vulkan["adaptive"]["finite"] and cpu["adaptive"]["finite"]
    a, b = np.array(vulkan["adaptive"]["tip"]), np.array(cpu["adaptive"]["tip"])
    assert np.abs(b[1]) > 1e-3
    assert np.abs(a - b).max() <= 1e-2 * np.abs(b).max(), (a, b, vulkan["adaptive"]["active"], cpu["adaptive"]["active"])
