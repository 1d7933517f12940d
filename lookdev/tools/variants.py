"""Raw -> cooked and fresh -> rotten shader variants (``lookdev variants``; course notes chapter 2
section 4.3, lighting chapter section 6 "Good Food vs. Bad Food").

A variant is the parent preset moved by a continuous amount ``t`` in [0, 1] along one
direction. Every rule lives in :class:`CookedRules` / :class:`RottenRules` below, each field
citing the course-notes passage it comes from; their strengths are the documented defaults a
TD may override with ``--rules FILE`` (a TOML file with ``[cooked]`` and/or ``[rotten]``
tables using the same field names; see docs/variants.md).

Colour moves are computed in **Oklab** (Ottosson 2020; shading.textures.rgb_to_oklab, his
linear-sRGB matrices, float64 here): its hue is close to perceptually uniform and a straight
line in its a/b plane sweeps the hue angle monotonically, so "move toward a warm brown" is a
plain lerp of (L, a, b).

``t = 0`` returns the parent's values and sections unchanged (only the name and provenance
differ), so it renders identically to the parent.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.errors import LookdevError
from ..io.units import UNITS
from ..shading.textures import oklab_to_rgb, rgb_to_oklab
from ..io.preset import LOBE_SECTIONS, Preset, load_preset, save_preset, with_values

DIRECTIONS = ("cooked", "rotten")


# --------------------------------------------------------------------------- colour (Oklab)

def lin709_to_oklab(rgb) -> np.ndarray:
    """(..., 3) linear Rec.709 -> (..., 3) float64 Oklab: shading.textures.rgb_to_oklab in numpy."""
    return rgb_to_oklab(rgb, np)


def oklab_to_lin709(lab) -> np.ndarray:
    """(..., 3) Oklab -> (..., 3) float64 linear Rec.709 (not clipped)."""
    return oklab_to_rgb(lab, np)


def oklch_hue_deg(rgb) -> float:
    lab = lin709_to_oklab(rgb)
    return float(np.degrees(np.arctan2(lab[..., 2], lab[..., 1])) % 360.0)


def _hue_dist(h: float, centre: float) -> float:
    return abs((h - centre + 180.0) % 360.0 - 180.0)


def _move_colour(c, target_lab: np.ndarray, w_ab: float, w_l: float) -> tuple:
    """Albedo: lerp Oklab a/b by ``w_ab`` and L by ``w_l`` toward ``target_lab``; clip to [0, 1]."""
    lab = lin709_to_oklab(c)
    lab[1:] += w_ab * (target_lab[1:] - lab[1:])
    lab[0] += w_l * (target_lab[0] - lab[0])
    return tuple(float(x) for x in np.clip(oklab_to_lin709(lab), 0.0, 1.0))


def _move_tint(c, target_lab: np.ndarray, w: float) -> tuple:
    """Scatter tint: keep its level (max channel) and lightness, move its chromaticity toward the target's.

    Oklab a/b grow with lightness, so the target's a/b are scaled to the tint's own L first.
    """
    c = np.asarray(c, np.float64)
    s = float(c.max())
    if s <= 0.0:
        return tuple(float(x) for x in c)
    lab = lin709_to_oklab(c / s)
    want = target_lab[1:] * (lab[0] / max(target_lab[0], 1e-6))
    lab[1:] += w * (want - lab[1:])
    return tuple(float(x) for x in np.clip(oklab_to_lin709(lab) * s, 0.0, 16.0))


# --------------------------------------------------------------------------- the rules

@dataclass(frozen=True)
class CookedRules:
    """Raw -> cooked. Colours linear Rec.709; lengths in mm; weights are reached at t = 1."""

    # ch.2 §4.3: "having our cooked colors move closer together toward a warm brownish hue"
    palette_target: tuple = (0.42, 0.22, 0.08)   # warm golden brown the base colours move toward
    palette_pull: float = 0.55       # fraction of the Oklab a/b (hue+chroma) distance covered
    lightness_pull: float = 0.3      # fraction of the Oklab L distance (light foods stay lighter)
    tint_pull: float = 0.45          # scatter tints: fraction of chromaticity moved (scatter is part of the colour)
    # ch.2 §4.2: "If the objects were cooked together, they would have a consistent coating";
    # with --together the family converges on ONE palette: its Oklab mean pulled toward brown
    together_pull: float = 0.75      # replaces palette_pull for a family cooked together
    together_brown: float = 0.5      # family target = lerp(family mean, palette_target, together_brown)
    # ch.2 §4.3 "adding ... cooking browning"; §4 procedural (not painted) textures
    browning_amount: float = 0.55    # [browning] amount at t = 1 (texture-driven, not a flat tint)
    browning_color: tuple = (0.30, 0.13, 0.04)
    browning_scale: float = 6.0      # mm, size of the browning blotches
    # ch.2 §4.2: "An oily or buttery coating for all cooked foods ... a thin transparent layer"
    coat_strength: float = 0.8
    coat_softness: float = 0.2       # with --together every member gets exactly this one coat;
    coat_ior: float = 1.47           # alone, the coat softness is blended with the food's own reflection
    # ch.2 §4.3: "detail in the cooked versions were helped by modeling simulation softening"
    softening_target: float = 0.7    # diffuse.softening rises toward this (never lowered)
    softening_distance_scale: float = 1.5  # softening_distance multiplied by lerp(1, this, t)


@dataclass(frozen=True)
class RottenRules:
    """Fresh -> rotten (lighting chapter §6, "Rotting food vs. fresh food", figure 8a)."""

    # "drastically reducing the highlights and making them feel more waxy rather than wet"
    reflection_keep: float = 0.2     # reflection.strength multiplied by lerp(1, keep, t)
    specular_keep: float = 0.3
    coat_keep: float = 0.2
    waxy_softness: float = 0.85      # reflection/coat softness move toward this (lighting §4: soft = waxy)
    waxy_roughness: float = 0.45     # specular roughness moves toward this
    # "Reducing translucency ... less translucency also means that color does not extend into the dark areas"
    scatter_keep: float = 0.3        # scatter.amount multiplied by lerp(1, keep, t)
    scatter_distance_keep: float = 0.5
    gummi_keep: float = 0.4          # gummi.amount multiplied by lerp(1, keep, t)
    gummi_falloff_scale: float = 4.0  # gummi.falloff multiplied by lerp(1, scale, t): steeper falloff
    # "The lighting emphasizes the dimpled, pitted appearance that hints at a dry, rough texture"
    dimple: float = 0.25             # [surface] dimple at t = 1 (tilts normals by ~0.25 x the fBm slope)
    dimple_scale: float = 4.0        # mm, pit size
    softening_keep: float = 0.5      # less diffuse blur so the pits are not softened away
    # "the strawberries are a more brick red and the green vegetables look yellowish or pale"
    brick_red: tuple = (0.33, 0.09, 0.05)
    red_hue: float = 25.0            # Oklab hue (deg) of the reds this applies to, and the half-width of the band
    red_width: float = 45.0
    pale_green: tuple = (0.45, 0.42, 0.15)
    green_hue: float = 135.0
    green_width: float = 55.0
    # "in general the color palette is more uniform so that the various food types blend together"
    drab: tuple = (0.32, 0.24, 0.12)  # target of colours that are neither red nor green, and the common anchor
    uniform_pull: float = 0.35       # every target is pulled this far toward the anchor (family mean with --together)
    colour_pull: float = 0.6         # fraction of the Oklab a/b distance covered at t = 1
    lightness_pull: float = 0.25
    tint_pull: float = 0.5


@dataclass(frozen=True)
class Rules:
    cooked: CookedRules = field(default_factory=CookedRules)
    rotten: RottenRules = field(default_factory=RottenRules)
    source: str = "defaults"


RULES = Rules()


def load_rules(path: str | Path | None) -> Rules:
    """Rules from a TOML file with optional ``[cooked]`` / ``[rotten]`` tables (defaults for missing keys)."""
    if path is None:
        return RULES
    from ..io.validate import read_toml

    path = Path(path)
    data = read_toml(path, "rules")
    out = {}
    for sec, cls in (("cooked", CookedRules), ("rotten", RottenRules)):
        d = data.get(sec, {})
        if not isinstance(d, dict):
            raise LookdevError("must be a table", file=path, key=sec)
        kw = {}
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for k, v in d.items():
            if k not in fields:
                raise LookdevError(f"unknown rule; known: {', '.join(fields)}", file=path, key=f"{sec}.{k}")
            default = fields[k].default
            if isinstance(default, tuple):
                if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
                    raise LookdevError("must be a list of 3 numbers", file=path, key=f"{sec}.{k}")
                if not all(0.0 <= x <= 1.0 for x in v):
                    raise LookdevError("colour components must be in [0, 1]", file=path, key=f"{sec}.{k}")
                kw[k] = tuple(float(x) for x in v)
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    raise LookdevError("must be a finite number >= 0", file=path, key=f"{sec}.{k}")
                kw[k] = float(v)
        out[sec] = cls(**kw)
    unknown = set(data) - {"cooked", "rotten"}
    if unknown:
        raise LookdevError("unknown section (cooked | rotten)", file=path, key=sorted(unknown)[0])
    return Rules(source=str(path), **out)


def rules_toml(rules: Rules = RULES) -> str:
    """The rules as a TOML text a TD can copy and edit (what ``--rules`` reads)."""
    import tomli_w

    d = {sec: {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(getattr(rules, sec)).items()}
         for sec in ("cooked", "rotten")}
    return tomli_w.dumps(d)


# --------------------------------------------------------------------------- applying them

def _mm(preset: Preset, mm: float) -> float:
    return mm / UNITS[preset.units]


def _lerp(a, b, t):
    return a + (b - a) * t


def _has(p: Preset, section: str) -> bool:
    return section in p.sections


def _cooked_family_target(parents: Sequence[Preset], r: CookedRules, together: bool) -> np.ndarray:
    brown = lin709_to_oklab(r.palette_target)
    if not together:
        return brown
    mean = np.mean([lin709_to_oklab(p.values["diffuse.color"]) for p in parents], axis=0)
    return _lerp(mean, brown, r.together_brown)


def cooked_values(p: Preset, t: float, r: CookedRules, target_lab: np.ndarray, together: bool) -> dict:
    """Parameter changes (key -> value) of ``p`` cooked by ``t``."""
    v = p.values
    pull = r.together_pull if together else r.palette_pull
    out = {"diffuse.color": _move_colour(v["diffuse.color"], target_lab, t * pull, t * r.lightness_pull)}
    for sec in LOBE_SECTIONS:   # every scatter lobe the preset has cooks alike
        if _has(p, sec):
            for k in (f"{sec}.pre_tint", f"{sec}.post_tint"):
                out[k] = _move_tint(v[k], target_lab, t * r.tint_pull)
    out["diffuse.softening"] = v["diffuse.softening"] + t * max(0.0, r.softening_target - v["diffuse.softening"])
    out["diffuse.softening_distance"] = v["diffuse.softening_distance"] * _lerp(1.0, r.softening_distance_scale, t)
    out["browning.amount"] = _lerp(v["browning.amount"], max(v["browning.amount"], r.browning_amount), t)
    if not _has(p, "browning"):  # a parent that already browns keeps its own pattern
        out["browning.color"] = r.browning_color
        out["browning.scale"] = _mm(p, r.browning_scale)
    out["coat.strength"] = _lerp(v["coat.strength"], r.coat_strength, t)
    own = v["reflection.softness"] if _has(p, "reflection") else r.coat_softness
    soft = r.coat_softness if together else 0.5 * (r.coat_softness + own)
    out["coat.softness"] = _lerp(v["coat.softness"], soft, t) if _has(p, "coat") else soft
    out["coat.ior"] = r.coat_ior if not _has(p, "coat") else _lerp(v["coat.ior"], r.coat_ior, t)
    return out


def _rotten_target(c, r: RottenRules, anchor_lab: np.ndarray) -> np.ndarray:
    """Oklab target of one base colour: brick red for reds, pale yellowish for greens, drab otherwise,
    blended smoothly by hue and pulled toward the common anchor (a more uniform palette)."""
    h = oklch_hue_deg(c)
    w_red = max(0.0, 1.0 - _hue_dist(h, r.red_hue) / r.red_width) if r.red_width > 0 else 0.0
    w_green = max(0.0, 1.0 - _hue_dist(h, r.green_hue) / r.green_width) if r.green_width > 0 else 0.0
    s = w_red + w_green
    if s > 1.0:
        w_red, w_green = w_red / s, w_green / s
    tgt = (w_red * lin709_to_oklab(r.brick_red) + w_green * lin709_to_oklab(r.pale_green)
           + (1.0 - w_red - w_green) * lin709_to_oklab(r.drab))
    return _lerp(tgt, anchor_lab, r.uniform_pull)


def rotten_values(p: Preset, t: float, r: RottenRules, anchor_lab: np.ndarray) -> dict:
    """Parameter changes (key -> value) of ``p`` rotted by ``t``."""
    v = p.values
    tgt = _rotten_target(v["diffuse.color"], r, anchor_lab)
    out = {"diffuse.color": _move_colour(v["diffuse.color"], tgt, t * r.colour_pull, t * r.lightness_pull)}
    if _has(p, "reflection"):
        out["reflection.strength"] = v["reflection.strength"] * _lerp(1.0, r.reflection_keep, t)
        out["reflection.softness"] = _lerp(v["reflection.softness"], max(v["reflection.softness"], r.waxy_softness), t)
    if _has(p, "specular"):
        out["specular.strength"] = v["specular.strength"] * _lerp(1.0, r.specular_keep, t)
        out["specular.roughness"] = _lerp(v["specular.roughness"], max(v["specular.roughness"], r.waxy_roughness), t)
    if _has(p, "coat"):
        out["coat.strength"] = v["coat.strength"] * _lerp(1.0, r.coat_keep, t)
        out["coat.softness"] = _lerp(v["coat.softness"], max(v["coat.softness"], r.waxy_softness), t)
    for sec in LOBE_SECTIONS:   # every scatter lobe the preset has rots alike
        if _has(p, sec):
            out[f"{sec}.amount"] = v[f"{sec}.amount"] * _lerp(1.0, r.scatter_keep, t)
            out[f"{sec}.distance"] = v[f"{sec}.distance"] * _lerp(1.0, r.scatter_distance_keep, t)
            for k in (f"{sec}.pre_tint", f"{sec}.post_tint"):
                out[k] = _move_tint(v[k], tgt, t * r.tint_pull)
    if _has(p, "gummi"):
        out["gummi.amount"] = v["gummi.amount"] * _lerp(1.0, r.gummi_keep, t)
        out["gummi.falloff"] = tuple(x * _lerp(1.0, r.gummi_falloff_scale, t) for x in v["gummi.falloff"])
    out["diffuse.softening"] = v["diffuse.softening"] * _lerp(1.0, r.softening_keep, t)
    out["surface.dimple"] = _lerp(v["surface.dimple"], max(v["surface.dimple"], r.dimple), t)
    if not _has(p, "surface"):
        out["surface.dimple_scale"] = _mm(p, r.dimple_scale)
    return out


def variant_name(parent: str, to: str, t: float) -> str:
    return f"{parent}-{to}-{int(round(t * 100)):03d}"


def make_variant(parent: Preset, to: str, t: float, *, family: Sequence[Preset] | None = None, together: bool = False,
                 rules: Rules = RULES) -> Preset:
    """One variant of ``parent`` at amount ``t`` in [0, 1]. ``family``: the presets treated together."""
    if to not in DIRECTIONS:
        raise LookdevError(f"unknown direction {to!r} ({' | '.join(DIRECTIONS)})", key="--to")
    if not (0.0 <= t <= 1.0) or not math.isfinite(t):
        raise LookdevError(f"t must be in [0, 1], got {t!r}", key="t")
    family = list(family or [parent])
    prov = {"parent": parent.name, "direction": to, "t": float(t), "rules": rules.source,
            "source": ("course notes ch.2 §4.2-4.3 (raw to cooked)" if to == "cooked"
                       else "lighting chapter §6 (rotting food vs. fresh food)")}
    if parent.file is not None:
        prov["parent_file"] = str(parent.file)
    if together and len(family) > 1:
        prov["together"] = [p.name for p in family]
    if "source" in parent.provenance:
        prov["parent_source"] = parent.provenance["source"]
    for k in ("gallery_shape", "gallery_size"):
        if k in parent.provenance:
            prov[k] = parent.provenance[k]
    desc = f"{parent.description} ({to}, t={t:.2f})" if parent.description else f"{parent.name} {to}, t={t:.2f}"
    name = variant_name(parent.name, to, t)
    if t == 0.0:  # exactly the parent: same values, same sections
        return dataclasses.replace(parent, name=name, description=desc, provenance=prov, file=None)
    if to == "cooked":
        tgt = _cooked_family_target(family, rules.cooked, together)
        changes = cooked_values(parent, t, rules.cooked, tgt, together)
    else:
        r = rules.rotten
        if together and len(family) > 1:
            anchor = np.mean([_rotten_target(p.values["diffuse.color"], dataclasses.replace(r, uniform_pull=0.0),
                                             lin709_to_oklab(r.drab)) for p in family], axis=0)
        else:
            anchor = lin709_to_oklab(r.drab)
        changes = rotten_values(parent, t, r, anchor)
    return with_values(parent, changes, name=name, description=desc, provenance=prov, file=None)


def amounts(steps: int) -> list[float]:
    """t = 0, 1/(N-1), ..., 1 (N >= 2); N = 1 gives [1.0]."""
    if steps < 1:
        raise LookdevError("--steps must be >= 1", key="--steps")
    if steps == 1:
        return [1.0]
    return [i / (steps - 1) for i in range(steps)]


def make_variants(presets: Sequence[Preset | str | Path], to: str, steps: int = 3, together: bool = False,
                  rules: Rules | str | Path | None = None) -> list[tuple[Preset, float]]:
    """Variants of every preset at t = 0, 1/(steps-1), ..., 1 -> list of (Preset, t), preset-major order."""
    parents = [p if isinstance(p, Preset) else load_preset(p) for p in presets]
    if not parents:
        raise LookdevError("no presets given", key="presets")
    rl = rules if isinstance(rules, Rules) else load_rules(rules)
    out = []
    for p in parents:
        for t in amounts(steps):
            out.append((make_variant(p, to, t, family=parents, together=together, rules=rl), t))
    return out





def write_variants(presets: Sequence[Preset | str | Path], to: str, out_dir: str | Path, steps: int = 3,
                   together: bool = False, turntable: int = 0, rules: Rules | str | Path | None = None,
                   size: int = 128, strip: bool = True, quality="draft") -> dict:
    """``lookdev variants``: OUTDIR/NAME-TO-TTT.toml, OUTDIR/strip.png, OUTDIR/turntable/NAME-tTTT-fNN.png."""
    from .gallery import Rig, contact_sheet, display
    from ..io.images import write_png

    out_dir = Path(out_dir)
    parents = [p if isinstance(p, Preset) else load_preset(p) for p in presets]
    inputs = tuple(p.file for p in parents if p.file is not None)
    vs = make_variants(parents, to, steps, together, rules)
    files = []
    for v, _ in vs:
        files.append(save_preset(v, out_dir / f"{v.name}.toml", overwrite_inputs=inputs))
    res = {"presets": files}
    ts = amounts(steps)
    with Rig(quality) as rig:  # one rig: shadow maps and the shading compile are shared
        # with a turntable, its frame 0 (the gallery camera) is the strip tile: one packet, one set of maps
        n = max(1, int(turntable))
        frames = [rig.render(v, size, frames=n) for v, _ in vs]
        if strip:
            tiles = [[f[0] for f in frames[i * len(ts):(i + 1) * len(ts)]] for i in range(len(parents))]
            labels = [[f"{p.name} t={t:.2f}" for t in ts] for p in parents]
            res["strip"] = contact_sheet(tiles, labels, out_dir / "strip.png")
        if turntable:
            tt = []
            for (v, t), fr in zip(vs, frames):
                for i, im in enumerate(fr):
                    name = f"{v.provenance['parent']}-t{int(round(t * 100)):03d}-f{i:02d}.png"
                    tt.append(write_png(out_dir / "turntable" / name, display(im), encoded=True))
            res["turntable"] = tt
    return res
