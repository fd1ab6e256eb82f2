"""Render the README gallery: one frame of every scene, coloured as the scene says.

    python tools/gallery.py [--frames N] [--res 480x270] [--edges] [--color C] [--out FILE] [SCENE ...]

Writes docs/gallery/<scene>.png (among the first N frames, the one showing the most levels
at once, then the most deformed; --out names the file of a single scene) and prints each
scene's run time and active-tet range. The README's edge pictures:
    python tools/gallery.py --edges scenes/cantilever.py --out docs/edges_level.png
    python tools/gallery.py --edges --color strain scenes/cantilever.py --out docs/edges_strain.png
"""
import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--res", default="480x270")
    parser.add_argument("--renderer", default="auto")
    parser.add_argument("--edges", action="store_true", help="draw the element edges")
    parser.add_argument("--color", choices=["level", "strain", "material"], help="colouring (default: the scene's)")
    parser.add_argument("--out", help="output file (one scene only)")
    parser.add_argument("scenes", nargs="*")
    args = parser.parse_args()

    import dataclasses

    import imageio.v3 as iio
    import numpy as np

    from sim.backend import init_taichi
    from sim.loading import load_scene, scene_files
    from sim.output import surface_frame
    from sim.render import make_viewer
    from sim.runner import Run

    init_taichi("cpu", "f32")
    width, height = (int(v) for v in args.res.split("x"))
    out_dir = os.path.join(ROOT, "docs", "gallery")
    os.makedirs(out_dir, exist_ok=True)
    paths = args.scenes or scene_files()
    if args.out and len(paths) != 1:
        parser.error("--out needs exactly one scene")
    for path in paths:
        scene = load_scene(path)
        scene = dataclasses.replace(scene, render=dataclasses.replace(
            scene.render, resolution=(width, height), edges=args.edges, color_by=args.color or scene.render.color_by))
        start = time.perf_counter()
        run = Run(scene, os.path.dirname(path), log=lambda *a: None)
        viewer = make_viewer(args.renderer, scene.render, ground_height=scene.simulation.ground_height)
        best, best_score, actives = None, -1.0, []
        for _ in range(min(args.frames, scene.simulation.frames)):
            stats = run.advance_frame()
            actives.append(sum(stats.active_per_level))
            # prefer frames that show the most levels at once, then the most deformed
            levels_shown = sum(1 for n in stats.active_per_level if n > 0)
            score = levels_shown + min(float(np.abs(run.snapshot().x - run.tree.vertex_rest).max()), 0.99)
            if score > best_score:
                best, best_score = viewer.render(surface_frame(run, scene.render.color_by)), score
        viewer.close()
        iio.imwrite(args.out if args.out else os.path.join(out_dir, f"{scene.name}.png"), best)
        print(f"{scene.name}: {time.perf_counter() - start:.1f} s for {len(actives)} frames, "
              f"active tets {min(actives)}..{max(actives)}")


if __name__ == "__main__":
    main()
