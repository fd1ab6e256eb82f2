"""What the colours of a picture mean, drawn into the picture: level or material swatches, or
a colour bar with its values. Both renderers draw it with the same function, so their images
agree; the interactive window lists the same entries as coloured text (``text_lines``)."""
from dataclasses import dataclass

import numpy as np

from sim.render.colors import color_by_scalar, level_palette

PANEL_COLOR = (255, 255, 255)
PANEL_OPACITY = 0.82
TEXT_COLOR = (30, 30, 34)
MIN_FONT_PX = 7
MAX_PANEL_WIDTH = 0.4   # of the image width, shrinking the text down to MIN_FONT_PX


@dataclass(frozen=True)
class Legend:
    """title, then either swatches ((label, (r, g, b) in [0, 1]), ...) or a colour bar from
    colorbar_range[0] to colorbar_range[1] (the scalar colouring's, sim.render.colors.color_by_scalar)."""
    title: str
    swatches: tuple = ()
    colorbar_range: tuple = None


def level_legend(level_count):
    names = [f"level {level}" + (" (coarsest)" if level == 0 and level_count > 1 else
                                 " (finest)" if level == level_count - 1 and level_count > 1 else "")
             for level in range(level_count)]
    return Legend("element level", tuple(zip(names, map(tuple, level_palette(level_count).tolist()))))


def material_legend(names, colors):
    """names: one per material index; colors: their (M, 3) colours."""
    return Legend("material", tuple(zip(names, map(tuple, np.asarray(colors).tolist()))))


def strain_legend(vmax):
    return Legend("Green strain |E|", colorbar_range=(0.0, float(vmax)))


def _format(value):
    return "0" if value == 0 else f"{value:.2g}" if 1e-2 <= abs(value) < 1e3 else f"{value:.1e}"


def text_lines(legend):
    """[(text, (r, g, b))]: the legend as coloured lines of text (the window's ImGui panel)."""
    if legend.colorbar_range is not None:
        low, high = legend.colorbar_range
        ends = color_by_scalar(np.array([0.0, 1.0]), vmax=1.0)
        return [(legend.title, (0.1, 0.1, 0.1)), (f"{_format(low)}  (dark blue)", tuple(ends[0])),
                (f"{_format(high)}  (yellow)", tuple(ends[1]))]
    return [(legend.title, (0.1, 0.1, 0.1))] + [(label, tuple(color)) for label, color in legend.swatches]


def draw_legend(image, legend):
    """``image`` (H, W, 3) uint8 with ``legend`` drawn in a translucent panel at its top left."""
    if legend is None:
        return image
    from PIL import Image, ImageDraw, ImageFont

    height, width = image.shape[:2]
    rows = [legend.title] + [label for label, _ in legend.swatches]
    size = int(np.clip(height / 34, MIN_FONT_PX, 40))   # font px: 16 at 540 px high
    font = ImageFont.load_default(size=size)
    text_width = max(font.getlength(row) for row in rows)
    if text_width + 2 * size > MAX_PANEL_WIDTH * width and size > MIN_FONT_PX:   # small images: smaller text
        size = max(MIN_FONT_PX, int(size * MAX_PANEL_WIDTH * width / (text_width + 2 * size)))
        font = ImageFont.load_default(size=size)
        text_width = max(font.getlength(row) for row in rows)
    pad, gap, box = max(2, size // 2), max(1, size // 4), size
    if legend.colorbar_range is not None:
        bar_width = max(int(6 * size), int(text_width))
        panel_w = pad * 2 + bar_width
        panel_h = pad * 2 + (size + gap) * 3
    else:
        panel_w = int(pad * 3 + box + text_width) if legend.swatches else int(pad * 2 + text_width)
        panel_h = pad * 2 + (size + gap) * len(rows)
    panel_w, panel_h = min(panel_w, width - 2 * pad), min(panel_h, height - 2 * pad)
    x0, y0 = pad, pad
    out = image.astype(np.float32)
    region = out[y0:y0 + panel_h, x0:x0 + panel_w]
    region[:] = (1 - PANEL_OPACITY) * region + PANEL_OPACITY * np.array(PANEL_COLOR, np.float32)
    canvas = Image.fromarray(np.clip(out + 0.5, 0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(canvas)
    draw.text((x0 + pad, y0 + pad), legend.title, fill=TEXT_COLOR, font=font)
    y = y0 + pad + size + gap
    if legend.colorbar_range is not None:
        ramp = (color_by_scalar(np.linspace(0.0, 1.0, bar_width), vmax=1.0) * 255 + 0.5).astype(np.uint8)
        bar = np.broadcast_to(ramp[None], (size, bar_width, 3))
        canvas.paste(Image.fromarray(np.ascontiguousarray(bar)), (x0 + pad, y))
        low, high = (_format(v) for v in legend.colorbar_range)
        y += size + gap
        draw.text((x0 + pad, y), low, fill=TEXT_COLOR, font=font)
        draw.text((x0 + pad + bar_width - font.getlength(high), y), high, fill=TEXT_COLOR, font=font)
    else:
        for label, color in legend.swatches:
            rgb = tuple(int(255 * c + 0.5) for c in color)
            draw.rectangle((x0 + pad, y + 1, x0 + pad + box - 2, y + box - 1), fill=rgb, outline=TEXT_COLOR)
            draw.text((x0 + 2 * pad + box, y), label, fill=TEXT_COLOR, font=font)
            y += size + gap
    return np.asarray(canvas)
