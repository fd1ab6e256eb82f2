"""Geometry both renderers draw, as unindexed triangle corners.

A corner array holds one row per triangle corner, three consecutive rows per triangle:
positions (3K, 3) m, normals (3K, 3) unit, colours (3K, 3) in [0, 1].
"""
from dataclasses import dataclass

import numpy as np

CREASE_DEGREES = 50.0  # faces meeting at a sharper angle keep their own normals (box edges stay crisp)

GROUND_COLORS = ((0.92, 0.92, 0.92), (0.84, 0.84, 0.85))  # checker tiles
WALL_COLOR = (0.33, 0.33, 0.35)
WALL_THICKNESS = 0.06  # m


@dataclass
class Corners:
    positions: np.ndarray  # (3K, 3) float32, m
    normals: np.ndarray  # (3K, 3) float32, unit
    colors: np.ndarray  # (3K, 3) float32

    @property
    def triangle_count(self):
        return len(self.positions) // 3

    @staticmethod
    def concatenate(parts):
        parts = [part for part in parts if part is not None and len(part.positions)]
        if not parts:
            return Corners(*(np.zeros((0, 3), np.float32) for _ in range(3)))
        return Corners(*(np.concatenate([getattr(p, name) for p in parts]).astype(np.float32)
                         for name in ("positions", "normals", "colors")))


def _unit_rows(vectors):
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0)


class SmoothNormals:
    """Area-weighted corner normals, averaged over every corner at the same position whose face
    lies within CREASE_DEGREES of the corner's own face (vertices the caller duplicated for hard
    colour edges are welded back for shading).

    The welding and the corner neighbour pairs depend only on the topology, so they are kept
    while the triangles (and the vertex count) stay the same; only face normals are redone per frame.
    """

    def __init__(self, crease_degrees=CREASE_DEGREES):
        self.crease_cos = np.cos(np.radians(crease_degrees))
        self._triangles = None
        self._vertex_count = -1
        self._pairs = None

    def _neighbour_pairs(self, positions, triangles):
        """(corner a, corner b) index pairs of corners sharing a position (a == b included)."""
        _, position_id = np.unique(positions, axis=0, return_inverse=True)
        corner_position = position_id.reshape(-1)[triangles.reshape(-1)]
        order = np.argsort(corner_position, kind="stable")
        sorted_ids = corner_position[order]
        group_start = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
        group_size = np.diff(np.r_[group_start, len(sorted_ids)])
        member_group = np.repeat(np.arange(len(group_start)), group_size)
        size = group_size[member_group]  # for each sorted corner: how many share its position
        first = np.repeat(np.arange(len(order)), size)
        rank = np.arange(size.sum()) - np.repeat(np.cumsum(size) - size, size)
        second = group_start[member_group][first] + rank
        return order[first], order[second]

    def __call__(self, positions, triangles):
        """positions (V, 3), triangles (K, 3) -> (3K, 3) float32 unit normals, one per corner."""
        if len(triangles) == 0:
            return np.zeros((0, 3), np.float32)
        if (self._pairs is None or len(positions) != self._vertex_count
                or not np.array_equal(triangles, self._triangles)):
            self._pairs = self._neighbour_pairs(positions, triangles)
            self._triangles, self._vertex_count = triangles.copy(), len(positions)
        corner_a, corner_b = self._pairs
        p = positions.astype(np.float64)[triangles]
        face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # length = 2 x area: area weighting
        face_unit = _unit_rows(face_normal)
        face_a, face_b = corner_a // 3, corner_b // 3
        smooth = np.einsum("ij,ij->i", face_unit[face_a], face_unit[face_b]) >= self.crease_cos
        corner_count = 3 * len(triangles)
        summed = np.stack([np.bincount(corner_a[smooth], weights=face_normal[face_b[smooth], axis],
                                       minlength=corner_count) for axis in range(3)], axis=-1)
        normals = _unit_rows(summed)
        degenerate = ~np.any(normals, axis=1)  # zero-area faces alone at a position: any direction
        normals[degenerate] = (0.0, 1.0, 0.0)
        return normals.astype(np.float32)


def body_corners(frame, smooth_normals):
    """The frame's triangles as corners, normals from ``smooth_normals`` (a SmoothNormals)."""
    triangles = frame.triangles
    return Corners(frame.positions[triangles].reshape(-1, 3), smooth_normals(frame.positions, triangles),
                   frame.colors[triangles].reshape(-1, 3))


EDGE_COLOR = (0.06, 0.06, 0.07)
EDGE_WIDTH_PX = 1.3
# Edges are drawn this fraction of their depth nearer the camera than the surface they lie on,
# enough to win every depth test against it (both renderers) and too little to show edges
# from behind a body that is more than a few millimetres thick at 1 m.
EDGE_LIFT = 0.002


