"""Entry point: ``python main.py [SCENE] [options]``.

With no scene it runs scenes/cantilever.py. Headless runs write frames, a video
and stats.csv under out/<scene name>/; with a display and without --headless a
GGUI window opens. Exit status: 0 done, 2 bad input, 3 the simulation blew up.
"""
import argparse
import dataclasses
import os
import sys
import time

from sim.backend import init_taichi
# UserError and load_scene stay reachable as main.UserError and main.load_scene.
from sim.loading import ROOT, SCENES_DIR, UserError, load_scene, scene_files, scene_mistake, scene_summary

DEFAULT_SCENE = os.path.join(SCENES_DIR, "cantilever.py")
EXIT_BAD_INPUT = 2
EXIT_BLOW_UP = 3


def parse_args(argv):
    p = argparse.ArgumentParser(description="Adaptive FEM elastic bodies on a tetrahedral hierarchy.")
    p.add_argument("scene", nargs="?", default=DEFAULT_SCENE, help="scene file (default: the cantilever)")
    p.add_argument("--list", action="store_true", help="list the scenes in scenes/ and exit")
    p.add_argument("--info", action="store_true", help="print the hierarchy and precompute report and exit")
    p.add_argument("--headless", action="store_true", help="write frames instead of opening a window")
    p.add_argument("--frames", type=int, help="frames to simulate (default: the scene's)")
    p.add_argument("--out", help="output folder (default: out/<scene name>)")
    p.add_argument("--video", action=argparse.BooleanOptionalAction, default=True, help="assemble a video")
    p.add_argument("--color", choices=["level", "strain", "material"], help="surface colouring")
    p.add_argument("--res", help="resolution WxH, e.g. 960x540")
    p.add_argument("--edges", action=argparse.BooleanOptionalAction, default=None,
                   help="draw the element edges (level changes show as mesh density; the window's e key)")
    p.add_argument("--legend", action=argparse.BooleanOptionalAction, default=None,
                   help="draw what the colours mean (default on)")
    p.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "metal"], default="cpu", help="Taichi backend")
    p.add_argument("--renderer", choices=["auto", "ggui", "software", "null"], default="auto")
    p.add_argument("--mode", choices=["adaptive", "uniform"], help="level switching or one uniform level")
    p.add_argument("--element", choices=["linear", "quadratic"], help="element order (default: the scene's)")
    p.add_argument("--time-stepping", choices=["multirate", "global"],
                   help="each level at its own step, or every level at the finest active level's (default: the scene's)")
    p.add_argument("--level", type=int, help="run uniformly at this level (implies --mode uniform)")
    p.add_argument("--start-level", type=int, help="level active at the start in adaptive mode")
    p.add_argument("--max-level", type=int, help="finest level adaptive mode may use")
    p.add_argument("--precision", choices=["f32", "f64"], default="f32", help="floating point of the fields")
    p.add_argument("--static", action="store_true",
                   help="relax to the equilibrium instead of stepping in time (Simulation.static): writes the "
                        "rest shape and the equilibrium as frames 0 and 1")
    p.add_argument("--deterministic", action="store_true",
                   help="one CPU thread (runs repeat bitwise with any thread count; this also makes step "
                        "timings independent of the thread scheduler)")
    p.add_argument("--plot-precompute", type=int, metavar="TET", help="plot a tet's stress-strain curves and exit")
    p.add_argument("--export", metavar="KINDS",
                   help="per-frame meshes of a headless run: vtu (the active volume mesh, a ParaView .pvd "
                        "series), ply (the surface), or vtu,ply")
    p.add_argument("--export-mesh", action="store_true", help="the same as --export ply")
    p.add_argument("--mesh", help="mesh file to use instead of a MeshFile scene's own: a surface (OBJ, STL, PLY, "
                                  "GLB; voxelized) or tetrahedra (.msh, .vtu, .vtk, .mesh; level 0 as they are)")
    p.add_argument("--mesh-scale", type=float, metavar="S",
                   help="multiply the mesh file's coordinates by S (0.001 for a file in millimetres)")
    p.add_argument("--pitch", type=float, metavar="M", help="voxel edge (m) of a surface mesh file")
    return p.parse_args(argv)


