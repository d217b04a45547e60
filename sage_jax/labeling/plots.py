"""Line charts with PIL (no matplotlib): the labeling ablation's figure."""

from __future__ import annotations

from typing import Mapping, Sequence

from PIL import Image, ImageDraw

COLOURS = [(200, 40, 40), (230, 140, 140), (40, 80, 200), (140, 160, 230), (40, 150, 60), (120, 120, 120)]


def line_panel(title: str, x_labels: Sequence, series: Mapping[str, Sequence[float | None]], *, y_min: float,
               y_max: float, size=(420, 300), y_fmt="{:.0f}") -> Image.Image:
    w, h = size
    img = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(img)
    left, right, top, bottom = 56, 16, 24, 40 + 14 * ((len(series) + 1) // 2)
    pw, ph = w - left - right, h - top - bottom
    d.text((left, 4), title, fill=(0, 0, 0))
    d.rectangle([left, top, left + pw, top + ph], outline=(0, 0, 0))
    span = (y_max - y_min) or 1.0
    y_of = lambda v: top + ph - (v - y_min) / span * ph  # noqa: E731
    n = len(x_labels)
    x_of = lambda i: left + (i + 0.5) * pw / max(1, n)  # noqa: E731
    for k in range(5):
        v = y_min + span * k / 4
        y = y_of(v)
        d.line([(left, y), (left + pw, y)], fill=(225, 225, 225))
        d.text((4, y - 6), y_fmt.format(v), fill=(0, 0, 0))
    for i, x in enumerate(x_labels):
        d.text((x_of(i) - 6, top + ph + 4), str(x), fill=(0, 0, 0))
    for s, (name, ys) in enumerate(series.items()):
        col = COLOURS[s % len(COLOURS)]
        pts = [(x_of(i), y_of(v)) for i, v in enumerate(ys) if v is not None]
        if len(pts) > 1:
            d.line(pts, fill=col, width=2)
        for x, y in pts:
            d.ellipse([x - 3, y - 3, x + 3, y + 3], fill=col)
        lx, ly = left + (s % 2) * (pw // 2), top + ph + 20 + 14 * (s // 2)
        d.line([(lx, ly + 6), (lx + 16, ly + 6)], fill=col, width=2)
        d.text((lx + 20, ly), name, fill=(0, 0, 0))
    return img


def side_by_side(panels: Sequence[Image.Image]) -> Image.Image:
    w = sum(p.width for p in panels)
    h = max(p.height for p in panels)
    out = Image.new("RGB", (w, h), (255, 255, 255))
    x = 0
    for p in panels:
        out.paste(p, (x, 0))
        x += p.width
    return out
