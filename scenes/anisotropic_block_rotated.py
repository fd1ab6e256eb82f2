"""Anisotropic block, material frame rotated 90 degrees about z: fibres across the beam (paper Fig. 3b)."""

import dataclasses

from anisotropic_block import FIBRE, SCENE as ORIGINAL
from sim.materials import rotated

# The same block and material; only the material frame turns, so the beam bends against
# its soft direction and sags much further than the original.
SCENE = dataclasses.replace(
    ORIGINAL,
    name="anisotropic_block_rotated",
    description="the same block with its material frame rotated 90 degrees (paper Fig. 3b)",
    material=rotated(FIBRE, axis="z", angle_degrees=90.0),
)

if __name__ == "__main__":
    import sys

    from main import main
    sys.exit(main([__file__] + sys.argv[1:]))
