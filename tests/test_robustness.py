"""Robustness: blow-up diagnosis, inversion recovery, interrupts, determinism, long runs.
Input fuzzing is in tests/test_fuzz.py.

What runs where:
- in this process (one ti.init, f32 like main.py's default): a small cantilever Run and a small
  rubber ball Run, each compiled once and reused (reset) by the health checks, the crush and the
  10,000-step runs;
- in subprocesses: main.main through a small wrapper script (below) that can make a run
  unstable from a given frame, slow the precompute cache write down so a SIGINT lands in it,
  and dump the final positions and velocities for the determinism comparison.
"""
import csv
import os
import re
import signal
import subprocess
import sys
import time

import imageio.v2 as imageio_v2
import imageio.v3 as iio
import numpy as np
import pytest

from sim.backend import init_taichi
from sim.simulator import SERIAL_ENV, SERIAL_MAX_ACTIVE

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAIN_TIMEOUT = 240  # s, any one subprocess; a hang fails the test instead of stalling the suite

# The small cantilever of the subprocess tests: 4 x 1 x 1 cubes (24 tets), two levels.
CANTILEVER_SCENE = """\
from sim.materials import isotropic
from sim.scene import Box, Levels, Render, Scene, Simulation
SCENE = Scene(
    name="robust_cantilever",
    geometry=Box(cells={cells}, size=(1.0, 0.25, 0.25)),
    material=isotropic(E=2.0e6, nu=0.3, density=1000.0, shear_viscosity=20.0),
    simulation=Simulation(frames=20, fixed=lambda X: X[:, 0] <= 1e-9),
    levels=Levels(count=2),
    render=Render(resolution=(64, 48), camera_position=(0.55, 0.25, 1.9), camera_lookat=(0.5, -0.1, 0.125)),
    probes={{"tip": lambda X: X[:, 0] >= 1.0 - 1e-9}},
)
"""

WRAPPER = r'''
"""main.main with test hooks, chosen by environment variables (tests/test_robustness.py)."""
import os
import signal
import sys
import time

# Ctrl+C as in a shell, whatever the test process passed on: a child inherits an ignored or
# blocked SIGINT, and after the full suite the SIGINT tests' children ignored it (they passed
# alone and in every subset tried); the line on stderr says when that happened.
inherited = signal.getsignal(signal.SIGINT), signal.pthread_sigmask(signal.SIG_BLOCK, [])
if inherited[0] is not signal.default_int_handler or signal.SIGINT in inherited[1]:
    print(f"ROBUST: SIGINT was inherited as {inherited[0]}, blocked: {signal.SIGINT in inherited[1]}", file=sys.stderr)
signal.signal(signal.SIGINT, signal.default_int_handler)
signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])

sys.path.insert(0, sys.argv[1])
import numpy as np  # noqa: E402

import main  # noqa: E402
from sim.runner import Run  # noqa: E402

runs = []
plain_init = Run.__init__
if os.environ.get("ROBUST_CACHE_DIR"):  # the precompute cache in the test's folder, not the project's
    import sim.runner

    sim.runner.prepare_body.__defaults__ = (".", os.environ["ROBUST_CACHE_DIR"], print)
    plain_init.__defaults__ = (".", os.environ["ROBUST_CACHE_DIR"], print)   # scene_dir, cache_dir, log


def init(self, *args, **kwargs):
    plain_init(self, *args, **kwargs)
    runs.append(self)


Run.__init__ = init

unstable_from = int(os.environ.get("ROBUST_UNSTABLE_FROM_FRAME", "0"))
if unstable_from:
    import dataclasses

    from sim.simulator import TimeStepping

    @dataclasses.dataclass(frozen=True)
    class UnstableStepping(TimeStepping):
        def dt_for(self, finest_level):  # 4x the scene's step (1.6x the stable limit)
            return 4.0 * super().dt_for(finest_level)

        def finest_step(self, active_levels):
            return 4.0 * super().finest_step(active_levels)

    plain_advance = Run.advance_frame

    def advance_frame(self):
        if self.frame == unstable_from - 1:  # from that frame on: a genuine explicit instability
            self.sim.time_stepping = UnstableStepping(**vars(self.sim.time_stepping))
        return plain_advance(self)

    Run.advance_frame = advance_frame

if os.environ.get("ROBUST_SLOW_CACHE_SAVE"):
    def savez(stream, **arrays):  # the cache write starts, then takes "forever": SIGINT lands in it
        stream.write(b"PK\x03\x04 the first bytes of the archive")
        stream.flush()
        print("ROBUST: writing the cache", flush=True)
        time.sleep(300)

    np.savez = savez

status = main.main(sys.argv[2:])
if os.environ.get("ROBUST_DUMP") and runs:
    np.save(os.environ["ROBUST_DUMP"], np.concatenate([runs[-1].snapshot().x, runs[-1].snapshot().v]))
sys.exit(status)
'''


