"""Plots of a fit, drawn with Pillow and written atomically as PNG.

``loss_curve`` draws the loss of every solver step on a log axis, one colour per
coarse-to-fine level, so a reader sees where each level started and whether it settled.
It draws with Pillow, not matplotlib: importing pyplot and laying out a figure cost a warm
``lookdev fit`` 1.2–2.9 s of its ~15–25 s (issue 14), for one small chart.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.atomic import atomic_path

# matplotlib's default cycle ("tab10"), so the chart reads like the gallery's plots
LEVEL_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
SIZE = (500, 320)                  # the PNG's width, height in pixels
_AA = 3                            # drawn at 3x and reduced: Pillow's lines have no antialiasing
_BOX = (66, 28, 488, 272)          # the axes' left, top, right, bottom at 1x


def _font(size):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)   # Pillow's bundled scalable font (FreeType)
    except (TypeError, ImportError, OSError):
        return ImageFont.load_default()


def _nice_step(span: float, target: int = 7) -> float:
    """A 1, 2 or 5 × 10^k step that cuts ``span`` into about ``target`` pieces."""
    raw = span / max(target, 1)
    k = math.floor(math.log10(raw)) if raw > 0 else 0
    for m in (1, 2, 5, 10):
        if m * 10.0 ** k >= raw:
            return m * 10.0 ** k
    return 10.0 ** (k + 1)


def axis_ranges(losses: Sequence[float]) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x range (steps) and the log10 y range ``loss_curve`` draws for ``losses``.

    x spans steps 1..N with 4 % padding; y spans the finite positive losses' log10 with 5 %
    padding (a flat curve gets ±0.1 decade). Returns ((x0, x1), (ly0, ly1))."""
    loss = np.asarray(losses, np.float64)
    n = max(len(loss), 1)
    pad = 0.04 * max(n - 1, 1)
    x = (1 - pad, n + pad)
    ok = np.isfinite(loss) & (loss > 0)
    if not ok.any():
        return x, (-1.0, 0.0)
    lo, hi = float(np.log10(loss[ok].min())), float(np.log10(loss[ok].max()))
    if hi - lo < 1e-9:
        return x, (lo - 0.1, hi + 0.1)
    return x, (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))


