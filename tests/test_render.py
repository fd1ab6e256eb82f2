"""Rendering: both renderers put the body where the camera says and agree with each other;
frames are written atomically and never mix between runs; the interactive window runs headless.

GGUI tests skip only when no Vulkan driver is installed and CI is unset; with CI set
(``.ci/run`` sets CI=true and installs Mesa's lavapipe driver) a missing driver is a failure.
"""
import os
import subprocess
import sys
import textwrap

import imageio.v2 as imageio_v2
import numpy as np
import pytest

from sim.render import (FrameWriter, SurfaceFrame, color_by_level, color_by_material, color_by_scalar,
                        level_palette, make_viewer)
from sim.render import writer as writer_module
from sim.render.legend import level_legend
from sim.scene import Render
from tests.system import IN_CI, require_vulkan, require_xvfb

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESOLUTION = (160, 120)
GROUND_HEIGHT = -0.5  # m, below the beam, so the ground shows around it
BOX_LOW, BOX_SIZE = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.25, 0.25])  # the cantilever's box, m
BOX_COLOR = (0.95, 0.55, 0.20)
SETTINGS = Render(resolution=RESOLUTION, camera_position=(0.5, 0.6, 2.2), camera_lookat=(0.5, 0.0, 0.0),
                  fov=45.0, wall_x=0.0)


def box_surface(cells=(8, 2, 2), low=BOX_LOW, size=BOX_SIZE, color=BOX_COLOR):
    """A box surface triangulated on a cells grid, each face with its own vertices (duplicated
    along edges, as the simulator does for hard colour edges), counter-clockwise seen from outside."""
    positions, triangles = [], []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3  # e_u x e_v = e_axis
        for side in (0, 1):
            nu, nv = cells[u], cells[v]
            a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
            points = np.zeros((a.size, 3))
            points[:, u], points[:, v], points[:, axis] = a.ravel(), b.ravel(), side
            start = sum(len(p) for p in positions)
            index = start + np.arange(a.size).reshape(nu + 1, nv + 1)
            quads = np.stack([index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]], -1).reshape(-1, 4)
            faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
            triangles.append(faces if side == 1 else faces[:, ::-1])
            positions.append(low + points * size)
    positions = np.concatenate(positions)
    return SurfaceFrame(positions, np.concatenate(triangles), np.tile(color, (len(positions), 1)))


def without_body(frame):
    """The same scene without the body's triangles: ground and wall only (sized from the same positions)."""
    return SurfaceFrame(frame.positions, np.zeros((0, 3), np.int32), frame.colors)


def project(render, points):
    """(N, 3) world points -> (N, 2) pixel coordinates (x right, y down) by textbook pinhole math,
    written here independently of sim.render.camera: y up, vertical fov, pixel rows from the top."""
    eye, target = np.array(render.camera_position), np.array(render.camera_lookat)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    width, height = render.resolution
    tan_half = np.tan(np.radians(render.fov) / 2)
    d = np.asarray(points, dtype=float) - eye
    depth = d @ forward
    x = (d @ right) / (depth * tan_half * width / height)
    y = (d @ up) / (depth * tan_half)
    return np.stack([(x + 1) / 2 * width, (1 - y) / 2 * height], axis=-1)


def projected_box_bounds(render):
    """(x_min, x_max, y_min, y_max) pixel bounds of the box's 8 corners."""
    corners = BOX_LOW + BOX_SIZE * np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    pixels = project(render, corners)
    return pixels[:, 0].min(), pixels[:, 0].max(), pixels[:, 1].min(), pixels[:, 1].max()


def foreground(image, background):
    """Pixels the body changed: any channel differs by more than 6/255 from the body-less image."""
    return np.abs(image.astype(np.int32) - background.astype(np.int32)).max(axis=2) > 6


def mask_bounds(mask):
    ys, xs = np.nonzero(mask)
    return xs.min(), xs.max() + 1, ys.min(), ys.max() + 1  # pixel edges, comparable with projected bounds


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def taichi_cpu():
    import taichi as ti

    from sim.backend import init_taichi
    # The simulator's arch; GGUI needs only a Vulkan driver besides. offline_cache=False: with
    # the on-disk kernel cache, GGUI's images came out blank when f64 tests had run earlier in
    # the process (tests/test_precompute.py, tests/test_quadratic.py; cause not found).
    init_taichi("cpu", "f32", offline_cache=False, fresh=True)
    return ti