# ------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def wrapper(tmp_path_factory):
    path = tmp_path_factory.mktemp("wrapper") / "robust_main.py"
    path.write_text(WRAPPER)
    return path


def write_cantilever(folder, cells=(4, 1, 1)):
    path = folder / "robust_cantilever.py"
    path.write_text(CANTILEVER_SCENE.format(cells=cells))
    return path


def start_main(wrapper, args, cwd=ROOT, env=None):
    """main.main(args) in a subprocess through the wrapper; stdout and stderr as text pipes."""
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", ROBUST_CACHE_DIR=str(wrapper.parent / "cache"))
    full_env.update(env or {})
    return subprocess.Popen([sys.executable, str(wrapper), ROOT, *[str(a) for a in args]], cwd=cwd, env=full_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(process, timeout=MAIN_TIMEOUT):
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f"main did not finish in {timeout} s; stderr:\n{err[-3000:]}")
    return process.returncode, out, err


def read_stats(path):
    """Rows of stats.csv; every row must be complete: all columns present and numeric."""
    with open(path, newline="") as handle:
        text = handle.read()
    assert text.endswith("\n"), "stats.csv ends in the middle of a row"
    rows = list(csv.DictReader(text.splitlines()))
    for row in rows:
        assert None not in row and all(v not in (None, "") for v in row.values()), f"incomplete row {row}"
        for value in row.values():
            float(value)
    assert [int(r["frame"]) for r in rows] == list(range(1, len(rows) + 1))
    return rows


def check_frames(out_dir, size=None):
    """The frame PNGs: numbered without gaps, each a complete readable image; no temp files left."""
    names = sorted(os.listdir(out_dir))
    leftovers = [n for n in names if n.startswith(".") or n.endswith((".tmp", ".partial"))]
    assert not leftovers, f"temp files left behind: {leftovers}"
    pngs = [n for n in names if re.fullmatch(r"frame_\d{5}\.png", n)]
    assert pngs == [f"frame_{i:05d}.png" for i in range(len(pngs))], pngs
    for name in pngs:
        image = iio.imread(os.path.join(out_dir, name))
        assert image.ndim == 3 and image.shape[2] in (3, 4), (name, image.shape)
        if size is not None:
            assert image.shape[:2] == (size[1], size[0]), (name, image.shape)
    return pngs


def video_frame_count(path):
    reader = imageio_v2.get_reader(str(path), format="FFMPEG")
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()


# ------------------------------------------------------------------ 1. blow-up
def test_blow_up_stops_with_status_3_a_one_line_diagnosis_and_intact_output(tmp_path, wrapper):
    """From frame 4 on the step is 4x the scene's (1.6x the stable limit of the finest active level):
    the run must stop with exit status 3 at once, say in one line which frame, which level, what dt
    against what limit and what to change, and keep every PNG and stats row written before, plus a
    video of exactly those frames."""
    scene, out = write_cantilever(tmp_path), tmp_path / "out"
    status, _, err = finish(start_main(wrapper, [scene, "--headless", "--renderer", "software", "--out", out],
                                       env={"ROBUST_UNSTABLE_FROM_FRAME": "4"}))
    assert status == 3, err
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, err
    line = errors[0]
    match = re.search(r"frame (\d+) \(t = [^)]+\): .*\(finest active level (\d+), dt ([\d.e+-]+) s, "
                      r"stable limit ([\d.e+-]+) s\); likely cause: .*lower Simulation\.dt", line)
    assert match, line
    frame, level, dt, limit = int(match[1]), int(match[2]), float(match[3]), float(match[4])
    assert frame in (4, 5), f"the instability starts in frame 4, detected in frame {frame}: {line}"
    assert level in (0, 1) and dt > limit, f"the diagnosis must show the step over the limit: {line}"
    assert str(scene) in line

    pngs = check_frames(out, size=(64, 48))
    assert len(pngs) == frame  # the initial frame and frames 1 .. frame - 1
    rows = read_stats(out / "stats.csv")
    assert len(rows) == frame - 1
    assert all(abs(float(r["tip_dy"])) < 0.2 for r in rows)  # the rows before were sane
    assert video_frame_count(out / "out.mp4") == len(pngs)


# ------------------------------------------------------------------ in-process runs
@pytest.fixture(scope="module")
def taichi_f32():
    init_taichi("cpu", "f32")


@pytest.fixture(scope="module")
def cantilever(taichi_f32, tmp_path_factory):
    """The cantilever scene at 4 x 1 x 1 cubes and two levels (24 + 192 tets), adaptive."""
    from sim.materials import isotropic
    from sim.runner import Run
    from sim.scene import Box, Levels, Scene, Simulation

    scene = Scene(name="robust_cantilever", geometry=Box(cells=(4, 1, 1), size=(1.0, 0.25, 0.25)),
                  material=isotropic(E=2.0e6, nu=0.3, density=1000.0, shear_viscosity=20.0),
                  simulation=Simulation(fixed=lambda X: X[:, 0] <= 1e-9), levels=Levels(count=2),
                  probes={"tip": lambda X: X[:, 0] >= 1.0 - 1e-9})
    return Run(scene, cache_dir=str(tmp_path_factory.mktemp("cache")), log=lambda line: None)


