"""The level-switching tolerances, declared once: the fields a scene sets in sim.scene.Levels
(which documents them) and a run's switching reads in sim.switching.SwitchingOptions. A leaf
module, so that the run time does not import the scene description for them."""
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class SwitchingTolerances:
    coarsen_tol: float = 0.25
    hysteresis: float = 0.7
    recovery_tol: float | None = 0.2
    recovery_floor: float = 1e-3
    recovery_every: int = 2

    def tolerances(self):
        """{field: value} of these fields alone (of a Levels, say)."""
        return {f.name: getattr(self, f.name) for f in fields(SwitchingTolerances)}
