"""Per-vertex colour helpers: (V,) values in, (V, 3) float32 RGB in [0, 1] out."""
import numpy as np

# matplotlib's viridis sampled at 17 evenly spaced points (perceptually uniform, colour-blind safe).
_VIRIDIS = np.array([
    [0.267, 0.005, 0.329], [0.282, 0.095, 0.417], [0.279, 0.175, 0.483], [0.259, 0.252, 0.525],
    [0.230, 0.322, 0.546], [0.199, 0.388, 0.555], [0.173, 0.449, 0.558], [0.149, 0.508, 0.557],
    [0.128, 0.567, 0.551], [0.121, 0.626, 0.533], [0.158, 0.684, 0.502], [0.246, 0.739, 0.452],
    [0.369, 0.789, 0.383], [0.516, 0.831, 0.294], [0.678, 0.864, 0.190], [0.846, 0.887, 0.100],
    [0.993, 0.906, 0.144]], dtype=np.float32)

# Coarse -> fine: blue, cyan, green, yellow, orange, red at these ramp positions (yellow mid-way,
# so three levels read blue / yellow / red; up to 8 levels stay >= 0.2 apart in RGB).
_LEVEL_RAMP = np.array([
    [0.15, 0.30, 0.75], [0.30, 0.75, 0.92], [0.40, 0.76, 0.38],
    [0.98, 0.85, 0.25], [0.96, 0.50, 0.12], [0.78, 0.10, 0.12]], dtype=np.float32)
_LEVEL_RAMP_AT = np.array([0.0, 0.2, 0.36, 0.5, 0.72, 1.0])

# Material 0 dark, material 1 light (the paper's Fig. 4 look), then distinct extras.
_MATERIAL_PALETTE = np.array([
    [0.30, 0.32, 0.38], [0.86, 0.82, 0.72], [0.80, 0.36, 0.24], [0.30, 0.60, 0.46],
    [0.38, 0.50, 0.78], [0.85, 0.68, 0.25], [0.62, 0.40, 0.66], [0.55, 0.55, 0.55]], dtype=np.float32)


def _sample_ramp(ramp, t):
    """Piecewise-linear colour at t in [0, 1] (any shape) from (M, 3) anchors."""
    t = np.clip(np.asarray(t, dtype=np.float32), 0.0, 1.0)
    position = t * (len(ramp) - 1)
    low = np.minimum(position.astype(np.int64), len(ramp) - 2)
    frac = (position - low)[..., None]
    return ((1 - frac) * ramp[low] + frac * ramp[low + 1]).astype(np.float32)


def level_palette(level_count):
    """(level_count, 3) colours, level 0 (coarse) blue ... finest red, evenly spaced along the ramp."""
    if int(level_count) != level_count or level_count < 1:
        raise ValueError(f"level_count: a positive integer expected, got {level_count}")
    t = np.linspace(0.0, 1.0, int(level_count)) if level_count > 1 else np.zeros(1)
    return np.stack([np.interp(t, _LEVEL_RAMP_AT, _LEVEL_RAMP[:, k]) for k in range(3)], -1).astype(np.float32)


def color_by_level(level_per_vertex, level_count):
    """(V, 3) colours of hierarchy levels; level_per_vertex: (V,) ints in 0..level_count-1."""
    levels = np.asarray(level_per_vertex).reshape(-1)
    if len(levels) and (levels.min() < 0 or levels.max() >= level_count):
        raise ValueError(f"level_per_vertex: levels must lie in 0..{level_count - 1}, "
                         f"got {levels.min()}..{levels.max()}")
    return level_palette(level_count)[levels.astype(np.int64)]


def color_by_scalar(values, vmax=None, vmin=0.0):
    """(V, 3) viridis colours of a scalar (e.g. strain): vmin -> dark blue, vmax -> yellow.

    vmax None uses the largest value (1 when there is none above vmin); values outside are clipped.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if vmax is None:
        vmax = float(values.max()) if len(values) else 1.0
    span = vmax - vmin
    if not span > 0:
        span = 1.0
    return _sample_ramp(_VIRIDIS, (values - vmin) / span)


def color_by_material(material_index):
    """(V, 3) colours of material regions: 0 dark, 1 light, further indices distinct hues (cycling)."""
    index = np.asarray(material_index).reshape(-1).astype(np.int64)
    if len(index) and index.min() < 0:
        raise ValueError(f"material_index: non-negative indices expected, got {index.min()}")
    return _MATERIAL_PALETTE[index % len(_MATERIAL_PALETTE)]
