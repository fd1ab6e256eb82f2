"""Regenerates torus.obj, the mesh shipped for scenes/mesh_drop.py (nothing can be downloaded)."""
import os

import numpy as np
import trimesh

if __name__ == "__main__":
    torus = trimesh.creation.torus(major_radius=0.25, minor_radius=0.1, major_sections=48, minor_sections=24)
    torus.apply_transform(trimesh.transformations.rotation_matrix(np.radians(30), [1, 0, 0]))
    torus.export(os.path.join(os.path.dirname(os.path.abspath(__file__)), "torus.obj"))
