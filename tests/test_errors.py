"""Bad input gets one line naming the file and the field, and exit status 2 (docs/scenes.md).

Every bad scene is the same small valid scene with one mistake, written to a temp folder and
run through ``main.main`` in-process (stderr captured); two of them also in a real subprocess.
The valid scene itself must run (exit 0), so each failure is the mistake's and nothing else's.
Scenes outside scenes/ need no path set-up: load_scene puts the project and scenes/ on sys.path.
"""
import os
import re
import subprocess
import sys
import time

import pytest

import main
import sim.body
from hierarchy.memory import MEMORY_LIMIT_BYTES, estimate_memory
from sim.materials import isotropic
from sim.scene import Box, Levels, Scene, SceneError

pytestmark = pytest.mark.fast   # make test-fast

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The valid scene: a 2 x 1 x 1 cube bar (12 tets), two levels, held at x = 0, one frame.
PARTS = dict(
    imports="",
    geometry="Box(cells=(2, 1, 1), size=(0.5, 0.25, 0.25))",
    material="isotropic(E=1.0e6, nu=0.3, density=1000.0)",
    simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9)",
    levels="Levels(count=2)",
    extra="",
)
TEMPLATE = """\
import numpy as np
from sim.materials import anisotropic, isotropic, isotropic_stiffness
from sim.scene import Box, Levels, MeshFile, Scene, Simulation
{imports}
SCENE = Scene(
    name="bad_scene",
    geometry={geometry},
    material={material},
    simulation={simulation},
    levels={levels},{extra}
)
"""

# A unit cube surface with its top face missing: a valid OBJ that is not watertight.
OPEN_CUBE_OBJ = """\
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 4 1 5
f 4 5 8
"""