@pytest.fixture(scope="module")
def viewers(taichi_cpu):
    made = {}

    def get(kind):
        if kind not in made:
            if kind == "ggui":
                require_vulkan()
            made[kind] = make_viewer(kind, SETTINGS, ground_height=GROUND_HEIGHT)
        return made[kind]

    yield get
    for viewer in made.values():
        viewer.close()


@pytest.fixture(scope="module")
def pictures(viewers):
    """kind -> (background without the body, image with it, foreground mask), rendered once."""
    cache = {}

    def get(kind):
        if kind not in cache:
            viewer, frame = viewers(kind), box_surface()
            background, image = viewer.render(without_body(frame)), viewer.render(frame)
            cache[kind] = background, image, foreground(image, background)
        return cache[kind]

    return get


# ---------------------------------------------------------------- what the renderers draw
@pytest.mark.parametrize("kind", ["software", "ggui"])
def test_body_appears_where_the_camera_projects_it(pictures, kind):
    background, image, mask = pictures(kind)
    assert image.shape == (RESOLUTION[1], RESOLUTION[0], 3) and image.dtype == np.uint8
    assert background.std() > 5, "the scenery (ground checker, wall) is missing"
    assert mask.sum() > 0.05 * mask.size, f"only {mask.sum()} foreground pixels: the body is not drawn"
    body = image[mask].astype(float).mean(axis=0)
    assert body[0] > body[2] + 40, f"foreground {body} is not the box's orange"
    expected = projected_box_bounds(SETTINGS)
    got = mask_bounds(mask)
    # Within 2 px: a pixel counts when its centre is covered, so edges move by up to one pixel.
    np.testing.assert_allclose(got, expected, atol=2.0, err_msg=f"silhouette {got} vs projection {expected}")


def test_renderers_agree(pictures):
    _, software, software_mask = pictures("software")
    _, ggui, ggui_mask = pictures("ggui")
    # The box covers ~1500 px, ~180 of them on its outline. Both renderers count a pixel when its
    # centre is covered (lavapipe: identical masks, IoU 1.0); another Vulkan driver may break ties on
    # outline pixels differently. IoU >= 0.96 tolerates a third of the outline disagreeing but not
    # the silhouette shifted by 2 px (IoU 0.946) or scaled by 3 %.
    overlap = iou(software_mask, ggui_mask)
    assert overlap >= 0.96, f"foreground IoU {overlap:.3f}"
    # Same lighting model (ambient + Lambert point lights): colours agree inside the shared mask.
    shared = software_mask & ggui_mask
    difference = np.abs(software.astype(int) - ggui.astype(int))[shared].mean()
    assert difference < 3.0, f"mean colour difference {difference:.2f}/255 on the body"


@pytest.mark.parametrize("kind", ["software", "ggui"])
def test_shading_follows_normals(pictures, kind):
    """The top and front faces' brightness ratio is the Lambert model's for normals +y and +z:
    colour x (ambient + sum of light colour x max(0, n.l)), the light direction from the face centre."""
    from sim.render.camera import AMBIENT, Camera
    _, image, _ = pictures(kind)
    centers = {"top": (0.5, 0.25, 0.125), "front": (0.5, 0.125, 0.25)}
    normals = {"top": (0.0, 1.0, 0.0), "front": (0.0, 0.0, 1.0)}
    measured, expected = {}, {}
    for face, center in centers.items():
        x, y = project(SETTINGS, [center])[0].astype(int)
        measured[face] = image[y, x, 0] / 255.0  # red channel: the box colour's largest
        light = AMBIENT
        for position, color in Camera.from_render(SETTINGS).lights():
            direction = np.subtract(position, center) / np.linalg.norm(np.subtract(position, center))
            light += color[0] * max(0.0, float(np.dot(normals[face], direction)))
        expected[face] = min(1.0, BOX_COLOR[0] * light)
    # 2/255 of rounding on each value, and the light direction varies a little across the pixel.
    for face in centers:
        assert abs(measured[face] - expected[face]) < 0.02, (face, measured, expected)
    assert measured["top"] > measured["front"] + 0.05, "the top should catch more of the key light"