BALL_RADIUS = 0.2


@pytest.fixture(scope="module")
def ball(taichi_f32, tmp_path_factory):
    """The rubber ball scene's material and ground at pitch 0.1 (168 + 1344 tets), two levels, adaptive.
    It rests 2 mm above the ground; tests move it where they need it."""
    from sim.materials import isotropic
    from sim.runner import Run
    from sim.scene import Levels, Render, Scene, Simulation, Sphere

    scene = Scene(name="robust_ball",
                  geometry=Sphere(radius=BALL_RADIUS, center=(0.0, BALL_RADIUS + 0.002, 0.0), pitch=0.1,
                                  subdivisions=2),
                  material=isotropic(E=3.0e5, nu=0.4, density=1100.0, shear_viscosity=4.0, name="rubber"),
                  simulation=Simulation(ground_height=0.0, ground_friction=0.3), levels=Levels(count=2),
                  render=Render(resolution=(240, 160), camera_position=(0.0, 0.35, 1.3),
                                camera_lookat=(0.0, 0.15, 0.0)))
    return Run(scene, cache_dir=str(tmp_path_factory.mktemp("cache")), log=lambda line: None)


def jacobians(run):
    """det F of every active tet."""
    x = run.sim.state.x.to_numpy()
    active = np.flatnonzero(run.sim.state.tet_active.to_numpy())
    c = x[run.tree.tet_vertices[active]]
    Ds = np.stack([c[:, 1] - c[:, 0], c[:, 2] - c[:, 0], c[:, 3] - c[:, 0]], axis=2)
    return np.linalg.det(Ds @ run.tree.tet_Dm_inv[active])


def assert_cut(run):
    """Exactly one active tet on every root-to-leaf path."""
    tree, active = run.tree, run.sim.state.tet_active.to_numpy().astype(bool)
    t = np.arange(tree.level_tet_start[-1], tree.tet_count)
    hits = np.zeros(len(t), dtype=int)
    for _ in range(tree.level_count):
        hits += active[np.maximum(t, 0)] & (t >= 0)
        t = np.where(t >= 0, tree.tet_parent[np.maximum(t, 0)], -1)
    assert np.all(hits == 1), f"{np.sum(hits != 1)} leaves covered {set(hits.tolist())} times at step {run.step_count}"


def set_positions(run, x):
    run.set_positions(x)


def set_velocities(run, v):
    run.set_velocities(v)


def last_degree_of_freedom(run):
    """The highest-numbered used vertex that does not hang (a hanging one follows its masters)."""
    snap = run.snapshot()
    return np.flatnonzero(snap.vertex_used & ~snap.vertex_hanging)[-1]


# ------------------------------------------------------------------ check_health, each branch
def test_health_check_catches_each_kind_of_divergence(cantilever):
    from sim.runner import INVERTED_FRAMES, BlowUp

    run = cantilever
    # an unbounded load: gravity 1e6 m/s^2 tears the beam apart within the first frame
    run.reset()
    run.sim.set_gravity((0.0, -1.0e6, 0.0))
    try:
        stats = run.advance_frame()
        with pytest.raises(BlowUp, match=r"^frame 1 \(t = .*(move apart|non-finite).*finest active level \d.*"
                                         r"lower Simulation\.dt"):
            run.check_health(stats)
    finally:
        run.sim.set_gravity((0.0, -9.81, 0.0))

    # one vertex flying off its neighbours at 10x the wave speed (7.5x relative to the mean of its tets)
    run.reset()
    stats = run.advance_frame()
    run.check_health(stats)
    v = run.sim.state.v.to_numpy()
    v[last_degree_of_freedom(run)] = (0.0, 10.0 * run.wave_speed, 0.0)
    set_velocities(run, v)
    with pytest.raises(BlowUp, match=r"move apart at .* m/s, over 4x the elastic wave speed"):
        run.check_health(stats)

    # a NaN position
    run.reset()
    stats = run.advance_frame()
    x = run.sim.state.x.to_numpy()
    x[last_degree_of_freedom(run), 1] = np.nan
    set_positions(run, x)
    with pytest.raises(BlowUp, match="non-finite") as caught:
        run.check_health(stats)
    assert "\n" not in str(caught.value)

    # every tet inverted (the beam mirrored through its mid-plane): tolerated for
    # INVERTED_FRAMES - 1 frames (the inversion treatment may still recover), then a blow-up
    run.reset()
    stats = run.advance_frame()
    rest = run.sim.state.x.to_numpy()
    mirrored = rest * np.array([1.0, -1.0, 1.0], dtype=rest.dtype) + np.array([0, 0.25, 0], dtype=rest.dtype)
    set_positions(run, mirrored)
    assert run.inverted_fraction() == 1.0
    for _ in range(INVERTED_FRAMES - 1):
        run.check_health(stats)
    set_positions(run, rest)  # one good frame resets the count
    run.check_health(stats)
    set_positions(run, mirrored)
    for _ in range(INVERTED_FRAMES - 1):
        run.check_health(stats)
    with pytest.raises(BlowUp, match=f"stayed inverted for {INVERTED_FRAMES} frames"):
        run.check_health(stats)
    run.reset()


