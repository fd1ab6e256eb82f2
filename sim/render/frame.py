"""The one thing the simulator hands to a viewer: a frame's surface as numpy arrays."""
from dataclasses import dataclass

import numpy as np


@dataclass
class SurfaceFrame:
    """One picture's worth of geometry.

    positions: (V, 3) float32, m, world coordinates, y up;
    triangles: (K, 3) int32 indices into positions, counter-clockwise seen from outside;
    colors: (V, 3) float32 in [0, 1].
    Vertices may be duplicated (per-face colours give hard colour edges); the renderers
    average normals over vertices at identical positions, so shading stays smooth.
    A frame with positions but no triangles draws only the ground and wall.
    legend: a sim.render.legend.Legend drawn into the image, or None;
    edges: (E, 2, 3) float32 segment end points, m, drawn as dark lines (element edges), or None.
    """
    positions: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray
    legend: object = None
    edges: np.ndarray = None

    def __post_init__(self):
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float32).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int32).reshape(-1, 3)
        self.colors = np.ascontiguousarray(self.colors, dtype=np.float32).reshape(-1, 3)
        vertex_count = len(self.positions)
        if len(self.colors) != vertex_count:
            raise ValueError(f"SurfaceFrame.colors: one colour per vertex expected ({vertex_count}), "
                             f"got {len(self.colors)}")
        if len(self.triangles) and (self.triangles.min() < 0 or self.triangles.max() >= vertex_count):
            raise ValueError(f"SurfaceFrame.triangles: indices must lie in 0..{vertex_count - 1}, "
                             f"got {self.triangles.min()}..{self.triangles.max()}")
        if self.edges is not None:
            self.edges = np.ascontiguousarray(self.edges, dtype=np.float32).reshape(-1, 2, 3)
        if not np.all(np.isfinite(self.positions)):
            raise ValueError("SurfaceFrame.positions: non-finite coordinates (a diverged simulation?)")

    @property
    def vertex_count(self):
        return len(self.positions)

    @property
    def triangle_count(self):
        return len(self.triangles)
