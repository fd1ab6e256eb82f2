"""What leaves a run: per-frame stats rows, surface frames for viewers, exported meshes."""
import csv
import os

import numpy as np

from sim.render import SurfaceFrame, color_by_level, color_by_material, color_by_scalar


def surface_frame(run, color_by):
    """The run's visible surface as a SurfaceFrame coloured by level, strain or material."""
    positions, triangles, tet = run.surface()
    if color_by == "level":
        colors = color_by_level(run.tree.tet_level[tet], run.tree.level_count)
    elif color_by == "strain":
        colors = color_by_scalar(run.tet_strain_magnitude()[tet])
    else:
        colors = color_by_material(run.tet_material[tet])
    return SurfaceFrame(np.asarray(positions, np.float32), np.asarray(triangles, np.int32),
                        np.asarray(colors, np.float32))


class StatsWriter:
    """stats.csv, one complete row per frame, flushed so an interrupted run keeps every row."""

    def __init__(self, path):
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        self.handle = open(path, "w", newline="")
        self.writer = None

    def write(self, row):
        if self.writer is None:
            self.writer = csv.DictWriter(self.handle, fieldnames=list(row))
            self.writer.writeheader()
        self.writer.writerow(row)
        self.handle.flush()

    def close(self):
        self.handle.close()


def export_surface_ply(run, path):
    """Deformed surface as PLY (for Blender and similar), written atomically."""
    import trimesh

    positions, triangles, _ = run.surface()
    mesh = trimesh.Trimesh(positions, triangles, process=True)  # merge per-face duplicates
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "wb") as handle:
        handle.write(mesh.export(file_type="ply"))
    os.replace(tmp, path)