def test_a_fast_body_is_not_a_blow_up(ball):
    """A body moving as a whole faster than its wave speed (37 m/s here) is not diverging: only the
    vertices' motion relative to each other counts. (The first check compared absolute speeds and
    stopped a thrown or long-falling soft body, and the stable 15 m/s ball impact below.)"""
    run = ball
    run.reset()
    assert run.wave_speed < 50.0
    v = run.sim.state.v.to_numpy()
    v[:] = (30.0, 60.0, 0.0)  # 67 m/s, up and away from the ground
    set_velocities(run, v)
    for _ in range(2):
        run.check_health(run.advance_frame())
    assert np.linalg.norm(run.sim.state.v.to_numpy()[run.sim.active.vertex_used.to_numpy() == 1], axis=1).min() > 50.0

    run.reset()  # a hard impact, 15 m/s onto the ground, peaks above the wave speed for a few steps
    v[:] = (0.0, -15.0, 0.0)
    set_velocities(run, v)
    for _ in range(6):
        run.check_health(run.advance_frame())
    assert np.all(np.isfinite(run.sim.state.x.to_numpy()))
    run.reset()


# ------------------------------------------------------------------ 2. inversion: crush and recover
CRUSH_GRAVITY = 1000.0   # m/s^2, about 100 g, for CRUSH_FRAMES frames: the ball is pressed flat
CRUSH_FRAMES = 4
RECOVER_FRAMES = 26
# the crush must bring the height below this fraction of the diameter (measured 0.397 with the
# energy-norm recovery indicator, which refines the ball differently; 23 % of the tets invert)
CRUSHED_BELOW = 0.45
RECOVERED_EACH = 0.85    # afterwards every one of the last 10 frames is at least this tall
RECOVERED_MEAN = 0.95    # and on average this tall (the ball still rings after the release)
CRUSH_DIR = "/tmp/crush"


def test_crushed_ball_recovers_its_shape(ball):
    """The ball is pressed flat against the ground by 100 g for 4 frames (0.13 s), then released to
    normal gravity. During the crush tets invert (det F < 0); the inversion-safe stress must push
    them back: no NaN, det F > 0 for every active tet at the end, and the height of its visible
    (embedded, round) surface back near its diameter, rotation or not. The ball springs up, so the
    pictures in /tmp/crush/ move it back onto the ground; they show its shape (not asserted)."""
    from sim.output import surface_frame
    from sim.render import make_viewer

    run = ball
    run.reset()

    def frame_and_height():
        frame = surface_frame(run, "level")
        return frame, float(np.ptp(frame.positions[:, 1]))

    before, diameter = frame_and_height()
    assert diameter == pytest.approx(2 * BALL_RADIUS, rel=0.02)
    lowest, during, min_jacobian, max_inverted = 1.0, before, 1.0, 0.0
    run.sim.set_gravity((0.0, -CRUSH_GRAVITY, 0.0))
    try:
        while run.time < CRUSH_FRAMES * run.scene.simulation.frame_time - 1e-9:  # step by step: watch the crush
            run.step(run.current_dt())
            frame, height = frame_and_height()
            J = jacobians(run)
            min_jacobian, max_inverted = min(min_jacobian, J.min()), max(max_inverted, np.mean(J <= 0))
            if height / diameter < lowest:
                lowest, during = height / diameter, frame
    finally:
        run.sim.set_gravity((0.0, -9.81, 0.0))
    run.frame = CRUSH_FRAMES
    heights = []
    for _ in range(RECOVER_FRAMES):
        run.check_health(run.advance_frame())
        heights.append(frame_and_height()[1] / diameter)
    after = frame_and_height()[0]
    final_J = jacobians(run)
    report = (f"height/diameter: lowest {lowest:.3f} during the crush, last 10 frames "
              f"{np.round(heights[-10:], 3).tolist()}; min det F {min_jacobian:.3f}, "
              f"up to {100 * max_inverted:.1f}% of the active tets inverted; final min det F {final_J.min():.3f}")
    print(report)

    os.makedirs(CRUSH_DIR, exist_ok=True)
    viewer = make_viewer("software", run.scene.render, ground_height=0.0)
    for name, frame in (("before", before), ("during", during), ("after", after)):
        frame.positions[:, 1] -= frame.positions[:, 1].min()  # onto the ground
        iio.imwrite(os.path.join(CRUSH_DIR, f"{name}.png"), viewer.render(frame))
    viewer.close()
    run.reset()

    assert lowest < CRUSHED_BELOW, f"the ball was not crushed flat: {report}"
    assert min_jacobian < 0.0, f"no tet inverted, the inversion path was not exercised: {report}"
    assert np.all(final_J > 0), f"{np.sum(final_J <= 0)} tets still inverted at the end: {report}"
    assert min(heights[-10:]) > RECOVERED_EACH and np.mean(heights[-10:]) > RECOVERED_MEAN, report
    assert max(heights[-10:]) < 1.0 + (1.0 - RECOVERED_EACH), report  # and not blown up either