def test_ggui_grows_its_buffers_for_bigger_frames(viewers, pictures):
    """A much finer surface (more corners than the first allocation) draws the same silhouette."""
    _, _, coarse_mask = pictures("ggui")
    viewer = viewers("ggui")
    fine = box_surface(cells=(40, 10, 10))
    assert 3 * fine.triangle_count > viewer.body_capacity
    mask = foreground(viewer.render(fine), viewer.render(without_body(fine)))
    assert iou(mask, coarse_mask) > 0.97


def test_ggui_draws_the_same_frame_the_same_way_every_time(viewers, pictures, taichi_cpu):
    """Regression: with Taichi 1.7.4's own Scene.mesh (uninitialised texture coordinates in its
    vertex buffer) the ground vanished from every frame after a Taichi field was created."""
    background, image, _ = pictures("ggui")
    viewer, frame = viewers("ggui"), box_surface()
    np.testing.assert_array_equal(viewer.render(without_body(frame)), background)
    late_field = taichi_cpu.field(taichi_cpu.f32, 16)  # the simulator may allocate between frames
    late_field.fill(1.0)
    for _ in range(2):
        np.testing.assert_array_equal(viewer.render(without_body(frame)), background)
        np.testing.assert_array_equal(viewer.render(frame), image)


def test_software_draws_the_plain_background_when_there_is_nothing(taichi_cpu):
    from sim.render.camera import BACKGROUND
    viewer = make_viewer("software", Render(resolution=(32, 24)), ground_height=None)
    image = viewer.render(SurfaceFrame(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3))))
    assert np.all(image == np.round(np.array(BACKGROUND) * 255).astype(np.uint8))


def test_near_plane_clipping_keeps_the_visible_part():
    from sim.render.geometry import clip_near
    view = np.array([[0, 0, 1.0], [1, 0, -1.0], [0, 1, 3.0]])  # corner 1 behind the camera
    attributes = np.arange(9, dtype=float).reshape(3, 3)
    clipped_view, clipped_attributes = clip_near(view, attributes, near=0.5)
    assert clipped_view.shape == (6, 3) and clipped_attributes.shape == (6, 3)
    assert clipped_view[:, 2].min() >= 0.5 - 1e-12
    # Winding kept: both pieces have the original's orientation in the (x, y) plane.
    for piece in clipped_view.reshape(2, 3, 3):
        assert np.cross(piece[1] - piece[0], piece[2] - piece[0])[2] > 0


def test_smooth_normals_weld_duplicates_but_keep_box_edges():
    from sim.render.geometry import SmoothNormals
    frame = box_surface(cells=(4, 2, 2))
    normals = SmoothNormals()(frame.positions, frame.triangles).reshape(-1, 3, 3)
    p = frame.positions[frame.triangles]
    face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    # Box faces meet at 90 degrees (beyond the crease angle): every corner keeps its face's normal.
    np.testing.assert_allclose(normals, np.repeat(face[:, None], 3, axis=1), atol=1e-6)
    # A gently folded strip (10 degrees) with vertices duplicated per triangle: shading is smooth.
    x = np.array([0.0, 1.0, 2.0])
    z = np.array([0.0, 0.0, np.sin(np.radians(10))])
    grid = np.array([[xi, yi, zi] for xi, zi in zip(x, z) for yi in (0.0, 1.0)])
    triangles = np.array([[0, 2, 3], [0, 3, 1], [2, 4, 5], [2, 5, 3]])
    duplicated = grid[triangles].reshape(-1, 3)
    smooth = SmoothNormals()(duplicated, np.arange(12).reshape(4, 3))
    for vertex in (2, 3):  # the two vertices on the fold, each copied into three triangles
        copies = smooth[np.flatnonzero(triangles.ravel() == vertex)]
        assert len(copies) == 3
        np.testing.assert_allclose(copies, np.repeat(copies[:1], 3, axis=0), atol=1e-6)
        # Between the flat face's normal (0, 0, 1) and the folded one's (-sin 10deg, 0, cos 10deg).
        assert -np.sin(np.radians(10)) < copies[0, 0] < 0.0, "not between the two faces' normals"


