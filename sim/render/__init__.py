"""Rendering, injected by main.py: the simulator produces SurfaceFrames, a viewer turns them into images.

    viewer = make_viewer("auto", scene.render, scene.simulation.ground_height)
    writer = FrameWriter("out/cantilever")
    writer.write(viewer.render(frame))   # frame: SurfaceFrame
    writer.finish(); viewer.close()

The caller initialises Taichi (``ti.init``) once per process before creating a GGUI or software
viewer. The null viewer and FrameWriter need no Taichi.
"""
from sim.render.colors import color_by_level, color_by_material, color_by_scalar, level_palette
from sim.render.frame import SurfaceFrame
from sim.render.writer import FrameWriter

VIEWER_KINDS = ("auto", "ggui", "software", "null")


class NullViewer:
    """Draws nothing (tests and benchmarks): render() returns None."""
    name = "null"

    def render(self, frame):
        return None

    def close(self):
        pass


def make_viewer(kind, render, ground_height=None, headless=True):
    """A viewer for ``render`` (a sim.scene.Render) and a ground plane at y = ground_height (m, or None).

    kind: "ggui" (Vulkan), "software" (Taichi rasteriser, any machine), "null", or "auto": GGUI when
    a test render in a separate process succeeds, else software, saying which and why in one line.
    headless=False shows a GGUI window while rendering (software and null ignore it).
    """
    if kind not in VIEWER_KINDS:
        raise ValueError(f"viewer kind: one of {', '.join(VIEWER_KINDS)} expected, got {kind!r}")
    if kind == "null":
        return NullViewer()
    if kind == "software":
        from sim.render.software import SoftwareViewer
        return SoftwareViewer(render, ground_height)
    from sim.render.ggui import GGUIViewer, probe_ggui
    if kind == "ggui":
        return GGUIViewer(render, ground_height, show_window=not headless)
    works, reason = probe_ggui()
    if works:
        try:
            viewer = GGUIViewer(render, ground_height, show_window=not headless)
            print(f"[render] GGUI: {reason}")
            return viewer
        except RuntimeError as error:  # the probe passed but this process's Taichi setup cannot use it
            reason = f"GGUI window failed in this process: {error}"
    from sim.render.software import SoftwareViewer
    print(f"[render] software rasteriser: {reason}")
    return SoftwareViewer(render, ground_height)


def run_window(app, render, ground_height=None, max_frames=None, color_by=None):
    """The interactive GGUI window (see sim.render.ggui.run_window); needs a display."""
    from sim.render.ggui import run_window as run
    return run(app, render, ground_height, max_frames=max_frames, color_by=color_by)


__all__ = ["SurfaceFrame", "make_viewer", "FrameWriter", "NullViewer", "run_window", "VIEWER_KINDS",
           "color_by_level", "color_by_scalar", "color_by_material", "level_palette"]