# ------------------------------------------------------------------ 6. long runs
LONG_STEPS = 10_000
ENERGY_RISE = 0.03  # E(t) - E(0) never above this fraction of the energy exchanged with gravity


def energies(run):
    """(kinetic, elastic, gravitational) energy, J; the last relative to y = 0 (-m g.x over DOF vertices)."""
    sim = run.sim
    m, x, v = sim.active.vertex_mass.to_numpy(), sim.state.x.to_numpy().astype(np.float64), sim.state.v.to_numpy().astype(np.float64)
    dof = (sim.active.vertex_used.to_numpy() == 1) & (sim.active.vertex_hanging.to_numpy() == 0)
    g = np.asarray(run.scene.simulation.gravity, dtype=np.float64)
    kinetic = 0.5 * np.sum(m[dof] * np.sum(v[dof] ** 2, axis=1))
    return kinetic, sim.elastic_energy(), -np.sum(m[dof] * (x[dof] @ g))


def long_run(run, lift=0.0):
    """Frames until LONG_STEPS steps, checking health, the cut and the energy after every frame
    (about every 70 steps). Returns the drift report."""
    run.reset()
    if lift:
        set_positions(run, run.sim.state.x.to_numpy() + np.array([0.0, lift, 0.0], dtype=np.float32))
    kinetic, elastic, potential = energies(run)
    E0, P0 = kinetic + elastic + potential, potential
    rise = exchanged = 0.0
    switches = 0
    started = time.perf_counter()
    while run.step_count < LONG_STEPS:
        stats = run.advance_frame()
        run.check_health(stats)
        switches += stats.refinements + stats.coarsenings
        assert_cut(run)
        kinetic, elastic, potential = energies(run)
        assert np.isfinite(kinetic + elastic + potential)
        # stats.csv's energies (numpy, f64, from the frame's snapshot) are the kernels' (f32)
        scale = abs(kinetic) + abs(elastic) + abs(potential)
        for name, value in (("kinetic", kinetic), ("elastic", elastic), ("gravitational", potential)):
            assert abs(stats.energy[name] - value) <= 1e-4 * scale, (name, stats.energy[name], value)
        rise = max(rise, kinetic + elastic + potential - E0)
        exchanged = max(exchanged, abs(potential - P0))
    final = kinetic + elastic + potential - E0
    seconds, steps = time.perf_counter() - started, run.step_count
    run.reset()
    return dict(steps=steps, switches=switches, rise=rise / exchanged, final=final / exchanged,
                exchanged=exchanged, seconds=seconds)


@pytest.mark.parametrize("body", ["cantilever", "ball"])
def test_ten_thousand_adaptive_steps_keep_the_cut_and_bound_the_energy(body, request):
    """10,000 adaptive steps with level switching: no NaN (check_health every frame), the cut
    invariant after every frame, and the total energy (kinetic + StVK elastic + gravitational) never
    more than ENERGY_RISE of the gravitational energy exchanged above its start. Viscosity, contact
    and friction only remove energy; switching may add a little (a refined or coarsened tet's
    lumped masses and constants change while its vertices keep their velocities).
    Measured (f32, 2 threads; per unit of energy exchanged with gravity): cantilever, 4 x 1 x 1
    cubes, 10,063 steps (5 s), ~150 switches: largest rise 0.5-0.6%, 0.5-1.4% lost at the end
    (little viscosity); ball dropped 0.3 m, 10,031 steps (3.8 s), ~700 switches: never above its
    start at a frame end, 95% lost to contact and friction at the end."""
    run = request.getfixturevalue(body)
    result = long_run(run, lift=0.3 if body == "ball" else 0.0)
    print(f"{body}: {result}")
    assert result["switches"] > 20, f"level switching barely happened: {result}"
    assert result["rise"] < ENERGY_RISE, result
    assert result["final"] < ENERGY_RISE, result


