"""``lookdev packet check`` and ``lookdev presets check``: validate and print what is there."""
from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table as RichTable

from ..io.errors import LookdevError


def _console(stderr: bool = False) -> Console:
    # markup off: names, descriptions and table cells are user text ("[/]" must not be rich markup)
    return Console(highlight=False, soft_wrap=True, stderr=stderr, markup=False)


def _fail(message: str) -> None:
    """One FAIL line on stderr; the message is escaped (keys like [[photos]] are not rich markup)."""
    _console(stderr=True).print(f"[red]FAIL[/red] {escape(message)}", markup=True)


def packet_check(path: Path) -> bool:
    """Validate a packet (TOML, paths, images, masks, meshes) and print its contents. False on error."""
    from ..io.packet import load_packet, load_photo_and_mask
    from ..geometry.scene import build_scene

    con = _console()
    try:
        pk = load_packet(path)
        scene = build_scene(pk)
        for ph in pk.photos:  # decode every image once: truncated files fail here, not in a fit
            load_photo_and_mask(pk, ph)
    except LookdevError as e:
        _fail(f"{path}: {e}")
        return False
    con.print(f"[bold]{escape(pk.name)}[/bold]  ({pk.units})  {escape(pk.description)}", markup=True)
    t = RichTable("object", "slot", "mesh", "triangles", "closed", title="objects")
    for o in scene.objects:
        t.add_row(o.name, o.slot, str(Path(o.mesh_file).relative_to(pk.root)) if o.mesh_file else "",
                  str(len(o.faces)), "yes" if o.closed else "no (visibility only)")
    con.print(t)
    t = RichTable("photo", "role", "size", "colorspace", "exposure", "mask", "lights", title="photos")
    for ph in pk.photos:
        lights = ", ".join(f"{L.kind} {L.intensity:g}" for L in ph.lights)
        if ph.projectors:
            lights = ", ".join(filter(None, [lights, f"{len(ph.projectors)} projector(s)"]))
        t.add_row(ph.name, ph.role, f"{ph.width}x{ph.height}", ph.colorspace, f"{ph.exposure:+g}",
                  "yes" if ph.mask else "no", lights)
    con.print(t)
    if any(ph.projectors for ph in pk.photos):   # [[photos.projectors]], one row each
        t = RichTable("photo", "image", "texels", "fov_y", "intensity", "scatter", "gummi", title="projectors")
        for ph in pk.photos:
            for P in ph.projectors:
                t.add_row(ph.name, str(Path(P.image).relative_to(pk.root)), f"{P.image_size[1]}x{P.image_size[0]}",
                          f"{P.fov_y_deg:g}", f"{P.intensity:g}", f"{P.scatter:g}", f"{P.gummi:g}")
        con.print(t)
    con.print(f"slots: {', '.join(pk.slots)}; fit photos: {len(pk.photos_with_role('fit'))}, "
              f"holdout photos: {len(pk.photos_with_role('holdout'))}")
    return True


def presets_check(files: list[Path]) -> bool:
    """Validate presets; print a table of them. False if any is invalid."""
    from ..io.preset import load_preset

    con = _console()
    t = RichTable("file", "name", "units", "colour", "scatter", "gummi", "reflection", "crumb", "description",
                  title="presets")
    ok = True
    if not files:
        con.print("no preset files given")
        return False
    for f in files:
        try:
            p = load_preset(f)
        except LookdevError as e:
            _fail(str(e))
            ok = False
            continue
        v = p.values
        c = ", ".join(f"{x:.2f}" for x in v["diffuse.color"])
        sc = f"d={v['scatter.distance']:g} a={v['scatter.amount']:g}" if "scatter" in p.sections else "off"
        gu = f"a={v['gummi.amount']:g}" if "gummi" in p.sections else "off"
        rf = f"s={v['reflection.strength']:g} soft={v['reflection.softness']:g}" if "reflection" in p.sections else "off"
        cr = "off" if "crumb" not in p.sections else (
            f"deform={p.texts['crumb.deform']} ({p.texts['crumb.deform_axes']}, a={v['crumb.deform_amount']:g})"
            if "crumb.deform" in p.texts else "on")
        t.add_row(str(f), p.name, p.units, c, sc, gu, rf, cr, (p.description[:48] + "…") if len(p.description) > 49 else p.description)
    con.print(t)
    return ok