# ------------------------------------------------------------------ scenes
def list_scenes():
    names = [os.path.relpath(path, ROOT) for path in scene_files()]
    width = max(map(len, names), default=0)
    for name, path in zip(names, scene_files()):
        print(f"{name:{width}s}  {scene_summary(path)}")


def apply_overrides(scene, args):
    from sim.scene import MeshFile, SceneError

    levels, simulation, render = scene.levels, scene.simulation, scene.render
    mesh_changes = {k: v for k, v in dict(path=args.mesh and os.path.abspath(args.mesh), scale=args.mesh_scale,
                                          pitch=args.pitch).items() if v is not None}
    if mesh_changes:
        if not isinstance(scene.geometry, MeshFile):
            flags = ", ".join(f"--{k.replace('path', 'mesh').replace('scale', 'mesh-scale')}" for k in mesh_changes)
            raise UserError(f"{flags}: scene {scene.name!r} is not built from a mesh file (try scenes/mesh_drop.py)")
        try:
            scene = dataclasses.replace(scene, geometry=dataclasses.replace(scene.geometry, **mesh_changes))
        except SceneError as error:
            raise UserError(f"command line: {error}") from None
    mode = args.mode
    if args.level is not None:   # the uniform level: it implies uniform mode, and contradicts adaptive
        if mode == "adaptive":
            raise UserError("--level: chooses the level of a uniform run; it has no meaning with --mode adaptive "
                            "(use --start-level or --max-level)")
        mode = "uniform"
    changes = {k: v for k, v in dict(mode=mode, uniform_level=args.level, start_level=args.start_level,
                                      max_level=args.max_level, element=args.element,
                                      time_stepping=args.time_stepping).items() if v is not None}
    try:
        levels = dataclasses.replace(levels, **changes)
        if args.frames is not None:
            simulation = dataclasses.replace(simulation, frames=args.frames)
        if args.static:
            simulation = dataclasses.replace(simulation, static=True)
        if args.color:
            render = dataclasses.replace(render, color_by=args.color)
        render = dataclasses.replace(render, **{k: v for k, v in dict(edges=args.edges, legend=args.legend).items()
                                                if v is not None})
        if args.res:
            try:
                width, height = (int(v) for v in args.res.lower().split("x"))
            except ValueError:
                raise SceneError(f"--res: expected WxH such as 960x540, got {args.res!r}") from None
            render = dataclasses.replace(render, resolution=(width, height))
    except SceneError as error:
        raise UserError(f"command line: {error}") from None
    return dataclasses.replace(scene, levels=levels, simulation=simulation, render=render)


# ------------------------------------------------------------------ info
def print_info(scene, scene_dir):
    import numpy as np

    from sim.runner import prepare_body
    from sim.simulator import TimeStepping
    from sim.timestep import stable_dt_per_level

    start = time.perf_counter()
    tree, materials, pre = prepare_body(scene, scene_dir)
    dt_limit, _ = stable_dt_per_level(tree, pre.tet_C, pre.tet_D, materials.tet_density)
    nodes = tree.tet_nodes if tree.quadratic else tree.tet_vertices
    print(f"scene {scene.name}: {scene.description}")
    print(f"elements: {scene.levels.element} ({nodes.shape[1]} nodes each), mode {scene.levels.mode}")
    print(f"{'level':>5} {'elements':>9} {'nodes':>9} {'stable dt':>10} {'classes':>7} {'min dihedral':>12} "
          f"{'max dihedral':>12} {'min quality':>11} {'min volume':>11}")
    for row in tree.quality_report():
        level = row['level']
        node_count = len(np.unique(nodes[tree.tet_level == level]))
        print(f"{level:>5} {row['tets']:>9} {node_count:>9} {dt_limit[level]:>9.3g}s {row['classes']:>7} "
              f"{row['min_dihedral']:>11.2f}° {row['max_dihedral']:>11.2f}° {row['min_quality']:>11.4f} "
              f"{row['min_volume']:>11.3e}")
    print(f"time step: dt_safety {scene.simulation.dt_safety:g} x the stable dt of the finest active level"
          if scene.simulation.dt is None else f"time step: fixed {scene.simulation.dt:.3g} s")
    stepping = TimeStepping(dt_limit, scene.simulation.dt, scene.simulation.dt_safety, scene.levels.time_stepping)
    levels = np.arange(tree.level_count)
    h = stepping.finest_step(levels)
    cycle_levels = stepping.cycle_levels(0, levels[-1])
    multirate = cycle_levels > 0
    steps = ", ".join(f"L{level} {h * 2.0 ** (levels[-1] - level if multirate else 0):.3g} s" for level in levels)
    print(f"{scene.levels.time_stepping} stepping with every level active: {steps}; "
          f"a cycle of {2 ** cycle_levels} finest steps, {h * 2 ** cycle_levels:.3g} s")
    # the precompute printed its own line (time, cache hit or not) as it ran
    print(f"set-up total {time.perf_counter() - start:.2f} s")