# id: (changes to PARTS, what the one line must say besides the file name)
CASES = {
    "unknown_field": (dict(simulation="Simulation(frame=1)"),
                      ["Simulation has no field 'frame'", "did you mean 'frames'?"]),
    "unknown_scene_field": (dict(extra="\n    probe={},"), ["Scene has no field 'probe'", "did you mean 'probes'?"]),
    "unknown_material_argument": (dict(material="isotropic(E=1.0e6, nu=0.3, densty=1000.0)"),
                                  ["isotropic() has no argument 'densty'", "did you mean 'density'?"]),
    "missing_material_argument": (dict(material="isotropic(E=1.0e6, nu=0.3)"),
                                  ["isotropic() needs the argument 'density'"]),
    "nu_one_half": (dict(material="isotropic(E=1.0e6, nu=0.5, density=1000.0)"), ["nu must lie in (-1, 0.5)"]),
    "nu_below_minus_one": (dict(material="isotropic(E=1.0e6, nu=-1.2, density=1000.0)"),
                           ["nu must lie in (-1, 0.5)", "-1.2"]),
    "C_not_positive_definite": (dict(material="anisotropic(np.diag([1e6, 1e6, 1e6, 1e6, 1e6, -1e6]), density=1000.0)"),
                                ["C is not positive definite"]),
    "C_not_symmetric": (dict(imports="C = isotropic_stiffness(1.0e6, 0.3)\nC[0, 1] += 1.0e5",
                             material="anisotropic(C, density=1000.0)"), ["C is not symmetric"]),
    "density_zero": (dict(material="isotropic(E=1.0e6, nu=0.3, density=0.0)"), ["density must be positive"]),
    "density_negative": (dict(material="isotropic(E=1.0e6, nu=0.3, density=-1000.0)"), ["density must be positive"]),
    "E_absurd": (dict(material="isotropic(E=1.0e300, nu=0.3, density=1000.0)"),
                 ["E = 1e+300 Pa", "outside the physical range", "give E in Pa"]),
    "density_absurd": (dict(material="isotropic(E=1.0e6, nu=0.3, density=1.0e300)"),
                       ["density = 1e+300 kg/m^3", "outside the physical range"]),
    "viscosity_absurd": (dict(material="isotropic(E=1.0e6, nu=0.3, density=1000.0, shear_viscosity=1e20)"),
                         ["viscosity", "above the physical"]),
    "too_many_steps": (dict(simulation="Simulation(frames=10**8, fixed=lambda X: X[:, 0] <= 1e-9)"),
                       ["Simulation.frames", "steps, over the limit of 1e+08", "fewer frames"]),
    "body_too_small_for_f32": (dict(geometry="Box(cells=(2, 1, 1), size=(2e-12, 1e-12, 1e-12))",
                                    simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-24)"),
                               ["Scene.geometry", "underflows f32", "--precision f64"]),
    "mesh_missing": (dict(geometry="MeshFile(path='missing.obj', pitch=0.25)", simulation="Simulation(frames=1)"),
                     ["MeshFile.path", "missing.obj", "does not exist"]),
    "mesh_not_watertight": (dict(geometry="MeshFile(path='open_cube.obj', pitch=0.25)", simulation="Simulation(frames=1)"),
                            ["MeshFile.path", "open_cube.obj", "not watertight"]),
    "fixed_selects_nothing": (dict(simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] < -1.0)"),
                              ["Simulation.fixed", "selects no vertex"]),
    "dt_above_stable_limit": (dict(simulation="Simulation(frames=1, dt=0.01, fixed=lambda X: X[:, 0] <= 1e-9)"),
                              ["Simulation.dt", "exceeds the stable limit"]),
    # 8 levels of 192 level-0 tets: 4e8 tets, ~80 GiB of fields
    "hierarchy_too_deep": (dict(geometry="Box(cells=(8, 2, 2))", levels="Levels(count=8)"), ["Levels.count", "GiB"]),
    "collider_negative_radius": (dict(imports="from sim.scene import SphereCollider",
                                      extra="\n    colliders=(SphereCollider(name='tool', radius=-0.1),),"),
                                 ["SphereCollider 'tool'.radius", "a positive radius"]),
    "collider_motion_not_callable": (dict(imports="from sim.scene import SphereCollider",
                                          extra="\n    colliders=(SphereCollider(name='tool', motion='up'),),"),
                                     ["SphereCollider 'tool'.motion", "a function of time"]),
    "collider_motion_not_finite": (dict(imports="from sim.scene import BoxCollider",
                                        extra="\n    colliders=(BoxCollider(name='lid', motion=lambda t: (0, 1 / t if t else float('nan'), 0)),),"),
                                   ["BoxCollider 'lid'.motion", "t = 0 s", "not finite"]),
    # finite at t = 0, not later: refused when the run reaches it, with exit 2 all the same
    "collider_motion_not_finite_later": (dict(imports="from sim.scene import SphereCollider",
                                              extra="\n    colliders=(SphereCollider(name='tool', motion=lambda t: (0, 2 - 1e9 * t ** 0.5 * float('inf') if t > 0 else 2, 0)),),"),
                                         ["SphereCollider 'tool'.motion", "not finite"]),
    # the bar spans 0..0.5 x 0..0.25 x 0..0.25: a sphere at its middle, a ground through it
    "collider_starts_inside": (dict(imports="from sim.scene import SphereCollider",
                                    extra="\n    colliders=(SphereCollider(name='tool', radius=0.1, motion=(0.25, 0.125, 0.125)),),"),
                               ["SphereCollider 'tool'.motion", "at t = 0 s", "free vertices lie inside", "start it clear"]),
    "ground_above_the_body": (dict(simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, ground_height=0.2)"),
                              ["Simulation.ground_height", "lie inside PlaneCollider 'ground'", "0.2 m deep"]),
    "collider_unknown_field": (dict(imports="from sim.scene import PlaneCollider",
                                    extra="\n    colliders=(PlaneCollider(name='floor', normals=(0, 1, 0)),),"),
                               ["PlaneCollider has no field 'normals'", "did you mean 'normal'?"]),
    "collider_names_clash": (dict(imports="from sim.scene import PlaneCollider",
                                  simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, ground_height=-1.0)",
                                  extra="\n    colliders=(PlaneCollider(name='ground'),),"),
                             ["Scene.colliders", "names must differ"]),
    "fixed_components_bad_axis": (dict(simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, "
                                                  "fixed_components=((lambda X: X[:, 2] <= 1e-9, 'w'),))"),
                                  ["Simulation.fixed_components[0]", "x, y, z"]),
    "point_load_selects_nothing": (dict(imports="from sim.scene import PointLoad",
                                        simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, "
                                                   "loads=(PointLoad(name='push', where=lambda X: X[:, 0] > 9.0),))"),
                                   ["PointLoad 'push'.where", "selects no level-0 vertex"]),
    "pressure_selects_nothing": (dict(imports="from sim.scene import SurfacePressure",
                                      simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, "
                                                 "loads=(SurfacePressure(name='wind', where=lambda c: c[:, 0] > 9.0, "
                                                 "pressure=10.0),))"),
                                 ["SurfacePressure 'wind'.where", "selects no boundary face"]),
    "pressure_not_finite": (dict(imports="from sim.scene import SurfacePressure",
                                 simulation="Simulation(frames=1, fixed=lambda X: X[:, 0] <= 1e-9, "
                                            "loads=(SurfacePressure(name='wind', where=lambda c: c[:, 0] > 0.5, "
                                            "pressure=lambda t: float('nan')),))"),
                            ["SurfacePressure 'wind'.pressure", "not finite"]),
    "prescribed_not_finite": (dict(simulation="Simulation(frames=1, prescribed=((lambda X: X[:, 0] <= 1e-9, "
                                              "lambda t: (0.0, 1.0 / t, 0.0)),))"),
                              ["Simulation.prescribed[0]", "ZeroDivisionError"]),
    "name_error": (dict(material="rubber"), ["NameError", "rubber"]),
    "syntax_error": (dict(levels="Levels(count=2"), ["syntax error"]),
    "predicate_raises": (dict(simulation="Simulation(frames=1, fixed=lambda X: X[:, 3] <= 0)"),
                         ["IndexError", "index 3 is out of bounds"]),
}