def test_auto_picks_ggui_when_vulkan_works(taichi_cpu, capsys):
    from sim.render.ggui import vulkan_driver_present
    viewer = make_viewer("auto", SETTINGS, ground_height=GROUND_HEIGHT)
    try:
        lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[render]")]
        assert len(lines) == 1, lines
        expected = "ggui" if vulkan_driver_present()[0] else "software"
        if expected == "software" and IN_CI:
            pytest.fail(f"CI is set but auto chose the software rasteriser: {lines[0]}")
        assert viewer.name == expected, lines[0]
        assert ("GGUI" if expected == "ggui" else "software") in lines[0]
    finally:
        viewer.close()


def test_null_viewer_draws_nothing():
    viewer = make_viewer("null", SETTINGS)
    assert viewer.name == "null" and viewer.render(box_surface()) is None
    viewer.close()


@pytest.mark.parametrize("kind", ["software", "ggui"])
def test_legend_and_edges_are_drawn(viewers, kind):
    """The legend's swatches carry the level colours inside its panel at the top left and change
    nothing elsewhere; an edge across the box's front face darkens the pixels it crosses."""
    viewer = viewers(kind)
    plain = viewer.render(box_surface())
    keyed = box_surface()
    keyed.legend = level_legend(3)
    with_legend = viewer.render(keyed)
    changed = np.any(with_legend != plain, axis=2)
    rows, cols = np.nonzero(changed)
    # a 160 x 120 picture is small: the panel may take most of its top-left quarter, no more
    assert rows.max() < 0.6 * RESOLUTION[1] and cols.max() < 0.6 * RESOLUTION[0], "the legend spills out of its corner"
    panel = with_legend[:rows.max() + 1, :cols.max() + 1].reshape(-1, 3).astype(int)
    for color in level_palette(3):
        distance = np.abs(panel - np.round(255 * color)).max(axis=1)
        assert distance.min() <= 2, f"level colour {color} missing from the legend"

    front_z = BOX_LOW[2] + BOX_SIZE[2]
    y = BOX_LOW[1] + 0.5 * BOX_SIZE[1]
    edged = box_surface()
    edged.edges = np.array([[[0.15, y, front_z], [0.85, y, front_z]]])
    with_edge = viewer.render(edged)
    pixels, _ = viewer.camera.project(np.array([[0.5, y, front_z]]))
    col, row = (int(v) for v in pixels[0])
    assert with_edge[row, col].max() < 60 < plain[row, col].max(), (with_edge[row, col], plain[row, col])
    assert np.all(with_edge[row + 3, col] == plain[row + 3, col]), "the edge is more than a few pixels wide"


