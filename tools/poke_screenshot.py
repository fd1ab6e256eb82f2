"""The README's poke picture: the interactive window pulling the cantilever's tip up with the mouse.

    xvfb-run -a python tools/poke_screenshot.py [--out docs/poke.png] [--frames 40]

It runs main.py's window (a real GGUI window on Xvfb's display) with the mouse and keys
scripted through GGUI's input calls: 'g' turns the poke on; once the beam has settled under
gravity (a third of the frames), the left button grabs the tip's top edge and drags it up a
fifth of the window over the next third; 'p' takes the screenshot in the last frame.
"""
import argparse
import os
import shutil
import sys
import tempfile
import types

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(ROOT, "docs", "poke.png"))
    parser.add_argument("--frames", type=int, default=90)
    args = parser.parse_args()

    import numpy as np
    import taichi as ti

    import main as app_main
    from sim.backend import init_taichi
    from sim.loading import load_scene
    from sim.render.camera import Camera

    init_taichi("cpu", "f32")
    from sim.runner import Run
    scene = load_scene(os.path.join(ROOT, "scenes", "cantilever.py"))
    run = Run(scene, os.path.join(ROOT, "scenes"), )
    corner = np.array([1.0, 0.25, 0.125])   # the middle of the tip's top edge
    pixels, _ = Camera.from_render(scene.render).project(corner[None])
    width, height = scene.render.resolution
    grab = np.array([pixels[0, 0] / width, 1 - pixels[0, 1] / height])   # window fractions, y up

    frames = args.frames
    grab_frame = frames // 3
    keys = {2: ["g"], frames - 1: ["p"]}
    polls = []

    def scripted_events(self, tag=None):
        real_events(self, tag)   # the real ones are drained
        polls.append(None)
        return [types.SimpleNamespace(key=key, type=ti.ui.PRESS) for key in keys.get(len(polls) - 1, [])]

    def scripted_cursor(self):
        lift = 0.2 * min(1.0, max(0, len(polls) - grab_frame) / (frames / 3))
        return (float(grab[0]), float(grab[1] + lift))

    def scripted_buttons(self, *buttons):
        return ti.ui.LMB in buttons and len(polls) > grab_frame

    real_events = ti.ui.Window.get_events
    ti.ui.Window.get_events = scripted_events
    ti.ui.Window.get_cursor_pos = scripted_cursor
    ti.ui.Window.is_pressed = scripted_buttons
    folder = tempfile.mkdtemp()
    here = os.getcwd()
    os.chdir(folder)   # the window saves screenshot_000.png in the working folder
    try:
        app_main.run_interactive(run, scene, max_frames=frames)
    finally:
        os.chdir(here)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    shutil.move(os.path.join(folder, "screenshot_000.png"), args.out)
    tip = run.probe_displacements()["tip"]
    print(f"wrote {args.out}: tip displaced {tip[1]:+.3f} m in y after {run.frame} frames")


if __name__ == "__main__":
    main()
