"""GGUI (Vulkan) rendering: headless frames, and the interactive window.

GGUI lights a mesh with ``colour x (ambient + sum of max(0, n.l) x light colour)`` and nothing
else (measured with Taichi 1.7.4: no fall-off, no specular; it culls no faces, and two_sided=True
would light with |n.l|, so meshes are drawn one-sided); the software renderer uses the same model.
"""
import ctypes
import ctypes.util
import glob
import os
import subprocess
import sys

import numpy as np
import taichi as ti
from taichi.ui.utils import get_field_info

from sim.render.camera import AMBIENT, BACKGROUND, FAR, NEAR, Camera, orbit
from sim.render.geometry import Corners, SmoothNormals, body_corners, edge_ribbons, scenery_corners
from sim.render.legend import draw_legend, text_lines

_ICD_DIRECTORIES = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d",
                    os.path.expanduser("~/.local/share/vulkan/icd.d"))


def vulkan_driver_present():
    """(found, description): is a Vulkan loader with at least one driver (ICD) installed?"""
    try:
        ctypes.CDLL(ctypes.util.find_library("vulkan") or "libvulkan.so.1")
    except OSError:
        return False, "no Vulkan loader (libvulkan.so.1; apt-get install libvulkan1)"
    named = [path for name in ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")
             for path in os.environ.get(name, "").split(os.pathsep) if path]
    if named:  # the loader then looks nowhere else
        icds = [path for path in named if os.path.exists(path)]
    else:
        icds = [path for directory in _ICD_DIRECTORIES for path in sorted(glob.glob(os.path.join(directory, "*.json")))]
    if not icds:
        return False, "no Vulkan driver (ICD) installed (apt-get install mesa-vulkan-drivers)"
    return True, "Vulkan drivers: " + ", ".join(os.path.basename(path) for path in icds)


# Render one red triangle on white with GGUI in a fresh process: a broken driver may abort the
# process instead of raising, so the caller's process never touches it before this succeeds.
_PROBE_SCRIPT = """
import numpy as np, taichi as ti
ti.init(arch=ti.cpu, log_level=ti.ERROR)
window = ti.ui.Window("probe", (32, 32), show_window=False)
vertices = ti.Vector.field(3, ti.f32, 3)
vertices.from_numpy(np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32))
camera = ti.ui.Camera()
camera.position(0, 0, 3); camera.lookat(0, 0, 0); camera.up(0, 1, 0)
scene = window.get_scene(); scene.set_camera(camera); scene.ambient_light((1, 1, 1))
scene.mesh(vertices, color=(1, 0, 0), two_sided=True)
canvas = window.get_canvas(); canvas.set_background_color((1, 1, 1)); canvas.scene(scene)
pixel = window.get_image_buffer_as_numpy()[16, 16]
print("GGUI_PROBE", "ok" if pixel[0] > 0.9 and pixel[1] < 0.1 else f"wrong pixel {pixel}")
"""
_probe_result = None


def probe_ggui(timeout_s=120):
    """(works, reason), cached for the process: can GGUI render headless here?"""
    global _probe_result
    if _probe_result is not None:
        return _probe_result
    found, description = vulkan_driver_present()
    if not found:
        _probe_result = (False, description)
        return _probe_result
    try:
        result = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT], capture_output=True, text=True,
                                timeout=timeout_s)
        lines = [line for line in result.stdout.splitlines() if line.startswith("GGUI_PROBE")]
        if lines == ["GGUI_PROBE ok"]:
            _probe_result = (True, f"headless GGUI renders ({description})")
        else:
            detail = lines[0][len("GGUI_PROBE "):] if lines else \
                (result.stderr.strip().splitlines() or [f"exit code {result.returncode}"])[-1]
            _probe_result = (False, f"GGUI test render failed: {detail}")
    except subprocess.TimeoutExpired:
        _probe_result = (False, f"GGUI test render hung for {timeout_s} s")
    return _probe_result


class _VertexBuffer:
    """Unindexed triangle corners in GGUI's vertex layout, handed straight to the GGUI scene.

    Taichi 1.7.4's ``Scene.mesh`` packs fields into a vertex buffer made with ``np.ndarray``
    (uninitialised) and never writes its texture-coordinate columns; the garbage there makes
    whole meshes vanish from later frames, depending on what the allocator hands back. So we
    build the buffer ourselves, zero-filled, in the same layout, and pass it to the scene's
    native ``mesh`` call (which copies it before returning).
    """
    # Per vertex: position (3), normal (3), texture coordinates (2, unused: zero), RGBA (4).
    STRIDE = 12

    def __init__(self):
        self.data = np.zeros((0, self.STRIDE), np.float32)
        self.count = 0

    def upload(self, corners):
        self.count = len(corners.positions)
        if self.count > len(self.data):
            self.data = np.zeros((max(self.count, 2 * len(self.data), 3 * 1024), self.STRIDE), np.float32)
        rows = self.data[:self.count]
        rows[:, 0:3] = corners.positions
        rows[:, 3:6] = corners.normals
        rows[:, 8:11] = corners.colors
        rows[:, 11] = 1.0

    def draw(self, scene):
        if self.count:
            # Arguments as taichi.ui.scene.SceneV2.mesh passes them: per-vertex colour, no index
            # buffer, fallback colour, one-sided lighting, index count/offset, vertex count/offset,
            # no wireframe.
            scene.scene.mesh(get_field_info(self.data[:self.count]), True, get_field_info(None),
                             (0.5, 0.5, 0.5), False, self.count, 0, self.count, 0, False)