def test_surface_edges_are_the_element_edges():
    """Every drawn edge segment is a side of a drawn surface triangle; a closed single-level
    linear surface has 3/2 edges per triangle; quadratic elements draw each edge through its
    node (two segments, and four triangles per element face); a refined tet's edges stay drawn."""
    from hierarchy.mesh import box_mesh
    from hierarchy.tree import build_hierarchy
    from sim.surface import SurfaceBuilder

    vertices, tets = box_mesh((2, 1, 1), (0.5, 0.25, 0.25))
    for quadratic in (False, True):
        tree = build_hierarchy(vertices, tets, 2, quadratic=quadratic)
        builder = SurfaceBuilder(tree)
        active = tree.tet_level == 0
        needed = np.zeros(tree.vertex_count, bool)
        needed[(tree.tet_nodes if quadratic else tree.tet_vertices)[active].reshape(-1)] = True
        triangles, _ = builder.triangles(active, needed)
        segments = builder.edge_segments(active, needed)
        sides = {tuple(sorted(pair)) for tri in triangles for pair in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
        assert {tuple(sorted(pair)) for pair in segments} <= sides
        faces = len(triangles) // 4 if quadratic else len(triangles)
        assert len(segments) == (2 if quadratic else 1) * 3 * faces // 2, (quadratic, len(segments), len(triangles))
        if not quadratic:   # refine tet 0: its children's edges are drawn, and still only triangle sides
            active[0] = False
            active[tree.tet_first_child[0]:tree.tet_first_child[0] + 8] = True
            needed[tree.tet_vertices[active].reshape(-1)] = True
            triangles, _ = builder.triangles(active, needed)
            segments = builder.edge_segments(active, needed)
            sides = {tuple(sorted(pair)) for tri in triangles
                     for pair in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
            assert {tuple(sorted(pair)) for pair in segments} <= sides and len(segments) > 3 * faces // 2


def test_surface_frame_rejects_bad_indices():
    with pytest.raises(ValueError, match="triangles"):
        SurfaceFrame(np.zeros((3, 3)), [[0, 1, 3]], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="colors"):
        SurfaceFrame(np.zeros((3, 3)), [[0, 1, 2]], np.zeros((2, 3)))


# ---------------------------------------------------------------- colours
def test_level_colours_run_from_cool_coarse_to_warm_fine_with_contrast():
    for count in range(2, 9):
        palette = level_palette(count)
        assert palette[0, 2] > palette[0, 0] + 0.3, "coarsest level is not blue"
        assert palette[-1, 0] > palette[-1, 2] + 0.4, "finest level is not red/orange"
        neighbours = np.linalg.norm(np.diff(palette, axis=0), axis=1)
        assert neighbours.min() > 0.2, f"{count} levels: adjacent colours too alike ({neighbours.min():.2f})"
    colors = color_by_level([0, 2, 1], 3)
    assert colors.shape == (3, 3) and colors.dtype == np.float32
    with pytest.raises(ValueError):
        color_by_level([3], 3)


def test_scalar_colours_brighten_monotonically():
    colors = color_by_scalar(np.linspace(0, 2, 50), vmax=2)
    luminance = colors @ np.array([0.2126, 0.7152, 0.0722])
    assert np.all(np.diff(luminance) > 0) and colors.min() >= 0 and colors.max() <= 1
    np.testing.assert_allclose(color_by_scalar([5.0], vmax=2), color_by_scalar([2.0], vmax=2))  # clipped


def test_material_colours_dark_and_light():
    dark, light = color_by_material([0, 1])
    assert light.sum() - dark.sum() > 1.2


# ---------------------------------------------------------------- frame files
def small_image(index, shape=(25, 33)):
    """An odd-sized image (the video pads it to even) whose colour encodes the index."""
    image = np.zeros(shape + (3,), np.uint8)
    image[..., 0] = 20 * index
    image[: shape[0] // 2, :, 1] = 200
    return image


def video_frame_count(path):
    reader = imageio_v2.get_reader(path)
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()


def listing(directory):
    return sorted(os.listdir(directory))


def test_interrupted_write_leaves_no_partial_png(tmp_path, monkeypatch):
    writer = FrameWriter(tmp_path / "run", video=True, fps=10)
    writer.write(small_image(0))
    writer.write(small_image(1))

    def encoder_dies_halfway(path, image):
        with open(path, "wb") as file:
            file.write(b"\x89PNG\r\n\x1a\n half a frame")
        raise KeyboardInterrupt

    monkeypatch.setattr(writer_module, "_write_png", encoder_dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        writer.write(small_image(2))
    assert listing(tmp_path / "run") == ["frame_00000.png", "frame_00001.png"]
    monkeypatch.undo()
    # As main.py does in its finally: the frames that exist become the video.
    video = writer.finish()
    assert video == tmp_path / "run" / "run.mp4"
    assert video_frame_count(video) == 2
    assert listing(tmp_path / "run") == ["frame_00000.png", "frame_00001.png", "run.mp4"]


def test_a_new_run_removes_the_previous_runs_files(tmp_path):
    directory = tmp_path / "cantilever"
    first = FrameWriter(directory, fps=10)
    for index in range(5):
        first.write(small_image(index))
    first.finish()
    (directory / ".partial-frame_00007.png").write_bytes(b"left by a killed run")
    (directory / "notes.txt").write_text("not ours")
    second = FrameWriter(directory, fps=10)
    assert listing(directory) == ["notes.txt"]
    second.write(small_image(0))
    second.write(small_image(1))
    video = second.finish()
    assert listing(directory) == ["cantilever.mp4", "frame_00000.png", "frame_00001.png", "notes.txt"]
    assert video_frame_count(video) == 2


def test_video_has_every_frame_with_even_size(tmp_path):
    writer = FrameWriter(tmp_path / "clip", fps=10)
    for index in range(7):
        writer.write(small_image(index))
    video = writer.finish()
    frames = [frame for frame in imageio_v2.get_reader(video)]  # list() would trust len() = inf
    assert len(frames) == len(list((tmp_path / "clip").glob("frame_*.png"))) == 7
    assert frames[0].shape == (26, 34, 3)
    # Colour survives encoding (yuv420p subsamples chroma, hence the loose tolerance).
    assert abs(int(frames[6][20, 16, 0]) - 120) < 20
    assert writer.finish() == video  # idempotent


def test_gif_when_no_mp4_encoder_works(tmp_path, monkeypatch):
    writer = FrameWriter(tmp_path / "clip", fps=10)
    for index in range(3):
        writer.write(small_image(index))

    def no_ffmpeg(*args, **kwargs):
        raise RuntimeError("no ffmpeg here")

    monkeypatch.setattr(writer_module.imageio_v2, "get_writer", no_ffmpeg)
    video = writer.finish()
    assert video.suffix == ".gif"
    assert len(imageio_v2.mimread(video)) == 3
    assert not [name for name in listing(tmp_path / "clip") if name.startswith(".partial-")]


def test_finish_after_keyboard_interrupt_uses_the_frames_written(tmp_path):
    writer = FrameWriter(tmp_path / "run", fps=10)
    with pytest.raises(KeyboardInterrupt):
        try:
            for index in range(10):
                if index == 3:
                    raise KeyboardInterrupt
                writer.write(small_image(index))
        finally:
            video = writer.finish()
    assert video_frame_count(video) == 3


# ---------------------------------------------------------------- the interactive window
def test_window_controls():
    from sim.render.camera import Camera
    from sim.render.ggui import WindowControls
    home = Camera((0.5, 0.6, 2.2), (0.5, 0.0, 0.0), 45.0, RESOLUTION)
    controls = WindowControls(home, "level")
    assert [controls.press(key) for key in (" ", "n", "r", "p", "Escape")] == \
        ["pause", "step", "reset", "screenshot", "close"]
    assert controls.press("c") is None and controls.color_by == "strain"
    controls.press("c"), controls.press("c")
    assert controls.color_by == "level"
    distance = np.linalg.norm(np.subtract(home.position, home.lookat))
    controls.press("=")
    assert np.isclose(np.linalg.norm(np.subtract(controls.camera().position, home.lookat)), 0.9 * distance)
    controls.drag(0.25, 0.0)  # a quarter of the window: a 45 degree turn about the lookat
    turned = np.subtract(controls.camera().position, home.lookat)
    assert np.isclose(turned[1], home.position[1] * 0.9) and not np.isclose(turned[0], 0.0)


def test_window_poke_picks_the_nearest_vertex_under_the_cursor():
    from sim.render.camera import Camera
    from sim.render.ggui import WindowControls
    controls = WindowControls(Camera((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), 45.0, RESOLUTION), "level")
    assert controls.press("g") is None and controls.poke
    # two points on the ray through the window's centre, one off it
    points = np.array([[0.0, 0.0, -0.5], [0.0, 0.0, 0.5], [0.4, 0.3, 0.0]])
    assert controls.pick(points, (0.5, 0.5)) == 1, "not the one nearest the camera"
    pixels, _ = controls.camera().project(points[2:])
    cursor = (pixels[0, 0] / RESOLUTION[0], 1 - pixels[0, 1] / RESOLUTION[1])
    assert controls.pick(points, cursor) == 2
    assert controls.pick(points, (0.05, 0.95)) is None, "picked with nothing near the cursor"
    # dragging moves the target in the plane through the picked point, facing the camera
    assert np.allclose(controls.target(points[2], cursor), points[2])
    moved = controls.target(points[2], (cursor[0], cursor[1] + 0.1))
    assert np.isclose(moved[2], points[2][2]) and moved[1] > points[2][1] + 0.05 and np.isclose(moved[0], points[2][0])


WINDOW_SCRIPT = textwrap.dedent("""
    import types
    import numpy as np, taichi as ti
    from sim.backend import init_taichi
    init_taichi("cpu", "f32")
    from sim.render import run_window
    from sim.scene import Render
    from tests.test_render import box_surface
    from sim.render.legend import level_legend

    class App:
        paused = False
        steps = 0
        colorings = []
        def step_frame(self):
            self.steps += 1
        def reset(self):
            self.steps = 0
        edges = []
        def surface_frame(self, color_by, edges):
            self.colorings.append(color_by)
            self.edges.append(str(edges))
            frame = box_surface()
            frame.positions[:, 1] -= 0.01 * self.steps * frame.positions[:, 0] ** 2  # it sags
            frame.legend = level_legend(3)
            if edges:
                frame.edges = frame.positions[frame.triangles[:, :2]]
            return frame

    # Key presses by frame, fed through GGUI's event call (the real events are still drained).
    SCRIPT = {1: [" "], 2: ["n"], 3: ["c"], 4: ["p"], 5: [" "], 6: ["e"], 7: ["Escape"]}
    polls = []
    real_get_events = ti.ui.Window.get_events
    def scripted_get_events(self, tag=None):
        real_get_events(self, tag)
        polls.append(None)
        return [types.SimpleNamespace(key=key, type=ti.ui.PRESS) for key in SCRIPT.get(len(polls) - 1, [])]
    ti.ui.Window.get_events = scripted_get_events

    app = App()
    render = Render(resolution=(160, 120), wall_x=0.0)
    frames = run_window(app, render, ground_height=-0.5, max_frames=int(__import__("sys").argv[1]))
    print(f"WINDOW frames={frames} steps={app.steps} colorings={','.join(app.colorings)} edges={','.join(app.edges)}")
""")


def run_window_script(max_frames, cwd):
    require_xvfb()
    require_vulkan()
    environment = dict(os.environ, PYTHONPATH=ROOT)
    result = subprocess.run(["xvfb-run", "-a", sys.executable, "-c", WINDOW_SCRIPT, str(max_frames)], cwd=cwd,
                            env=environment, capture_output=True, text=True, timeout=180)
    report = result.stdout[-2000:] + result.stderr[-2000:]
    assert result.returncode == 0, report
    lines = [line for line in result.stdout.splitlines() if line.startswith("WINDOW")]
    assert len(lines) == 1, report
    return dict(item.split("=") for item in lines[0].split()[1:])


def test_interactive_window_closes_after_max_frames(tmp_path):
    state = run_window_script(max_frames=3, cwd=tmp_path)
    # Frame 0 steps; frame 1 space pauses; frame 2 'n' steps once.
    assert state["frames"] == "3" and state["steps"] == "2", state


def test_interactive_window_keys(tmp_path):
    from imageio.v3 import imread
    state = run_window_script(max_frames=100, cwd=tmp_path)
    # 0 step | 1 pause | 2 'n' one step | 3 'c' strain | 4 'p' screenshot | 5 unpause, step | 6 step | 7 Esc
    assert state["frames"] == "7" and state["steps"] == "4", state
    assert state["colorings"].split(",") == ["level"] * 3 + ["strain"] * 4, state
    assert state["edges"].split(",") == ["False"] * 6 + ["True"], state   # 'e' in frame 6
    screenshot = imread(tmp_path / "screenshot_000.png")
    orange = (screenshot[..., 0].astype(int) - screenshot[..., 2]) > 60
    assert screenshot.shape[:2] == (120, 160) and orange.sum() > 500, "the body is missing from the screenshot"


def test_main_window_ends_after_frames(tmp_path):
    """main.py with a display opens the window; --frames makes it end by itself (scripted use)."""
    require_xvfb()
    require_vulkan()
    result = subprocess.run(["xvfb-run", "-a", sys.executable, os.path.join(ROOT, "main.py"), "scenes/cantilever.py",
                             "--frames", "2", "--element", "linear", "--res", "320x180"],
                            cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