def loss_curve(losses: Sequence[float], levels: Sequence[int], path: str | Path, level_names: Sequence[str] = (),
               title: str = "", space: str = "sRGB") -> Path:
    """Write ``path`` (PNG, 500×320 RGB): loss per step (log scale), coloured by level.

    ``losses`` (N,) floats, one per solver step (the loss at the accepted point);
    ``levels`` (N,) ints, the coarse-to-fine level of each step (0 = coarsest; colour
    ``LEVEL_COLOURS[level]``); ``level_names`` optional labels per level (e.g. '0.5x');
    ``space`` the residual's colour space (the y label). Non-finite and non-positive losses
    are skipped. Step s sits at x = 1 + (s - x0) / (x1 - x0) of the axes, log10 of its loss
    likewise in y, with the ranges of :func:`axis_ranges`.
    """
    from PIL import Image, ImageDraw

    a = _AA
    loss = np.asarray(losses, np.float64)
    lev = np.asarray(levels, np.int64)
    (x0, x1), (y0, y1) = axis_ranges(loss)
    L, T, R, B = (v * a for v in _BOX)

    def px(s, v):   # step, log10(loss) -> canvas pixel
        return L + (s - x0) / (x1 - x0) * (R - L), B - (v - y0) / (y1 - y0) * (B - T)

    img = Image.new("RGB", (SIZE[0] * a, SIZE[1] * a), "white")
    d = ImageDraw.Draw(img)
    f, f_small, f_title = _font(11 * a), _font(8 * a), _font(10 * a)
    grid, minor, ink = (222, 222, 222), (238, 238, 238), (0, 0, 0)

    # y: with two or more decades in range, a labelled line per decade (10^k) and lighter lines
    # at 2..9 × 10^k, as matplotlib's log axes; a narrower range gets 1-2-5 steps of its values
    # instead, or the chart would show one number or none
    decades = [k for k in range(math.floor(y0), math.ceil(y1) + 1) if y0 <= k <= y1]
    majors = []
    if len(decades) >= 2:
        majors = [(float(k), None, k) for k in decades]
    else:
        v0, v1 = 10.0 ** y0, 10.0 ** y1
        st = _nice_step(v1 - v0, 5)
        for j in range(math.ceil(v0 / st), math.floor(v1 / st) + 1):
            v = j * st
            if v > 0:
                majors.append((math.log10(v), f"{float(f'{v:.6g}'):g}", None))
    for k in range(math.floor(y0), math.ceil(y1) + 1):
        for m in range(2, 10):
            v = k + math.log10(m)
            if y0 <= v <= y1:
                _, yy = px(x0, v)
                d.line([(L, yy), (R, yy)], fill=minor, width=a)
                d.line([(L - 2 * a, yy), (L, yy)], fill=ink, width=max(a // 2, 1))
    for v, text, k in majors:
        _, yy = px(x0, v)
        d.line([(L, yy), (R, yy)], fill=grid, width=a)
        d.line([(L - 4 * a, yy), (L, yy)], fill=ink, width=a)
        xr = L - 7 * a
        if text is None:   # 10 with a raised exponent
            exp = f"{k}"   # ASCII minus: Pillow's bundled font has no U+2212
            we = d.textlength(exp, font=f_small)
            d.text((xr - we, yy), "10", font=f, fill=ink, anchor="rm")
            d.text((xr - we, yy - 3 * a), exp, font=f_small, fill=ink, anchor="ls")
        else:
            d.text((xr, yy), text, font=f, fill=ink, anchor="rm")

    # x: steps at 1-2-5 spacing
    step = max(_nice_step(x1 - x0), 1.0)
    s = math.ceil(x0 / step) * step
    while s <= x1:
        xx, _ = px(s, y0)
        d.line([(xx, T), (xx, B)], fill=grid, width=a)
        d.line([(xx, B), (xx, B + 4 * a)], fill=ink, width=a)
        d.text((xx, B + 6 * a), f"{s:g}", font=f, fill=ink, anchor="mt")
        s += step
    d.rectangle([L, T, R, B], outline=ink, width=a)

    # the curve of each level: a polyline through its steps, a dot on each
    steps = np.arange(1, len(loss) + 1)
    shown = []
    for i in (np.unique(lev) if len(lev) else []):
        sel = (lev == i) & np.isfinite(loss) & (loss > 0)
        if not sel.any():
            continue
        colour = LEVEL_COLOURS[int(i) % len(LEVEL_COLOURS)]
        pts = [px(float(si), float(np.log10(v))) for si, v in zip(steps[sel], loss[sel])]
        if len(pts) > 1:
            d.line(pts, fill=colour, width=int(1.4 * a), joint="curve")
        r = 2.5 * a
        for x, y in pts:
            d.ellipse([x - r, y - r, x + r, y + r], fill=colour)
        shown.append((level_names[i] if i < len(level_names) else f"level {i}", colour))
    if not shown:
        d.text(((L + R) / 2, (T + B) / 2), "no finite loss", font=f, fill=(120, 120, 120), anchor="mm")

    # legend, upper right
    if shown:
        w = max(d.textlength(t, font=f_small) for t, _ in shown) + 34 * a
        h = (14 * len(shown) + 6) * a
        lx, ly = R - 8 * a - w, T + 8 * a
        d.rectangle([lx, ly, lx + w, ly + h], fill="white", outline=(204, 204, 204), width=a)
        for j, (t, colour) in enumerate(shown):
            yy = ly + (10 + 14 * j) * a
            d.line([(lx + 6 * a, yy), (lx + 24 * a, yy)], fill=colour, width=int(1.4 * a))
            d.ellipse([lx + 15 * a - 2.5 * a, yy - 2.5 * a, lx + 15 * a + 2.5 * a, yy + 2.5 * a], fill=colour)
            d.text((lx + 28 * a, yy), t, font=f_small, fill=ink, anchor="lm")

    # titles: x below, y rotated, the chart's above
    d.text(((L + R) / 2, SIZE[1] * a - 6 * a), "solver step", font=f, fill=ink, anchor="md")
    if title:
        d.text(((L + R) / 2, T - 8 * a), title, font=f_title, fill=ink, anchor="md")
    ylab = f"loss (robust, {space})"
    tw = int(d.textlength(ylab, font=f)) + 4 * a
    lab = Image.new("RGB", (tw, 16 * a), "white")
    ImageDraw.Draw(lab).text((tw / 2, 8 * a), ylab, font=f, fill=ink, anchor="mm")
    lab = lab.rotate(90, expand=True)
    img.paste(lab, (2 * a, int((T + B) / 2 - lab.height / 2)))

    img = img.resize(SIZE, Image.Resampling.BOX)
    path = Path(path)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
    return path