def write_scene(folder, **changes):
    path = folder / "bad_scene.py"
    path.write_text(TEMPLATE.format(**{**PARTS, **changes}))
    (folder / "open_cube.obj").write_text(OPEN_CUBE_OBJ)
    return path


def run_main(argv, capsys):
    """(exit status, stderr) of main.main(argv)."""
    status = main.main([str(a) for a in argv])
    return status, capsys.readouterr().err


@pytest.fixture
def tmp_cwd(tmp_path, monkeypatch):
    """Run in a temp folder: out/ and the precompute cache of these throwaway scenes land there."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def assert_one_line(err, path, expected):
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    line = lines[0]
    assert line.startswith("error: "), line
    assert str(path) in line, f"the message does not name the scene file {path}: {line}"
    for text in expected:
        assert text in line, f"{text!r} missing from: {line}"


def test_the_valid_scene_runs(tmp_cwd, capsys):
    path = write_scene(tmp_cwd)
    status, err = run_main([path, "--headless", "--renderer", "null", "--no-video", "--out", tmp_cwd / "out"], capsys)
    assert status == 0, err


def test_a_long_legitimate_run_says_what_it_costs(tmp_cwd, capsys):
    """Steel (E = 2e11 Pa) is stiff, not absurd: it runs, and says up front how many steps it takes."""
    path = write_scene(tmp_cwd, material="isotropic(E=2.0e11, nu=0.3, density=7850.0)")
    status = main.main([str(path), "--headless", "--renderer", "null", "--no-video", "--out", str(tmp_cwd / "out")])
    out, err = capsys.readouterr()
    assert status == 0, err
    line = next(line for line in out.splitlines() if "steps, about" in line)
    steps = [int(n.replace(",", "")) for n in re.findall(r"([\d,]+) (?:to|steps)", line)]
    # each level halves the elements and the time step: twice the steps at level 1 as at level 0
    assert len(steps) == 2 and 1.8 < steps[1] / steps[0] < 2.2, line
    taken = int(re.search(r"\((\d+) steps\)", out).group(1))
    assert steps[0] <= taken <= steps[1], (taken, line)


@pytest.mark.parametrize("case", list(CASES))
def test_bad_scene_gives_one_line_and_status_2(tmp_cwd, capsys, case):
    changes, expected = CASES[case]
    path = write_scene(tmp_cwd, **changes)
    status, err = run_main([path, "--headless", "--renderer", "null", "--no-video", "--out", tmp_cwd / "out"], capsys)
    assert status == main.EXIT_BAD_INPUT, f"exit status {status}, stderr:\n{err}"
    assert_one_line(err, path, expected)


def test_errors_name_the_scene_line(tmp_cwd, capsys):
    """A mistake made while the file runs points at its line (the material is on line 8)."""
    path = write_scene(tmp_cwd, material="isotropic(E=1.0e6, nu=0.7, density=1000.0)")
    status, err = run_main([path, "--info"], capsys)
    assert status == 2 and f"{path}:8: " in err, err


@pytest.mark.parametrize("case", ["unknown_field", "C_not_positive_definite"])
def test_bad_scene_in_a_real_process(tmp_path, case):
    """The same through the interpreter: status 2 and stderr is the one line (no traceback)."""
    changes, expected = CASES[case]
    path = write_scene(tmp_path, **changes)
    done = subprocess.run([sys.executable, os.path.join(ROOT, "main.py"), str(path), "--headless"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert_one_line(done.stderr, path, expected)


def test_hierarchy_size_is_refused_before_allocating(monkeypatch):
    """build_tree estimates the memory from the level-0 count and never builds the levels."""
    def must_not_build(*args, **kwargs):
        raise AssertionError("build_hierarchy was called for a hierarchy that cannot fit")

    monkeypatch.setattr(sim.body, "build_hierarchy", must_not_build)
    scene = Scene(name="deep", geometry=Box(cells=(8, 2, 2)), levels=Levels(count=8),
                  material=isotropic(E=1.0e6, nu=0.3, density=1000.0))
    start = time.perf_counter()
    with pytest.raises(SceneError, match=r"Levels.count: 8 levels of 192 level-0 tets"):
        sim.body.build_tree(scene)
    assert time.perf_counter() - start < 5.0
    assert estimate_memory(192, 8) > MEMORY_LIMIT_BYTES > estimate_memory(192, 3)


# ------------------------------------------------------------------ command-line mistakes
CANTILEVER = os.path.join(ROOT, "scenes", "cantilever.py")
MESH_DROP = os.path.join(ROOT, "scenes", "mesh_drop.py")
TORUS = os.path.join(ROOT, "scenes", "assets", "torus.obj")


@pytest.mark.parametrize("argv, expected", [
    ([os.path.join(ROOT, "scenes", "no_such_scene.py")], ["no_such_scene.py", "no such scene file"]),
    ([CANTILEVER, "--mode", "uniform", "--level", "7"], ["command line", "Levels.uniform_level", "0..2", "7"]),
    ([CANTILEVER, "--res", "wide"], ["--res", "WxH"]),
    ([CANTILEVER, "--mesh", "torus.obj"], ["--mesh", "not built from a mesh file"]),
    ([MESH_DROP, "--mesh", "no_such_mesh.obj"], ["MeshFile.path", "no_such_mesh.obj", "does not exist"]),
    ([CANTILEVER, "--mode", "adaptive", "--level", "1"], ["--level", "uniform run", "--mode adaptive"]),
    ([CANTILEVER, "--start-level", "2", "--max-level", "1"], ["Levels.start_level", "above max_level 1"]),
    ([TORUS], ["torus.obj", "this is a mesh, not a scene", "--mesh"]),
    ([CANTILEVER, "--pitch", "0.1"], ["--pitch", "not built from a mesh file"]),
    ([MESH_DROP, "--pitch", "-0.1"], ["command line", "MeshFile.pitch", "must be positive"]),
    ([CANTILEVER, "--export", "vtu,obj"], ["--export", "vtu, ply", "'vtu,obj'"]),
], ids=["no_scene_file", "level_out_of_range", "bad_resolution", "mesh_for_a_box", "mesh_missing",
        "level_with_adaptive", "start_above_max", "mesh_as_scene", "pitch_for_a_box", "negative_pitch",
        "unknown_export"])
def test_command_line_mistakes(tmp_cwd, capsys, argv, expected):
    status, err = run_main(argv + ["--headless", "--renderer", "null", "--no-video"], capsys)
    assert status == main.EXIT_BAD_INPUT, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, f"{text!r} missing from: {err}"


def test_level_alone_means_a_uniform_run():
    """--level without --mode used to be ignored silently (adaptive ran anyway)."""
    scene = main.apply_overrides(main.load_scene(CANTILEVER), main.parse_args([CANTILEVER, "--level", "1"]))
    assert scene.levels.mode == "uniform" and scene.levels.uniform_level == 1


def test_real_world_surface_meshes(tmp_cwd, capsys):
    """Inverted normals are repaired (the same voxels as the right way round, and a note says
    so); a file tens of metres across, a likely millimetre file, is told about --mesh-scale,
    and runs with it; --pitch sets the voxel edge."""
    import trimesh

    sphere = trimesh.creation.icosphere(2, radius=0.2)
    sphere.export(tmp_cwd / "sphere.obj")
    inverted = sphere.copy()
    inverted.invert()
    inverted.export(tmp_cwd / "inverted.obj")
    (sphere.copy().apply_scale(100.0)).export(tmp_cwd / "sphere_mm.obj")   # 0.2 m written as 20 "m"

    right = main.apply_overrides(main.load_scene(MESH_DROP), main.parse_args(
        [MESH_DROP, "--pitch", "0.05", "--mesh", str(tmp_cwd / "sphere.obj")]))
    wrong = main.apply_overrides(main.load_scene(MESH_DROP), main.parse_args(
        [MESH_DROP, "--pitch", "0.05", "--mesh", str(tmp_cwd / "inverted.obj")]))
    assert right.geometry.pitch == 0.05
    notes = []
    tets_right = sim.body.build_tree(right, log=notes.append).level_tet_count[0]
    assert notes == []
    tets_wrong = sim.body.build_tree(wrong, log=notes.append).level_tet_count[0]
    assert tets_wrong == tets_right > 0 and len(notes) == 1 and "winding repaired" in notes[0], notes

    status, err = run_main([MESH_DROP, "--info", "--mesh", tmp_cwd / "sphere_mm.obj"], capsys)
    assert status == main.EXIT_BAD_INPUT and "--mesh-scale 0.001" in err and "sphere_mm.obj" in err, err
    scaled = main.apply_overrides(main.load_scene(MESH_DROP), main.parse_args(
        [MESH_DROP, "--pitch", "0.05", "--mesh", str(tmp_cwd / "sphere_mm.obj"), "--mesh-scale", "0.01"]))
    assert sim.body.build_tree(scaled, log=notes.append).level_tet_count[0] == tets_right


BROKEN_KERNEL = '''\
import taichi as ti
from sim.backend import init_taichi
init_taichi("cpu", "f32")   # lightens Taichi's source positions
from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
print("positions from", ASTTransformerContext.get_pos_info.__module__)
@ti.kernel
def broken() -> ti.i32:
    a = 1
    return a + undefined_name_in_a_kernel
broken()
'''


def test_a_kernel_that_fails_to_build_still_names_its_file_and_line(tmp_path):
    """sim.backend.lighten_kernel_debug_info replaces the source excerpt Taichi formats for
    every kernel statement (most of a cached run's set-up time) with a plain one: a kernel
    error must still name the file, the line, the function and show the source line."""
    script = tmp_path / "broken_kernel.py"
    script.write_text(BROKEN_KERNEL)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert "positions from sim.backend" in done.stdout, "init_taichi installs the light positions"
    assert f'File "{script}", line 9, in broken:' in done.stderr, done.stderr
    assert "return a + undefined_name_in_a_kernel" in done.stderr
    assert 'Name "undefined_name_in_a_kernel" is not defined' in done.stderr