def edge_ribbons(edges, camera, width_px=EDGE_WIDTH_PX):
    """Corners of thin dark quads, one per segment of ``edges`` (E, 2, 3), facing the camera and
    ``width_px`` pixels wide at their depth: lines that both renderers draw as triangles."""
    if edges is None or len(edges) == 0:
        return None
    a, b = edges[:, 0].astype(np.float64), edges[:, 1].astype(np.float64)
    eye = np.asarray(camera.position, dtype=np.float64)
    to_eye = eye - 0.5 * (a + b)
    depth = np.linalg.norm(to_eye, axis=1, keepdims=True)
    to_eye /= np.maximum(depth, 1e-12)
    metres_per_pixel = 2.0 * np.tan(np.radians(camera.fov) / 2) * depth / camera.resolution[1]
    side = _unit_rows(np.cross(b - a, to_eye)) * (0.5 * width_px * metres_per_pixel)
    lift = to_eye * (EDGE_LIFT * depth)
    quads = np.stack([a - side, b - side, b + side, a + side], axis=1) + lift[:, None, :]
    triangles = quads[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3)
    normals = np.repeat(to_eye, 6, axis=0)
    colors = np.broadcast_to(np.asarray(EDGE_COLOR), triangles.shape)
    return Corners(triangles.astype(np.float32), normals.astype(np.float32), colors.astype(np.float32))


def _quads(corners, normal, colors):
    """(Q, 4, 3) quad corners counter-clockwise about ``normal`` -> Corners of 2Q triangles."""
    corners = np.asarray(corners, dtype=np.float32)
    triangles = corners[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3)
    normals = np.broadcast_to(np.asarray(normal, np.float32), (len(triangles), 3))
    colors = np.repeat(np.asarray(colors, np.float32).reshape(-1, 3), 6, axis=0)
    return Corners(triangles, normals.copy(), colors)


def _nice_length(length):
    """The 1-2-5 x 10^k value closest below ``length``."""
    exponent = np.floor(np.log10(length))
    mantissa = length / 10 ** exponent
    step = 5.0 if mantissa >= 5 else 2.0 if mantissa >= 2 else 1.0
    return step * 10 ** exponent


