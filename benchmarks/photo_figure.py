"""Side by side: a reference photo, renders of presets bound to its slot, and their CIEDE2000 maps.

    python benchmarks/photo_figure.py PACKET SLOT PRESET [PRESET ...] -o FIGURE.png
                                      [--photos NAME,NAME] [--quality draft]

One row per photo (default: every photo of the packet): the photo, then per preset its render
(``lookdev render``'s picture, the dome behind) and its ΔE00 map (``metrics.heat_map_rgb``, 0 to
``metrics.HEAT_MAX``, grey outside the mask), each labelled with the mean ΔE00 inside the photo's mask. The figure in
README "Fit quality" (*See-through media*) is this script on references/chicken-slab.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packet")
    ap.add_argument("slot")
    ap.add_argument("presets", nargs="+")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--photos", default=None, help="comma list of photo names (default: all)")
    ap.add_argument("--quality", default="draft")
    a = ap.parse_args()

    import numpy as np

    from lookdev.io.images import srgb_decode
    from lookdev.io.packet import load_packet, load_photo_and_mask
    from lookdev.io.preset import load_preset
    from lookdev.tools.gallery import contact_sheet
    from lookdev.tools.metrics import HEAT_MAX, delta_e2000, heat_map_rgb
    from lookdev.tools.rendering import RenderCache, render

    pk = load_packet(a.packet)
    presets = [load_preset(p) for p in a.presets]
    names = a.photos.split(",") if a.photos else [p.name for p in pk.photos]
    cache = RenderCache()
    tiles, labels = [], []
    for i, name in enumerate(names):
        ph = pk.photo(name)
        photo, mask = load_photo_and_mask(pk, ph)
        row, lab = [photo], [f"{name} ({ph.role})"]
        for p in presets:
            pic = render(pk, name, {a.slot: p}, quality=a.quality, cache=cache).picture()
            de = np.asarray(delta_e2000(photo, pic))
            # heat maps are display-referred sRGB; the sheet encodes linear tiles, so decode them
            heat = srgb_decode(heat_map_rgb(np.where(mask, de, np.nan)))
            row += [pic, heat]
            lab += [p.name, f"dE {de[mask].mean():.2f} (0-{HEAT_MAX:g})"]
            print(f"{name} {p.name}: mean CIEDE2000 in the mask {de[mask].mean():.2f}", flush=True)
        tiles.append(row)
        labels.append(lab)
    print(f"wrote {contact_sheet(tiles, labels, a.output)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
