"""A small software rasteriser in Taichi kernels: the image output of machines without Vulkan.

One pass scatters every triangle's pixels into a 64-bit z-buffer whose key packs the depth
(1/depth as float bits: bigger is nearer) above the triangle index, so one atomic max both
depth-tests and picks the winner deterministically. A second pass shades each pixel from its
winning triangle: perspective-correct interpolation of position, normal and colour, then the
same Lambert model GGUI uses (camera.lights, camera.AMBIENT). Edges and the legend are drawn
as GGUIViewer draws them (geometry.edge_ribbons, legend.draw_legend).
"""
import numpy as np
import taichi as ti

from sim.render.camera import AMBIENT, BACKGROUND, NEAR, Camera
from sim.render.geometry import Corners, SmoothNormals, body_corners, clip_near, edge_ribbons, scenery_corners
from sim.render.legend import draw_legend


@ti.func
def _edge(ax, ay, bx, by, px, py):
    """Twice the signed area of (a, b, p): > 0 when p is left of a -> b (y down: clockwise on screen)."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@ti.kernel
def _rasterize(screen: ti.types.ndarray(), triangle_count: ti.i32, zbuffer: ti.types.ndarray()):
    """screen: (3K, 3) per corner (pixel x, pixel y, 1/depth); zbuffer: (H, W) int64 keys, 0 = empty."""
    height, width = zbuffer.shape[0], zbuffer.shape[1]
    for t in range(triangle_count):
        ax, ay, aw = screen[3 * t, 0], screen[3 * t, 1], screen[3 * t, 2]
        bx, by, bw = screen[3 * t + 1, 0], screen[3 * t + 1, 1], screen[3 * t + 1, 2]
        cx, cy, cw = screen[3 * t + 2, 0], screen[3 * t + 2, 1], screen[3 * t + 2, 2]
        area = _edge(ax, ay, bx, by, cx, cy)
        x_low = ti.max(0, ti.cast(ti.floor(ti.min(ax, bx, cx)), ti.i32))
        x_high = ti.min(width - 1, ti.cast(ti.ceil(ti.max(ax, bx, cx)), ti.i32))
        y_low = ti.max(0, ti.cast(ti.floor(ti.min(ay, by, cy)), ti.i32))
        y_high = ti.min(height - 1, ti.cast(ti.ceil(ti.max(ay, by, cy)), ti.i32))
        if ti.abs(area) > 1e-9:
            inverse_area = 1.0 / area
            for y in range(y_low, y_high + 1):
                for x in range(x_low, x_high + 1):
                    px, py = x + 0.5, y + 0.5
                    w0 = _edge(bx, by, cx, cy, px, py) * inverse_area
                    w1 = _edge(cx, cy, ax, ay, px, py) * inverse_area
                    w2 = 1.0 - w0 - w1
                    if w0 >= 0 and w1 >= 0 and w2 >= 0:
                        inverse_depth = w0 * aw + w1 * bw + w2 * cw
                        key = (ti.cast(ti.bit_cast(ti.cast(inverse_depth, ti.f32), ti.i32), ti.i64) << 32) \
                            | ti.cast(t, ti.i64)
                        ti.atomic_max(zbuffer[y, x], key)


@ti.kernel
def _shade(screen: ti.types.ndarray(), attributes: ti.types.ndarray(), zbuffer: ti.types.ndarray(),
           background: ti.types.vector(3, ti.f32), lights: ti.types.ndarray(), light_count: ti.i32,
           ambient: ti.f32, image: ti.types.ndarray()):
    """attributes: (3K, 9) position m, normal, colour per corner; background: RGB;
    lights: (L, 6) position m, colour; image: (H, W, 3) uint8 output.
    Both sides of a face are drawn and lit by its normal alone, as GGUI does (two_sided=False)."""
    for y, x in ti.ndrange(zbuffer.shape[0], zbuffer.shape[1]):
        key = zbuffer[y, x]
        color = background
        if key != 0:
            t = ti.cast(key & ti.i64(0xFFFFFFFF), ti.i32)
            ax, ay, aw = screen[3 * t, 0], screen[3 * t, 1], screen[3 * t, 2]
            bx, by, bw = screen[3 * t + 1, 0], screen[3 * t + 1, 1], screen[3 * t + 1, 2]
            cx, cy, cw = screen[3 * t + 2, 0], screen[3 * t + 2, 1], screen[3 * t + 2, 2]
            px, py = x + 0.5, y + 0.5
            inverse_area = 1.0 / _edge(ax, ay, bx, by, cx, cy)
            # Screen-space weights divided by depth, renormalised: perspective-correct.
            w0 = _edge(bx, by, cx, cy, px, py) * inverse_area * aw
            w1 = _edge(cx, cy, ax, ay, px, py) * inverse_area * bw
            w2 = ti.max(0.0, 1.0 - _edge(bx, by, cx, cy, px, py) * inverse_area
                        - _edge(cx, cy, ax, ay, px, py) * inverse_area) * cw
            total = w0 + w1 + w2
            w0, w1, w2 = w0 / total, w1 / total, w2 / total
            value = ti.Vector.zero(ti.f32, 9)
            for k in ti.static(range(9)):
                value[k] = w0 * attributes[3 * t, k] + w1 * attributes[3 * t + 1, k] + w2 * attributes[3 * t + 2, k]
            position = ti.Vector([value[0], value[1], value[2]])
            normal = ti.Vector([value[3], value[4], value[5]]).normalized(1e-12)
            base = ti.Vector([value[6], value[7], value[8]])
            light = ti.Vector([ambient, ambient, ambient])
            for i in range(light_count):
                direction = (ti.Vector([lights[i, 0], lights[i, 1], lights[i, 2]]) - position).normalized(1e-12)
                light += ti.max(0.0, normal.dot(direction)) * ti.Vector([lights[i, 3], lights[i, 4], lights[i, 5]])
            color = ti.min(1.0, base * light)
        for k in ti.static(range(3)):
            image[y, x, k] = ti.cast(ti.min(255.0, ti.max(0.0, color[k]) * 255.0 + 0.5), ti.u8)


class SoftwareViewer:
    """Renders SurfaceFrames into (H, W, 3) uint8 images with Taichi kernels on the current arch."""
    name = "software"

    def __init__(self, render, ground_height=None):
        self.camera = Camera.from_render(render)
        self.ground_height = ground_height
        self.wall_x = render.wall_x
        self._scenery = None  # ground and wall corners, sized from the first frame's body
        self._smooth_normals = SmoothNormals()
        self._background = ti.Vector(BACKGROUND, dt=ti.f32)
        lights = self.camera.lights()
        self._lights = np.array([list(p) + list(c) for p, c in lights], dtype=np.float32)

    def render(self, frame):
        """The frame as an (H, W, 3) uint8 image."""
        if self._scenery is None:
            self._scenery = scenery_corners(frame, self.ground_height, self.wall_x)
        corners = Corners.concatenate([self._scenery, body_corners(frame, self._smooth_normals),
                                       edge_ribbons(frame.edges, self.camera)])
        width, height = self.camera.resolution
        attributes = np.concatenate([corners.positions, corners.normals, corners.colors], axis=1)
        view, attributes = clip_near(self.camera.to_view(corners.positions), attributes, NEAR)
        pixels = self.camera.view_to_pixels(view)
        screen = np.ascontiguousarray(np.column_stack([pixels, 1.0 / view[:, 2]]), dtype=np.float32)
        attributes = np.ascontiguousarray(attributes, dtype=np.float32)
        zbuffer = np.zeros((height, width), dtype=np.int64)
        image = np.empty((height, width, 3), dtype=np.uint8)
        triangle_count = len(screen) // 3
        if triangle_count:
            _rasterize(screen, triangle_count, zbuffer)
        else:  # the kernels need non-empty arrays
            screen, attributes = np.zeros((3, 3), np.float32), np.zeros((3, 9), np.float32)
        _shade(screen, attributes, zbuffer, self._background, self._lights, len(self._lights), AMBIENT, image)
        return draw_legend(image, frame.legend)

    def close(self):
        pass
