"""The default cantilever with the paper's linear elements, adaptive against the uniform
finest run (paper Fig. 2). Quadratic switching: tests/test_adaptive_quadratic.py.

Both runs use the real precomputed constants and ranges and the same frames; the
adaptive one uses the recovery indicator (Levels.recovery_tol), without which coarse tets
that bend (small mean strain, over-stiff for kinematic reasons) keep the beam too stiff.
"""
import dataclasses

import numpy as np
import pytest

from sim.backend import init_taichi
from sim.loading import load_scene
from sim.runner import Run

FRAMES = 15  # half a second: the first downswing of the tip


EARLY = 0.005  # s: strains still below Levels.recovery_floor (0.1%) at the root


def tip_history(scene, tmp_cache):
    """Tip y-displacement and active count per frame, and the active count at t = EARLY."""
    run = Run(scene, "scenes", cache_dir=tmp_cache, log=lambda *a: None)
    while run.time < EARLY:
        run.step(min(run.current_dt(), EARLY - run.time + 1e-12))
    early_active = run.sim.stats()["active"]
    tips, actives = [], []
    for _ in range(FRAMES):
        stats = run.advance_frame()
        tips.append(stats.probes["tip"][1])
        actives.append(sum(stats.active_per_level))
    return np.array(tips), np.array(actives), early_active, run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    init_taichi("cpu", "f32")
    cache = str(tmp_path_factory.mktemp("cache"))
    base = load_scene("scenes/cantilever.py")
    base = dataclasses.replace(base, simulation=dataclasses.replace(base.simulation, frames=FRAMES),
                               levels=dataclasses.replace(base.levels, element="linear"))
    uniform = dataclasses.replace(base, levels=dataclasses.replace(base.levels, mode="uniform"))
    adaptive = dataclasses.replace(base, levels=dataclasses.replace(base.levels, mode="adaptive", recovery_tol=0.1))
    return tip_history(uniform, cache), tip_history(adaptive, cache)


def test_tip_trajectory_matches_uniform_finest(runs):
    """Over the first half second the adaptive tip trajectory stays within 15% (of the
    largest deflection) of the uniform finest one; measured about 8%. The rest is the
    coarse tets left where strain varies little: linear tets lock in bending."""
    (tip_u, *_), (tip_a, *_) = runs
    assert tip_u.min() < -0.05, "the beam must actually bend"
    error = np.abs(tip_a - tip_u).max() / np.abs(tip_u).max()
    print(f"adaptive vs uniform finest tip: max difference {100 * error:.1f}% of the largest deflection")
    assert error < 0.15


def test_active_count_far_below_finest_while_strain_small(runs):
    """While the beam only starts to sag (t = 5 ms, strains ~0.1%, far inside the coarse
    ranges) the active set is at most a tenth of the finest level's tets (measured 4%);
    it refines as the root bends, and never exceeds the finest count."""
    (_, active_u, _, run_u), (_, active_a, early_a, _) = runs
    finest = run_u.tree.level_tet_count[-1]
    assert np.all(active_u == finest)
    assert early_a <= finest / 10, early_a
    assert active_a.max() > 2 * early_a, "the bending root must refine"
    assert active_a.max() <= finest
