"""sim.launch: a kernel bound to a body's arrays gives the same bits as the kernel called
through Taichi, from its first call on and with the arrays' contents changed between calls."""
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

RUN = """
import sys
sys.path.insert(0, {root!r})
import numpy as np
from sim.backend import init_taichi
init_taichi("cpu", "f32")
from sim.loading import load_scene
from sim.runner import Run
import dataclasses
scene = load_scene({root!r} + "/scenes/cantilever.py")
scene = dataclasses.replace(scene, geometry=dataclasses.replace(scene.geometry, cells=(4, 1, 1)))
run = Run(scene, cache_dir=None, log=lambda line: None)
for _ in range(3):
    run.advance_frame()
run.set_velocities(np.full((run.tree.vertex_count, 3), 0.01))   # new contents, the same arrays
for _ in range(2):
    run.advance_frame()
snap = run.snapshot()
np.save(sys.argv[1], np.concatenate([snap.x, snap.v]))
"""


def test_bound_launches_give_the_bits_of_plain_calls(tmp_path):
    """The same short adaptive run, once with every kernel called through Taichi
    ($ADAPTIVE_FEM_PLAIN_LAUNCH) and once through sim.launch's reused launch contexts."""
    results = {}
    for name, plain in (("plain", "1"), ("bound", "")):
        env = dict(os.environ, ADAPTIVE_FEM_PLAIN_LAUNCH=plain)
        out = tmp_path / f"{name}.npy"
        subprocess.run([sys.executable, "-c", RUN.format(root=ROOT), str(out)], env=env, check=True, timeout=600)
        results[name] = np.load(out)
    assert np.isfinite(results["plain"]).all()
    assert results["plain"].tobytes() == results["bound"].tobytes()


def test_a_launch_names_what_it_takes():
    from sim.backend import init_taichi
    init_taichi("cpu", "f32")
    from sim.arrays import zeros
    from sim.launch import Launch, LaunchError
    from sim.active_set import resolve_hanging_kernel

    with pytest.raises(LaunchError, match="no array or template value named"):
        Launch(resolve_hanging_kernel, dict(x=zeros(4, element=(3,))))


def test_arrays_of_an_earlier_program_cannot_touch_the_next():
    """init_taichi detaches the arrays of the program it replaces (sim.arrays.forget_arrays):
    using one afterwards raises, and collecting it leaves the new program's arrays intact
    (Taichi 1.7 would free them by address through the new program)."""
    import gc

    from sim.arrays import zeros
    from sim.backend import init_taichi
    init_taichi("cpu", "f32")
    earlier = [zeros(64 + i, element=(3,)) for i in range(50)]
    init_taichi("cpu", "f32", fresh=True)
    later = [zeros(64 + i, element=(3,)) for i in range(50)]
    for i, array in enumerate(later):
        array.from_numpy(np.full((64 + i, 3), i, np.float32))
    with pytest.raises(AttributeError):
        earlier[0].to_numpy()
    del earlier
    gc.collect()
    for i, array in enumerate(later):
        assert array.to_numpy().shape == (64 + i, 3)
        assert (array.to_numpy() == i).all()