def ground_corners(ground_height, center_xz, body_size):
    """A checkered square floor at y = ground_height, centred under the body, tiles ~ body size / 4."""
    tile = _nice_length(max(body_size, 0.05) / 4)
    tiles_per_side = 2 * int(np.ceil(max(6 * body_size, 3.0) / tile))
    # Snap the floor to the tile grid so the checker does not depend on the body's exact position.
    x0 = (np.floor(center_xz[0] / tile) - tiles_per_side // 2) * tile
    z0 = (np.floor(center_xz[1] / tile) - tiles_per_side // 2) * tile
    i, j = np.meshgrid(np.arange(tiles_per_side), np.arange(tiles_per_side), indexing="ij")
    i, j = i.ravel(), j.ravel()
    x, z = x0 + i * tile, z0 + j * tile
    y = np.full_like(x, ground_height)
    # Counter-clockwise seen from above (+y): (x, z) -> (x, z+1) -> (x+1, z+1) -> (x+1, z).
    corners = np.stack([np.stack([x, y, z], -1), np.stack([x, y, z + tile], -1),
                        np.stack([x + tile, y, z + tile], -1), np.stack([x + tile, y, z], -1)], axis=1)
    colors = np.asarray(GROUND_COLORS, np.float32)[(i + j) % 2]
    return _quads(corners, (0, 1, 0), colors)


def box_corners(low, high, color):
    """An axis-aligned box from ``low`` to ``high`` (m) with flat faces, normals outward."""
    (x0, y0, z0), (x1, y1, z1) = low, high
    faces = [  # (4 corners counter-clockwise seen from outside, outward normal)
        ([(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)], (1, 0, 0)),
        ([(x0, y0, z0), (x0, y0, z1), (x0, y1, z1), (x0, y1, z0)], (-1, 0, 0)),
        ([(x0, y1, z0), (x0, y1, z1), (x1, y1, z1), (x1, y1, z0)], (0, 1, 0)),
        ([(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)], (0, -1, 0)),
        ([(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], (0, 0, 1)),
        ([(x0, y0, z0), (x0, y1, z0), (x1, y1, z0), (x1, y0, z0)], (0, 0, -1)),
    ]
    return Corners.concatenate([_quads([corners], normal, [color]) for corners, normal in faces])


COLLIDER_COLOR = (0.62, 0.66, 0.72)   # brushed steel: rigid, and unlike every level colour
SPHERE_SUBDIVISIONS = 3                # 1280 triangles: round at any size on screen


def collider_surfaces(colliders, t):
    """(positions (V, 3), triangles (K, 3)) of the spheres and boxes among sim.colliders'
    ``colliders`` where they are at time t (s), counter-clockwise seen from outside. Planes are
    unbounded: the ground is drawn as scenery, other planes are not drawn."""
    import trimesh.creation

    from sim.colliders import BoxCollider, SphereCollider
    positions, triangles, offset = [], [], 0
    for collider in colliders:
        if isinstance(collider, SphereCollider):
            mesh = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=collider.radius)
        elif isinstance(collider, BoxCollider):
            mesh = trimesh.creation.box(extents=2.0 * np.asarray(collider.half_size, dtype=np.float64))
        else:
            continue
        positions.append(np.asarray(mesh.vertices) + collider.position(t))
        triangles.append(np.asarray(mesh.faces) + offset)
        offset += len(mesh.vertices)
    if not positions:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(positions), np.concatenate(triangles)


def wall_corners(wall_x, low, high, ground_height):
    """A dark slab whose face x = wall_x holds the body: it spans the body's y and z extent
    (low, high: the body's bounding box, m) with a margin, down to the ground when there is one."""
    size = np.subtract(high, low)
    margin = max(0.6 * max(size[1], size[2]), 0.25 * max(size))
    y_low = ground_height if ground_height is not None else low[1] - margin
    return box_corners((wall_x - WALL_THICKNESS, y_low, low[2] - margin),
                       (wall_x, high[1] + margin, high[2] + margin), WALL_COLOR)


def scenery_corners(frame, ground_height, wall_x):
    """Ground and wall for a scene, sized from the body in ``frame`` (its positions' bounding box)."""
    if len(frame.positions):
        low, high = frame.positions.min(axis=0), frame.positions.max(axis=0)
    else:
        low, high = np.zeros(3), np.ones(3)
    body_size = float(max(np.max(high - low), 0.05))
    center = 0.5 * (low + high)
    parts = []
    if ground_height is not None:
        parts.append(ground_corners(float(ground_height), (center[0], center[2]), body_size))
    if wall_x is not None:
        parts.append(wall_corners(float(wall_x), low, high, ground_height))
    return Corners.concatenate(parts)


def clip_near(view, attributes, near):
    """Clip triangles against the plane depth = near, before the perspective divide.

    view: (3K, 3) camera coordinates (column 2 = depth, m); attributes: (3K, A) per-corner values,
    interpolated linearly along clipped edges. Returns both for the clipped triangles, winding kept.
    """
    if len(view) == 0:
        return view, attributes
    view = view.reshape(-1, 3, 3)
    attributes = attributes.reshape(len(view), 3, -1)
    inside = view[:, :, 2] >= near
    inside_count = inside.sum(axis=1)
    parts_view, parts_attr = [view[inside_count == 3]], [attributes[inside_count == 3]]
    for count in (1, 2):
        chosen = np.flatnonzero(inside_count == count)
        if not len(chosen):
            continue
        # Rotate each triangle so its odd corner (the lone inside or the lone outside one) comes first.
        odd = inside[chosen] if count == 1 else ~inside[chosen]
        shift = np.argmax(odd, axis=1)
        order = (np.arange(3)[None, :] + shift[:, None]) % 3
        v = np.take_along_axis(view[chosen], order[:, :, None], axis=1)
        a = np.take_along_axis(attributes[chosen], order[:, :, None], axis=1)

        def cut(i, j):  # where edge i -> j crosses the near plane
            t = ((near - v[:, i, 2]) / (v[:, j, 2] - v[:, i, 2]))[:, None]
            return v[:, i] + t * (v[:, j] - v[:, i]), a[:, i] + t * (a[:, j] - a[:, i])

        (v01, a01), (v02, a02) = cut(0, 1), cut(0, 2)
        if count == 1:  # corner 0 inside: one smaller triangle
            parts_view.append(np.stack([v[:, 0], v01, v02], 1))
            parts_attr.append(np.stack([a[:, 0], a01, a02], 1))
        else:  # corner 0 outside: the quad v01, v1, v2, v02 as two triangles
            parts_view += [np.stack([v01, v[:, 1], v[:, 2]], 1), np.stack([v01, v[:, 2], v02], 1)]
            parts_attr += [np.stack([a01, a[:, 1], a[:, 2]], 1), np.stack([a01, a[:, 2], a02], 1)]
    return (np.concatenate(parts_view).reshape(-1, 3),
            np.concatenate(parts_attr).reshape(-1, attributes.shape[-1]))
