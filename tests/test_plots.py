"""The fit's loss curve (tools.plots.loss_curve): every step's loss lands where a log axis puts
it, in its level's colour, without matplotlib."""
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from lookdev.tools import plots


def _rgb(hex_colour):
    return np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)], float)


def _at(img, x, y):
    """Mean colour of the 3×3 pixels around (x, y): a dot's centre, away from its antialiased rim."""
    xi, yi = int(round(x)), int(round(y))
    return img[yi - 1:yi + 2, xi - 1:xi + 2].reshape(-1, 3).mean(0)


def test_each_step_sits_on_a_log_axis_in_its_level_colour(tmp_path):
    losses = [1.0, 0.1, 0.01, float("nan"), 0.005, 0.001]
    levels = [0, 0, 0, 1, 1, 1]
    out = plots.loss_curve(losses, levels, tmp_path / "loss.png", ["0.5x", "1x"], title="t")
    assert [p.name for p in tmp_path.iterdir()] == ["loss.png"]   # nothing temporary left
    im = Image.open(out)
    assert im.size == plots.SIZE and im.mode == "RGB"
    img = np.asarray(im, float)
    # the ranges by hand: steps 1..6 padded 4 % of 5; log10 loss -3..0 padded 5 % of 3
    (x0, x1), (y0, y1) = plots.axis_ranges(losses)
    np.testing.assert_allclose([x0, x1, y0, y1], [0.8, 6.2, -3.15, 0.15])
    L, T, R, B = plots._BOX
    for step, (v, lev) in enumerate(zip(losses, levels), 1):
        x = L + (step - 0.8) / 5.4 * (R - L)
        if not np.isfinite(v):   # skipped: no dot there (the axes' white, or a light grid line)
            col = _at(img, x, (T + B) / 2)
            assert col.min() > 200, col
            continue
        y = B - (np.log10(v) + 3.15) / 3.3 * (B - T)
        np.testing.assert_allclose(_at(img, x, y), _rgb(plots.LEVEL_COLOURS[lev]), atol=12,
                                   err_msg=f"step {step}")
    # the two levels' colours are both drawn, and nothing of a third
    flat = img.reshape(-1, 3)
    for c, want in ((plots.LEVEL_COLOURS[0], True), (plots.LEVEL_COLOURS[1], True), (plots.LEVEL_COLOURS[2], False)):
        assert bool((np.abs(flat - _rgb(c)).max(1) < 8).any()) == want, c


@pytest.mark.parametrize("losses", [[0.31, 0.29, 0.27, 0.26], [0.2] * 4, [float("nan")] * 3, []])
def test_narrow_flat_and_empty_curves_still_draw(tmp_path, losses):
    (x0, x1), (y0, y1) = plots.axis_ranges(losses)
    assert np.isfinite([x0, x1, y0, y1]).all() and x1 > x0 and y1 > y0
    out = plots.loss_curve(losses, [0] * len(losses), tmp_path / "loss.png")
    img = np.asarray(Image.open(out), float)
    assert img.shape == (plots.SIZE[1], plots.SIZE[0], 3)
    dots = (np.abs(img.reshape(-1, 3) - _rgb(plots.LEVEL_COLOURS[0])).max(1) < 8).sum()
    finite = int(np.isfinite(losses).sum()) if losses else 0
    assert (dots > 10 * finite) if finite else dots == 0


def test_the_loss_curve_does_not_import_matplotlib(tmp_path):
    code = ("import sys; from lookdev.tools.plots import loss_curve; "
            f"loss_curve([1.0, 0.5], [0, 0], {str(tmp_path / 'l.png')!r}); "
            "print('matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "False"