def free_block(levels, material=None, damping=0.0):
    """A free, undamped 4 x 1 x 1 block (no gravity, ground or viscosity) given a sine bend of
    2 cm with its cross sections turned with it (Euler-Bernoulli: u = -(y - y_c) v'(x)) and let
    go: it vibrates mostly in its first bending mode, energy traded between kinetic and elastic.
    (A bend without the turn is mostly shear, which rings at frequencies near the mesh's highest.)"""
    from sim.materials import isotropic
    from sim.runner import Run
    from sim.scene import Box, Scene, Simulation

    scene = Scene(name="free_block", geometry=Box(cells=(4, 1, 1), size=(1.0, 0.25, 0.25)),
                  material=material or isotropic(E=1.0e6, nu=0.3, density=1000.0),
                  simulation=Simulation(gravity=(0.0, 0.0, 0.0), velocity_damping=damping), levels=levels)
    run = Run(scene, cache_dir=None, log=lambda line: None)
    X = run.tree.vertex_rest
    amplitude = 0.02
    turn = -(X[:, 1] - 0.125) * amplitude * np.pi * np.cos(np.pi * X[:, 0])
    bend = amplitude * np.sin(np.pi * X[:, 0])
    set_positions(run, (X + np.stack([turn, bend, 0 * bend], 1)).astype(np.float32))
    return run


def shadow_energy(run, energy):
    """K + U + dt/2 v . f(x): what symplectic Euler (kick, then drift) conserves exactly for a
    linear system; K + U alone swings by up to omega dt / 2 of each mode's energy between frame
    ends (0.4 for the highest modes at dt_safety 0.4), which would hide a real drift. energy:
    a FrameStats.energy of the current state. (f includes the viscous forces, whose v . f <= 0.)"""
    snap = run.snapshot()
    dof = snap.vertex_used & ~snap.vertex_hanging
    force = run.sim.constrained_forces()
    work = float(np.sum(snap.v[dof].astype(np.float64) * force[dof]))
    return energy["kinetic"] + energy["elastic"] + 0.5 * run.sim.last_dt * work   # the dt of the steps taken


UNDAMPED_BAND = 2e-3    # |E(t) - E(0)| / E(0) of the shadow energy at every frame end, both sides
UNDAMPED_DRIFT = 1e-3   # mean over the last tenth of the frames minus the first tenth's, / E(0)