# ------------------------------------------------------------------ running
def progress(frame, frames, stats, width=30):
    """A progress bar on a terminal; a line every tenth of the run in logs."""
    line = (f"{frame}/{frames} t={stats.time:.3f}s active={sum(stats.active_per_level)} "
            f"step={1e3 * stats.step_seconds:.3f}ms")
    if sys.stderr.isatty():
        done = int(width * frame / frames)
        sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {line}")
    elif frame % max(1, frames // 10) == 0 or frame == frames:
        sys.stderr.write(line + "\n")
    sys.stderr.flush()


def export_kinds(args):
    """The --export kinds (with --export-mesh as ply); UserError on an unknown one."""
    from sim.output import parse_export_kinds

    kinds = ()
    if args.export is not None:
        try:
            kinds = parse_export_kinds(args.export)
        except ValueError as error:
            raise UserError(f"--export: {error}") from None
    if args.export_mesh and "ply" not in kinds:
        kinds += ("ply",)
    return kinds


def run_headless(run, scene, args, out_dir):
    from sim.output import STATS_FILE, StatsWriter, clear_run_files, exporters, surface_frame
    from sim.render import FrameWriter, make_viewer

    viewer = make_viewer(args.renderer, scene.render, ground_height=scene.simulation.ground_height, headless=True)
    clear_run_files(out_dir)
    frames = FrameWriter(out_dir, video=args.video and viewer.name != "null", fps=round(1 / scene.simulation.frame_time))
    stats_writer = StatsWriter(os.path.join(out_dir, STATS_FILE))
    mesh_writers = exporters(export_kinds(args), out_dir)
    wall_start = time.perf_counter()
    frame_step_seconds, steps = [], 0
    video = None
    try:
        image = viewer.render(surface_frame(run, scene.render.color_by))
        if image is not None:
            frames.write(image)
        for writer in mesh_writers:   # frame 0: the rest shape, as the first PNG
            writer.write(run)
        frame_count = 1 if scene.simulation.static else scene.simulation.frames   # static: the equilibrium
        for _ in range(frame_count):
            if scene.simulation.static:
                stats, result = run.solve_static()
                print(f"{scene.name}: static solve {'converged' if result.converged else 'did NOT converge'} in "
                      f"{result.steps} steps, residual {result.residual:.2e} of the forces acting "
                      f"(Simulation.static_tol {scene.simulation.static_tol:g})")
            else:
                stats = run.advance_frame()
            run.check_health(stats)
            frame_step_seconds.append(stats.step_seconds)
            steps += stats.steps
            stats_writer.write(stats.row())
            image = viewer.render(surface_frame(run, scene.render.color_by))
            if image is not None:
                frames.write(image)
            for writer in mesh_writers:
                writer.write(run)
            progress(stats.frame, frame_count, stats)
    finally:
        sys.stderr.write("\n")
        stats_writer.close()
        video = frames.finish()
        viewer.close()
    wall = time.perf_counter() - wall_start
    # the first frame's steps include Taichi's JIT compilation, so the median over frames is quoted
    median_step = sorted(frame_step_seconds)[len(frame_step_seconds) // 2] if frame_step_seconds else 0.0
    print(f"{scene.name}: {run.frame} frames, {run.time:.3f} s simulated in {wall:.1f} s wall, "
          f"median step {1e3 * median_step:.3f} ms ({steps} steps), "
          f"renderer {viewer.name}, output {out_dir}" + (f" ({os.path.basename(video)})" if video else ""))


def run_interactive(run, scene, max_frames=None):
    """The GGUI window until Esc or closing it; with --frames, until that many frames."""
    from sim.output import surface_frame
    from sim.render import run_window

    class App:
        paused = False

        def step_frame(self):
            if not scene.simulation.static:
                run.check_health(run.advance_frame())
            elif run.frame == 0:   # a static scene shows its equilibrium once found
                run.check_health(run.solve_static()[0])

        def reset(self):
            run.reset()

        def surface_frame(self, color_by, edges):
            return surface_frame(run, color_by, edges)

        def pickable(self):
            indices = run.pickable_vertices()
            return indices, run.snapshot().x[indices]

        def pull(self, vertex, target):
            run.pull(vertex, target)

    run_window(App(), scene.render, scene.simulation.ground_height, max_frames=max_frames)


def default_out_dir(scene, args):
    """out/<scene name>, or out/<mesh file name> for a --mesh run (runs of different meshes never share one)."""
    name = os.path.splitext(os.path.basename(args.mesh))[0] if args.mesh else scene.name
    return os.path.join("out", name)


def has_display():
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from hierarchy.mesh import MeshError
    from sim.materials import MaterialError
    from sim.runner import BlowUp
    from sim.scene import SceneError

    headless = True   # until a window opens: what an interrupt reports
    try:
        if args.list:
            list_scenes()
            return 0
        scene = apply_overrides(load_scene(args.scene), args)
        scene_dir = os.path.dirname(os.path.abspath(args.scene))
        if args.info:
            print_info(scene, scene_dir)
            return 0
        out_dir = args.out or default_out_dir(scene, args)
        window = not args.headless and has_display()
        if export_kinds(args) and window:   # checked before the set-up, which may take a while
            raise UserError("--export: meshes are written by headless runs only; add --headless")
        init_taichi(args.arch, args.precision, args.deterministic)
        from sim.runner import Run
        if args.plot_precompute is not None:
            return plot_precompute(scene, scene_dir, args.plot_precompute, out_dir)
        run = Run(scene, scene_dir)
        print(f"{scene.name}: {scene.simulation.frames} frames, {run.cost.describe()}")
        headless = not window
        if not window:
            run_headless(run, scene, args, out_dir)
        else:
            run_interactive(run, scene, max_frames=args.frames)
        return 0
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (SceneError, MaterialError, MeshError) as error:
        print(f"error: {args.scene}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BlowUp as error:
        print(f"error: {args.scene}: {error}", file=sys.stderr)
        return EXIT_BLOW_UP
    except Exception as error:  # a predicate the scene defines (fixed, region, probes) failed
        message = scene_mistake(error, args.scene)
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        # only a headless run writes frames; the window writes none (but its screenshots)
        written = "frames written so far are complete" if headless else "the window writes no frames"
        print(f"interrupted: {written}", file=sys.stderr)
        return 130


def plot_precompute(scene, scene_dir, tet, out_dir):
    from precompute import plot_curves
    from sim.runner import prepare_body

    tree, _, pre = prepare_body(scene, scene_dir)
    if not 0 <= tet < tree.tet_count - tree.level_tet_count[tree.finest_level]:
        raise UserError(f"--plot-precompute: tet {tet} is not a coarse tet (0..{tree.level_tet_start[tree.finest_level] - 1})")
    path = os.path.join(out_dir, f"precompute_tet{tet}.png")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    plot_curves(pre, tet, path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
