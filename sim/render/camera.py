"""Camera and lighting shared by every renderer, so their pictures of one frame agree.

Conventions (the same as GGUI's ``ti.ui.Camera``): right-handed world, y up; the camera
looks from ``position`` towards ``lookat``; ``fov`` is the vertical field of view in degrees;
pixel (0, 0) is the top-left corner of the image and pixel centres sit at +0.5.
"""
from dataclasses import dataclass

import numpy as np

NEAR = 0.02  # m, near clipping distance (both renderers)
FAR = 1000.0  # m

AMBIENT = 0.32  # ambient light intensity (grey)


def _normalized(vector):
    vector = np.asarray(vector, dtype=np.float64)
    length = np.linalg.norm(vector)
    if not length > 0:
        raise ValueError(f"zero-length direction {vector}")
    return vector / length


@dataclass(frozen=True)
class Camera:
    """A perspective pinhole camera. position, lookat: m; fov: vertical, degrees; resolution: (width, height) px."""
    position: tuple
    lookat: tuple
    fov: float
    resolution: tuple
    up: tuple = (0.0, 1.0, 0.0)

    @classmethod
    def from_render(cls, render):
        return cls(tuple(map(float, render.camera_position)), tuple(map(float, render.camera_lookat)),
                   float(render.fov), tuple(map(int, render.resolution)))

    def basis(self):
        """(right, true_up, forward) unit vectors in world coordinates."""
        forward = _normalized(np.subtract(self.lookat, self.position))
        up = np.asarray(self.up, dtype=np.float64)
        if abs(np.dot(forward, _normalized(up))) > 0.999:  # looking straight up or down
            up = np.array([0.0, 0.0, -1.0]) if forward[1] < 0 else np.array([0.0, 0.0, 1.0])
        right = _normalized(np.cross(forward, up))
        return right, np.cross(right, forward), forward

    def to_view(self, points):
        """(N, 3) world points -> (N, 3) camera coordinates (x right, y up, depth along the view)."""
        right, up, forward = self.basis()
        relative = np.asarray(points, dtype=np.float64) - np.asarray(self.position)
        return np.stack([relative @ right, relative @ up, relative @ forward], axis=-1)

    def view_to_pixels(self, view):
        """(N, 3) camera coordinates (depth > 0) -> (N, 2) continuous pixel coordinates (x right, y down)."""
        width, height = self.resolution
        focal = 1.0 / np.tan(np.radians(self.fov) / 2)
        depth = view[:, 2]
        ndc_x = view[:, 0] / depth * focal * height / width
        ndc_y = view[:, 1] / depth * focal
        return np.stack([(ndc_x + 1) * 0.5 * width, (1 - ndc_y) * 0.5 * height], axis=-1)

    def project(self, points):
        """(N, 3) world points -> (N, 2) pixel coordinates and (N,) depths, m (behind the camera: depth <= 0)."""
        view = self.to_view(points)
        return self.view_to_pixels(view), view[:, 2]

    def lights(self):
        """Point lights [(position m, colour)], placed relative to the camera: a key light above
        and to the right, a weak fill from the left. GGUI lights with Lambert terms only,
        without fall-off, so the software renderer uses exactly that model too."""
        right, up, forward = self.basis()
        target = np.asarray(self.lookat, dtype=np.float64)
        distance = 20.0 * max(np.linalg.norm(np.subtract(self.position, self.lookat)), 0.1)
        key = target + distance * _normalized(0.35 * right + 0.6 * up - 0.75 * forward)
        fill = target + distance * _normalized(-0.8 * right + 0.2 * up - 0.6 * forward)
        return [(tuple(key), (0.72, 0.72, 0.70)), (tuple(fill), (0.22, 0.23, 0.26))]


# One light clear colour (GGUI's canvas background): no full-screen image upload per frame.
BACKGROUND = (0.95, 0.96, 0.98)


def orbit(camera, yaw, pitch, zoom=1.0):
    """The camera turned about its lookat by yaw (about world y) and pitch (radians), distance scaled by zoom."""
    offset = np.subtract(camera.position, camera.lookat)
    radius = np.linalg.norm(offset) * zoom
    current_yaw = np.arctan2(offset[0], offset[2])
    current_pitch = np.arcsin(np.clip(offset[1] / np.linalg.norm(offset), -1, 1))
    new_yaw = current_yaw + yaw
    new_pitch = np.clip(current_pitch + pitch, -1.45, 1.45)  # stay short of the poles
    direction = np.array([np.cos(new_pitch) * np.sin(new_yaw), np.sin(new_pitch), np.cos(new_pitch) * np.cos(new_yaw)])
    return Camera(tuple(np.asarray(camera.lookat) + radius * direction), camera.lookat, camera.fov, camera.resolution)
