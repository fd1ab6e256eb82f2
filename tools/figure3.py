"""Paper Fig. 3: the anisotropic block (a) and the same block with its material frame rotated 90 degrees (b).

    python tools/figure3.py [--frames N] [--renderer software|auto|ggui] [--out out/figure3.png]

Runs scenes/anisotropic_block.py and scenes/anisotropic_block_rotated.py headless for N frames
(same block, camera and load; only the material frame differs), renders each one's last frame
coloured by hierarchy level, and writes one PNG: the two images side by side, each labelled with
its fibre direction and tip sag, over the tip sag of both against time.
"""
import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

SCENES = (
    ("anisotropic_block", "(a) fibres along the beam"),
    ("anisotropic_block_rotated", "(b) material frame rotated 90° about z"),
)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10,
                        help="frames to simulate (default 10 = 0.33 s: the rotated block near its largest sag)")
    parser.add_argument("--renderer", choices=["software", "auto", "ggui"], default="software")
    parser.add_argument("--arch", choices=["cpu", "cuda", "vulkan", "metal"], default="cpu")
    parser.add_argument("--out", default=os.path.join("out", "figure3.png"), help="the PNG to write")
    return parser.parse_args(argv)


def simulate(path, frames, renderer):
    """(last frame image (H, W, 3) uint8, times (F,) s, tip y displacement (F,) m, active per level, seconds)."""
    import numpy as np

    from sim.loading import load_scene
    from sim.output import surface_frame
    from sim.render import make_viewer
    from sim.runner import Run

    scene = load_scene(path)
    start = time.perf_counter()
    run = Run(scene, os.path.dirname(path), cache_dir=os.path.join(ROOT, ".cache", "precompute"),
              log=lambda *args: None)
    setup = time.perf_counter() - start
    print(f"  set-up {setup:.1f} s (precompute {'cached' if run.precompute.cache_hit else 'computed'})", flush=True)
    times, tip = [0.0], [0.0]
    for _ in range(frames):
        stats = run.advance_frame()
        run.check_health(stats)
        times.append(stats.time)
        tip.append(float(stats.probes["tip"][1]))
        print(f"  {scene.name} frame {stats.frame}/{frames}: tip {1e3 * tip[-1]:.1f} mm, "
              f"active per level {stats.active_per_level}", flush=True)
    viewer = make_viewer(renderer, scene.render, ground_height=scene.simulation.ground_height)
    try:
        image = viewer.render(surface_frame(run, scene.render.color_by))
    finally:
        viewer.close()
    return (np.asarray(image), np.array(times), np.array(tip), stats.active_per_level, scene,
            time.perf_counter() - start)


def compose(results, labels, path):
    """Both last frames side by side with their labels, tip sag against time below."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from sim.render import level_palette

    height, width = results[0][0].shape[:2]
    figure = plt.figure(figsize=(2 * width / 100, height / 100 + 3.2), dpi=100)
    grid = figure.add_gridspec(2, 2, height_ratios=[height / 100, 2.4], hspace=0.12, wspace=0.03)
    for column, ((image, times, tip, active, scene, _), label) in enumerate(zip(results, labels)):
        axes = figure.add_subplot(grid[0, column])
        axes.imshow(image)
        axes.set_axis_off()
        axes.set_title(f"{label}\ntip sag {-1e3 * tip[-1]:.0f} mm at t = {times[-1]:.2f} s, "
                       f"active tets per level {active}", fontsize=11)
    level_count = results[0][4].levels.count
    if results[0][4].render.color_by == "level":
        palette = level_palette(level_count)
        figure.legend(handles=[Patch(color=palette[k], label=f"level {k}") for k in range(level_count)],
                      loc="upper center", ncol=level_count, frameon=False, bbox_to_anchor=(0.5, 1.0))
    plot = figure.add_subplot(grid[1, :])
    for (image, times, tip, active, scene, _), label in zip(results, labels):
        plot.plot(times, 1e3 * tip, label=label, linewidth=2)
    plot.set_xlabel("time (s)")
    plot.set_ylabel("tip y displacement (mm)")
    plot.grid(alpha=0.3)
    plot.legend(loc="lower left")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    figure.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(figure)


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.frames < 1:
        print("error: --frames: a positive number of frames expected", file=sys.stderr)
        return 2
    from sim.backend import init_taichi

    init_taichi(args.arch, "f32")
    results = []
    for name, label in SCENES:
        print(f"{label}: scenes/{name}.py, {args.frames} frames", flush=True)
        results.append(simulate(os.path.join(ROOT, "scenes", f"{name}.py"), args.frames, args.renderer))
    compose(results, [label for _, label in SCENES], args.out)
    for (_, _, tip, _, scene, seconds), (_, label) in zip(results, SCENES):
        print(f"{scene.name}: tip sag {-1e3 * tip[-1]:.1f} mm (largest {-1e3 * tip.min():.1f} mm), {seconds:.1f} s")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