class GGUIViewer:
    """Renders SurfaceFrames with GGUI; headless (``show_window=False``) or in a visible window."""
    name = "ggui"

    def __init__(self, render, ground_height=None, show_window=False, title="Adaptive FEM"):
        self.camera = Camera.from_render(render)
        self.ground_height = ground_height
        self.wall_x = render.wall_x
        self.show_window = show_window
        self.window = ti.ui.Window(title, self.camera.resolution, show_window=show_window, vsync=show_window)
        self.canvas = self.window.get_canvas()
        self.scene = self.window.get_scene()
        self._ti_camera = ti.ui.Camera()
        self._smooth_normals = SmoothNormals()
        self._body = _VertexBuffer()
        self._scenery = None

    @property
    def body_capacity(self):
        """Triangle corners the body's vertex buffer holds before it must grow."""
        return len(self._body.data)

    def draw(self, frame, camera=None):
        """Lay out one frame on the canvas (seen from ``camera``, default the scene's)."""
        camera = camera or self.camera
        if self._scenery is None:
            self._scenery = _VertexBuffer()
            self._scenery.upload(scenery_corners(frame, self.ground_height, self.wall_x))
        self._body.upload(Corners.concatenate([body_corners(frame, self._smooth_normals),
                                               edge_ribbons(frame.edges, camera)]))
        self._ti_camera.position(*camera.position)
        self._ti_camera.lookat(*camera.lookat)
        self._ti_camera.up(*camera.up)
        self._ti_camera.fov(camera.fov)
        self._ti_camera.z_near(NEAR)
        self._ti_camera.z_far(FAR)
        self.scene.set_camera(self._ti_camera)
        self.scene.ambient_light((AMBIENT,) * 3)
        for position, color in camera.lights():
            self.scene.point_light(position, color)
        self._scenery.draw(self.scene)
        self._body.draw(self.scene)
        self.canvas.set_background_color(BACKGROUND)
        self.canvas.scene(self.scene)

    def render(self, frame):
        """The frame as an (H, W, 3) uint8 image (also shown when the window is visible)."""
        self.draw(frame)
        buffer = self.window.get_image_buffer_as_numpy()  # (W, H, 4) float in [0, 1], y up
        image = draw_legend((np.clip(buffer[:, ::-1, :3].transpose(1, 0, 2), 0, 1) * 255 + 0.5).astype(np.uint8),
                            frame.legend)
        if self.show_window:  # reading the buffer used up this frame's drawing: lay it out again
            self.draw(frame)
            self.window.show()
        return image

    def close(self):
        if self.window is not None:
            self.window.destroy()
            self.window = None


COLORINGS = ("level", "strain", "material")


