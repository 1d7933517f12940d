"""What the camera sees where no geometry is, and the one compositing rule (numpy, no JAX).

lookdev shades covered supersamples only; ``shade`` box-filters them into a premultiplied
image (colour already times the covered fraction, 0 where nothing is). A photo shows the
environment behind the food, so a partly covered edge pixel mixes food with it:

    picture = image + (1 - coverage) * background            (premultiplied "over")

``background`` is the radiance a camera ray sees when it leaves the scene: the sum of the
photo's ``dome`` lights' ``color * intensity`` (photo-packet.md, "Lights": the dome is a
uniform sky, so it is the same in every direction), black without a dome. Rect and sphere
lights are not drawn (they are placed out of view in the packets; a light seen by the camera
would need its own coverage). Photo cards are reflections only and are not drawn either.
"""
from __future__ import annotations

import numpy as np

BACKGROUNDS = ("dome", "transparent")   # `lookdev render --background`; "dome" is the photo's environment


def dome_radiance(photo) -> np.ndarray:
    """(3,) float32 linear Rec.709 radiance of the photo's sky: sum of its dome lights' color*intensity."""
    out = np.zeros(3, np.float64)
    for light in getattr(photo, "lights", ()):
        if light.kind == "dome":
            out += np.asarray(light.color, np.float64) * float(light.intensity)
    return out.astype(np.float32)


def check_background(background: str) -> str:
    """``background`` if it is one of BACKGROUNDS, else LookdevError naming ``--background``."""
    if background not in BACKGROUNDS:
        from ..io.errors import LookdevError

        raise LookdevError(f"must be one of {', '.join(BACKGROUNDS)}, got {background!r}", key="--background")
    return background


def background_for(photo, background: str = "dome") -> np.ndarray:
    """(3,) float32 radiance behind the food for a ``--background`` choice ("dome" | "transparent" -> 0)."""
    check_background(background)
    return dome_radiance(photo) if background == "dome" else np.zeros(3, np.float32)


def behind(coverage: np.ndarray, radiance: np.ndarray) -> np.ndarray | None:
    """(H, W, 3) float32 ``(1 - coverage) * radiance``: the background's share of each pixel.

    coverage (H, W) in [0, 1] (shading.coverage); radiance (3,). None when the radiance is 0
    (no dome), so a photo without a sky composites to exactly the premultiplied render.
    """
    radiance = np.asarray(radiance, np.float32).reshape(3)
    if not np.any(radiance):
        return None
    cov = np.clip(np.asarray(coverage, np.float32), 0.0, 1.0)
    return ((1.0 - cov)[..., None] * radiance).astype(np.float32)


def composite(image, back):
    """``image + back`` (numpy or JAX): the premultiplied render over its background.

    image (H, W, 3) premultiplied render; back = :func:`behind` (H, W, 3) or None (no background).
    """
    return image if back is None else image + back