# Measured (f32, 2 cores), 10,000 steps: one level (24 quadratic tets) within -2.0e-4 .. +3.8e-4
# of its start, drift +3.1e-4 (K + U alone: -2.0 .. +5.4 %); adaptive (all 24 refined at the
# first pass, then steady at 192 tets) within -8.9e-5 .. +8.7e-5, drift -3.6e-5. Until each
# frame was split into equal steps (sim.timestep.equal_steps), a short last step per frame
# modulated dt periodically and pumped the highest modes: -1.7 .. +1.8 % at one level, +26 %
# adaptive, at any amplitude, so this test was a strict xfail.
@pytest.mark.parametrize("adaptive", [False, True], ids=["one_level", "adaptive"])
def test_undamped_energy_stays_in_a_band_without_drift(taichi_f32, adaptive):
    """10,000 undamped steps: the total energy at every frame end lies within UNDAMPED_BAND of
    its start on both sides (a dissipating run fails this as surely as a gaining one), and its
    mean does not drift. Symplectic Euler keeps a shadow energy, so the error oscillates and
    stays bounded; switching (adaptive) changes lumped masses, which the momentum correction
    and the quadratic interpolant make nearly energy-neutral."""
    from sim.scene import Levels

    levels = Levels(count=2, recovery_tol=0.05) if adaptive else Levels(count=1)
    run = free_block(levels)

    totals, naive, kinetic, switches = [], [], [], 0
    E0 = shadow_energy(run, run.energy_and_momentum())
    while run.step_count < LONG_STEPS:
        stats = run.advance_frame()
        run.check_health(stats)
        switches += stats.refinements + stats.coarsenings
        totals.append(shadow_energy(run, stats.energy))
        naive.append(stats.energy["kinetic"] + stats.energy["elastic"])
        kinetic.append(stats.energy["kinetic"])
    print(f"K + U alone: {np.min(naive) / E0 - 1:+.2e} .. {np.max(naive) / E0 - 1:+.2e}")
    relative = np.array(totals) / E0 - 1.0
    tenth = max(1, len(relative) // 10)
    drift = relative[-tenth:].mean() - relative[:tenth].mean()
    print(f"{'adaptive' if adaptive else 'one level'}: E0 {E0:.4g} J, {run.step_count} steps, {switches} switches, "
          f"band {relative.min():+.2e} .. {relative.max():+.2e}, drift {drift:+.2e}")
    if adaptive:
        assert switches > 0, "the adaptive run never switched: it tests nothing more than the other"
    assert np.abs(relative).max() < UNDAMPED_BAND, (relative.min(), relative.max())
    assert abs(drift) < UNDAMPED_DRIFT, drift
    assert max(kinetic) > 0.3 * E0, "the block hardly moved: nothing was traded"


DAMPED_FRAMES = 30   # 1 s: the first bending mode (51 rad/s) rings about 8 times
DAMPING_RATIO = 0.04   # of the first bending mode, by each kind of damping below


@pytest.mark.parametrize("kind", ["viscosity", "velocity_damping"])
def test_damped_energy_falls_from_frame_to_frame(taichi_f32, kind):
    """The bent free block of the undamped test with damping: a Kelvin-Voigt shear viscosity
    (stiffness-proportional: eta = 2 zeta mu / omega_1) or mass-proportional velocity damping
    (c = 2 zeta omega_1), each giving the first bending mode a damping ratio of 4 %. The shadow
    energy at each frame end is below the previous frame's (a gain anywhere fails, and so would
    an undamped run, whose shadow energy wanders by up to 4e-4 either way), and the run loses
    most of its energy (exp(-2 zeta omega_1 t) = 1.7 % of the first mode's would be left)."""
    from sim.materials import isotropic
    from sim.scene import Levels

    omega, shear_modulus = 51.0, 1.0e6 / 2.6   # rad/s, free-free Euler-Bernoulli; Pa
    material = isotropic(E=1.0e6, nu=0.3, density=1000.0,
                         shear_viscosity=2 * DAMPING_RATIO * shear_modulus / omega if kind == "viscosity" else 0.0)
    run = free_block(Levels(count=1), material, damping=2 * DAMPING_RATIO * omega if kind == "velocity_damping" else 0.0)
    energies = [shadow_energy(run, run.energy_and_momentum())]
    for _ in range(DAMPED_FRAMES):
        stats = run.advance_frame()
        run.check_health(stats)
        energies.append(shadow_energy(run, stats.energy))
    energies = np.array(energies)
    change = np.diff(energies) / energies[:-1]
    print(f"{kind}: {run.step_count} steps, energy left {energies[-1] / energies[0]:.3f}, "
          f"frame-to-frame change {change.min():+.3f} .. {change.max():+.3f}")
    assert np.all(change < 0), f"frames {np.flatnonzero(change >= 0) + 1} gained energy: {change}"
    assert energies[-1] < 0.2 * energies[0], energies[-1] / energies[0]


# ------------------------------------------------------------------ 3. interrupts
def wait_for(predicate, process, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if process.poll() is not None:
            pytest.fail(f"main ended (status {process.returncode}) before {what}: {process.communicate()[1][-3000:]}")
        if time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def test_sigint_mid_run_keeps_complete_frames_stats_and_a_playable_video(tmp_path, wrapper):
    """Ctrl+C (SIGINT) after a few frames: exit status 130, only complete PNGs (no temp files),
    every stats row complete, and a video of exactly the frames written."""
    scene, out = write_cantilever(tmp_path), tmp_path / "out"
    process = start_main(wrapper, [scene, "--headless", "--renderer", "software", "--frames", "100000",
                                   "--out", out])
    frames = lambda: len([n for n in os.listdir(out) if n.endswith(".png")]) if out.exists() else 0  # noqa: E731
    wait_for(lambda: frames() >= 6, process, MAIN_TIMEOUT, "6 frames were written")
    process.send_signal(signal.SIGINT)
    status, _, err = finish(process)
    assert status == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    pngs = check_frames(out, size=(64, 48))
    rows = read_stats(out / "stats.csv")
    assert len(pngs) >= 6 and len(rows) in (len(pngs) - 1, len(pngs)), (len(pngs), len(rows))
    assert video_frame_count(out / "out.mp4") == len(pngs)


class Lines:
    """Collects a pipe's lines in a thread, so the child never blocks on a full pipe."""

    def __init__(self, stream):
        import threading

        self.lines = []
        self.thread = threading.Thread(target=lambda: self.lines.extend(iter(stream.readline, "")), daemon=True)
        self.thread.start()

    def text(self):
        self.thread.join(timeout=MAIN_TIMEOUT)
        return "".join(self.lines)


def run_info(wrapper, scene, cache, env=None):
    status, out, err = finish(start_main(wrapper, [scene, "--info"], env={"ROBUST_CACHE_DIR": str(cache), **(env or {})}))
    assert status == 0, err
    return out


def test_sigint_while_writing_the_precompute_cache_leaves_no_partial_file(tmp_path, wrapper):
    """SIGINT while the precompute result is being written to the cache (the write is slowed down
    so the signal lands in it: its temp file is on disk when the signal is sent): status 130 and
    nothing left in the cache folder. The next run computes the constants again and writes one
    complete entry, which a third run loads."""
    scene, cache = write_cantilever(tmp_path, cells=(3, 1, 1)), tmp_path / "cache"
    process = start_main(wrapper, [scene, "--info"],
                         env={"ROBUST_CACHE_DIR": str(cache), "ROBUST_SLOW_CACHE_SAVE": "1"})
    stdout = Lines(process.stdout)
    wait_for(lambda: any("ROBUST: writing the cache" in line for line in stdout.lines), process, MAIN_TIMEOUT,
             "the cache write began")
    in_flight = os.listdir(cache)
    assert len(in_flight) == 1 and in_flight[0].endswith(".tmp"), in_flight  # the half-written file
    process.send_signal(signal.SIGINT)
    status, _, err = finish(process)
    assert status == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert os.listdir(cache) == [], f"left in the cache after the interrupt: {os.listdir(cache)}"

    assert re.search(r"precompute: \d+ distinct sub-problems in", run_info(wrapper, scene, cache))   # computed
    entries = os.listdir(cache)
    assert len(entries) == 1 and re.fullmatch(r"precompute_[0-9a-f]+\.npz", entries[0]), entries
    assert "precompute: loaded from cache" in run_info(wrapper, scene, cache)


def test_keyboard_interrupt_inside_the_precompute_leaves_the_cache_clean(tmp_path, monkeypatch):
    """A KeyboardInterrupt raised inside the precompute (mid computation, and mid cache write) leaves
    no file behind, and the next call computes the same constants as an uncached one."""
    from precompute import cache as cache_module
    from precompute import homogenize
    from sim.materials import isotropic
    from sim.runner import prepare_body
    from sim.scene import Box, Levels, Scene

    scene = Scene(name="interrupted", geometry=Box(cells=(2, 1, 1)), levels=Levels(count=3),
                  material=isotropic(E=1e6, nu=0.3, density=1000.0, shear_viscosity=5.0))
    quiet = lambda line: None  # noqa: E731
    reference = prepare_body(scene, cache_dir=None, log=quiet)[2]
    folder = tmp_path / "cache"

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(homogenize, "sample_conditions", interrupt)
        with pytest.raises(KeyboardInterrupt):
            prepare_body(scene, cache_dir=str(folder), log=quiet)
    assert not folder.exists() or os.listdir(folder) == []

    def write_half_then_interrupt(stream, **arrays):
        stream.write(b"PK\x03\x04 partial")
        stream.flush()
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(cache_module.np, "savez", write_half_then_interrupt)
        with pytest.raises(KeyboardInterrupt):
            prepare_body(scene, cache_dir=str(folder), log=quiet)
    assert os.listdir(folder) == [], os.listdir(folder)

    again = prepare_body(scene, cache_dir=str(folder), log=quiet)[2]
    assert not again.cache_hit and len(os.listdir(folder)) == 1
    hit = prepare_body(scene, cache_dir=str(folder), log=quiet)[2]
    assert hit.cache_hit
    for result in (again, hit):
        for name in ("tet_C", "tet_D", "strain_lower", "strain_upper"):
            np.testing.assert_array_equal(getattr(result, name), getattr(reference, name))


# ------------------------------------------------------------------ 4. determinism
def test_runs_are_bitwise_identical_with_one_two_or_four_threads(tmp_path, wrapper):
    """The same scene gives identical stats.csv (every column but step_ms, a wall time) and
    bitwise identical final positions and velocities, each run in its own process: one thread
    (--deterministic) against two (uniform), and against two, four and the serial launch path
    (adaptive, multi-rate). Runs that agree across thread counts and processes also repeat.

    Why this holds in parallel: the active list and the vertex lists are built in index
    order, forces, masses and nodal strains are gathered per vertex over a fixed list of
    corners (no float atomics), and the hanging-vertex sums run serially, so no sum depends
    on thread timing. (Before the gather, two-thread adaptive runs differed by up to 3e-2
    of the tip displacement: f32 noise tipped switching thresholds.)"""
    scene = write_cantilever(tmp_path, cells=(8, 2, 2))

    def launch(tag, *flags, env):
        args = [scene, "--headless", "--renderer", "null", "--no-video", "--frames", "12", "--out", tmp_path / tag]
        return start_main(wrapper, args + list(flags), env=dict(env, ROBUST_DUMP=str(tmp_path / f"{tag}.npy")))

    runs = {"one": ["--deterministic"], "uniform_one": ["--mode", "uniform", "--deterministic"],
            "uniform_two": ["--mode", "uniform"], "two": [], "four": [], "serial": []}
    # tests/conftest.py puts every run on the parallel path; "serial" takes the CPU default
    env = {"four": {"TI_CPU_MAX_NUM_THREADS": "4"}, "serial": {SERIAL_ENV: str(SERIAL_MAX_ACTIVE)}}
    tags = list(runs)
    for pair in (tags[0:2], tags[2:4], tags[4:6]):  # two at a time: two cores
        processes = [launch(tag, *runs[tag], env=env.get(tag, {})) for tag in pair]
        for process in processes:
            status, _, err = finish(process)
            assert status == 0, err

    def stats(tag):
        return [{k: v for k, v in row.items() if k != "step_ms"} for row in read_stats(tmp_path / tag / "stats.csv")]

    for one, tag, what in (("uniform_one", "uniform_two", "two threads, uniform"), ("one", "two", "two threads"),
                           ("one", "four", "four threads"), ("one", "serial", "the serial path")):
        assert stats(one) == stats(tag), f"one thread and {what} must agree"
        a, b = np.load(tmp_path / f"{one}.npy"), np.load(tmp_path / f"{tag}.npy")
        assert np.all(np.isfinite(a)) and a.tobytes() == b.tobytes(), f"{what}: max difference {np.abs(a - b).max()}"
    assert stats("one") != stats("uniform_one"), "the adaptive run must differ from the uniform one"