class WindowControls:
    """Key and mouse state of the interactive window, apart from GGUI so it can be tested alone.

    Keys: space pause, n single step, r reset, c cycle colouring, e element edges on/off,
    g poke on/off, p screenshot, Esc close, = / + / Up zoom in, - / Down zoom out, Left / Right
    turn; right mouse drag orbits; with poke on, left drag pulls the body by the surface corner
    under the cursor with a spring (sim.runner.Run.pull).
    """
    HELP = ("controls: right-drag orbit, g poke (then left-drag pulls the body), =/- or Up/Down zoom, "
            "Left/Right turn, space pause, n step, r reset, c colouring, e edges, p screenshot, Esc close")
    ZOOM_STEP = 0.9  # distance factor per zoom key press
    PICK_RADIUS = 0.04  # of the window height: how near the cursor a vertex must be to be grabbed

    def __init__(self, camera, color_by="level", edges=False):
        self.home = camera
        self.color_by = color_by
        self.edges = edges
        self.yaw = 0.0  # rad
        self.pitch = 0.0  # rad
        self.zoom = 1.0
        self.poke = False

    def press(self, key):
        """Apply a key; returns the action the loop must carry out ("pause", "step", "reset",
        "screenshot", "close") or None when the key only changed the view or colouring."""
        if key == ti.ui.ESCAPE:
            return "close"
        if key == ti.ui.SPACE:
            return "pause"
        if key in ("n", "r", "p"):
            return {"n": "step", "r": "reset", "p": "screenshot"}[key]
        if key == "c":
            self.color_by = COLORINGS[(COLORINGS.index(self.color_by) + 1) % len(COLORINGS)]
        elif key == "e":
            self.edges = not self.edges
        elif key == "g":
            self.poke = not self.poke
        elif key in ("=", "+", ti.ui.UP):
            self.zoom *= self.ZOOM_STEP
        elif key in ("-", ti.ui.DOWN):
            self.zoom /= self.ZOOM_STEP
        elif key in (ti.ui.LEFT, ti.ui.RIGHT):
            self.yaw += 0.1 if key == ti.ui.LEFT else -0.1
        return None

    def drag(self, dx, dy):
        """Orbit by a cursor move (dx, dy in window fractions, y up): a full width turns half a circle."""
        self.yaw -= np.pi * dx
        self.pitch -= np.pi * dy
        self.pitch = float(np.clip(self.pitch, -1.4, 1.4))

    def camera(self):
        return orbit(self.home, self.yaw, self.pitch, self.zoom)

    def pick(self, points, cursor):
        """Index into ``points`` (K, 3) m of the one nearest the camera among those within
        PICK_RADIUS of the cursor (x, y in window fractions, y up) on screen; None if none."""
        camera = self.camera()
        pixels, depth = camera.project(points)
        width, height = camera.resolution
        at = np.array([cursor[0] * width, (1 - cursor[1]) * height])
        near = (np.linalg.norm(pixels - at, axis=1) <= self.PICK_RADIUS * height) & (depth > 0)
        if not near.any():
            return None
        candidates = np.flatnonzero(near)
        return int(candidates[np.argmin(depth[candidates])])

    def target(self, anchor, cursor):
        """The point under the cursor on the plane through ``anchor`` (3,) m facing the camera."""
        camera = self.camera()
        right, up, forward = camera.basis()
        width, height = camera.resolution
        half = np.tan(np.radians(camera.fov) / 2)
        ray = forward + (2 * cursor[0] - 1) * half * width / height * right + (2 * cursor[1] - 1) * half * up
        position = np.asarray(camera.position, dtype=np.float64)
        reach = np.dot(np.asarray(anchor) - position, forward) / np.dot(ray, forward)
        return position + reach * ray


def _screenshot_path():
    index = 0
    while os.path.exists(f"screenshot_{index:03d}.png"):
        index += 1
    return f"screenshot_{index:03d}.png"


def run_window(app, render, ground_height=None, max_frames=None, color_by=None, title="Adaptive FEM"):
    """Show ``app`` in an interactive GGUI window until Esc, closing it, or ``max_frames`` frames.

    app: any object with step_frame(), reset(), surface_frame(color_by, edges) -> SurfaceFrame
    and a boolean attribute ``paused``; for the poke also pickable() -> (indices (K,), positions
    (K, 3) m) and pull(vertex index or None, target (3,) m). Returns the number of frames shown.
    """
    viewer = GGUIViewer(render, ground_height, show_window=True, title=title)
    controls = WindowControls(viewer.camera, color_by or render.color_by, render.edges)
    print(WindowControls.HELP)
    window = viewer.window
    frames = 0
    last_cursor = None
    grabbed = None   # (vertex index, the plane's anchor) while the left button pulls
    can_poke = hasattr(app, "pull")
    try:
        while window.running:
            step_once = screenshot = close = False
            for event in window.get_events(ti.ui.PRESS):
                action = controls.press(event.key)
                if action == "close":
                    close = True
                elif action == "pause":
                    app.paused = not app.paused
                elif action == "step":
                    step_once = True
                elif action == "reset":
                    app.reset()
                elif action == "screenshot":
                    screenshot = True
            if close:
                break
            cursor = window.get_cursor_pos()
            if window.is_pressed(ti.ui.RMB) and last_cursor is not None:
                controls.drag(cursor[0] - last_cursor[0], cursor[1] - last_cursor[1])
            last_cursor = cursor
            if can_poke:
                if controls.poke and window.is_pressed(ti.ui.LMB):
                    if grabbed is None:
                        indices, positions = app.pickable()
                        picked = controls.pick(positions, cursor) if len(indices) else None
                        grabbed = None if picked is None else (indices[picked], positions[picked])
                    if grabbed is not None:
                        app.pull(grabbed[0], controls.target(grabbed[1], cursor))
                elif grabbed is not None:
                    grabbed = None
                    app.pull(None, None)
            if not app.paused or step_once:
                app.step_frame()
            frame = app.surface_frame(controls.color_by, controls.edges)
            viewer.draw(frame, controls.camera())
            if frame.legend is not None:   # the window's canvas takes no overlay: ImGui text instead
                lines = text_lines(frame.legend)
                with window.get_gui().sub_window("legend", 0.01, 0.01, 0.24, 0.03 + 0.04 * len(lines)) as gui:
                    for text, color in lines:
                        gui.text(text, color=color)
            if screenshot:  # must come before show()
                path = _screenshot_path()
                window.save_image(path)
                print(f"saved {path}")
            window.show()
            frames += 1
            if max_frames is not None and frames >= max_frames:
                break
    finally:
        viewer.close()
    return frames
