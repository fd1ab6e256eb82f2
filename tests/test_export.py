"""``main.py --export-mesh``: one PLY per frame that trimesh loads back as the run's surface.

main.main runs in-process with ``sim.runner.Run`` wrapped so the test can reach the run
main.py drove: after the last frame, ``run.surface()`` is what the last PLY must hold once
its per-face duplicate corners are merged. Two scenes cover both surface kinds: the
cantilever (the closed surface of the active tets, refined near the wall by frame 2) and
the rubber ball (a sphere embedded in its voxels).
"""
import os

import numpy as np
import pytest
import trimesh

import main
import sim.runner

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FRAMES = 2


@pytest.fixture
def recorded_runs(monkeypatch):
    """The Run objects main.main creates, in order."""
    runs = []

    class RecordedRun(sim.runner.Run):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            runs.append(self)

    monkeypatch.setattr(sim.runner, "Run", RecordedRun)
    return runs


@pytest.mark.parametrize("scene, euler_number", [("cantilever", 2), ("rubber_ball", 2)])
def test_exported_mesh_loads_back(tmp_path, monkeypatch, capsys, recorded_runs, scene, euler_number):
    monkeypatch.chdir(ROOT)  # as a user runs main.py
    out = tmp_path / scene
    status = main.main([os.path.join(ROOT, "scenes", f"{scene}.py"), "--headless", "--renderer", "null",
                        "--no-video", "--frames", str(FRAMES), "--export-mesh", "--out", str(out)])
    assert status == 0, capsys.readouterr().err
    (run,) = recorded_runs
    mesh_dir = out / "mesh"
    names = sorted(os.listdir(mesh_dir))
    assert names == [f"surface_{frame:05d}.ply" for frame in range(1, FRAMES + 1)], names  # no temp files left

    loaded = trimesh.load(mesh_dir / names[-1], process=False)
    positions, triangles, _ = run.surface()
    merged = trimesh.Trimesh(positions, triangles, process=True)
    distinct = len(np.unique(np.asarray(positions, np.float64), axis=0))
    assert len(loaded.vertices) == len(merged.vertices) == distinct, (
        f"PLY has {len(loaded.vertices)} vertices, the merged surface {len(merged.vertices)}, "
        f"{distinct} distinct positions")
    assert len(loaded.faces) == len(triangles)
    # f32 positions written as PLY floats: equal to the run's up to f32 rounding
    assert np.allclose(np.sort(loaded.vertices, axis=0), np.sort(merged.vertices, axis=0), atol=1e-6)
    assert loaded.is_watertight and loaded.euler_number == euler_number, (
        f"watertight {loaded.is_watertight}, Euler number {loaded.euler_number}")
    first = trimesh.load(mesh_dir / names[0], process=False)
    assert first.vertices[:, 1].min() > loaded.vertices[:, 1].min(), "the exported frames do not follow the fall"
