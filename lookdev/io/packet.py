"""Photo packets (``../shared/spec/photo-packet.md``, format ``lookdev-packet/1``).

``load_packet(folder)`` parses and validates ``packet.toml`` and returns an immutable
:class:`Packet`. Pixels are read on demand by :func:`load_photo` and :func:`load_mask`.

Optional keys this project adds (older tools ignore them, as the spec asks):

* ``[[photos]] exposure_uncertain = true`` — the fitter may fit this photo's exposure.
* ``[[photos]] width = 160``, ``height = 160`` — declared image size; checked against the file.
* ``[[photos.lights]] scatter = 1.0`` — weight of this light in the scatter pass (the
  lighting chapter turns scatter down in rims and fills), ``>= 0``.
* ``[[photos.lights]] gummi = 1.0`` — weight of this light's Gummi transmission, ``>= 0``.
* ``[[photos.lights]] card = true`` — whether a rect/sphere light implies a reflection card.
* ``[[photos.cards]]`` — extra reflection cards (see ``lookdev.cards``): ``shape`` rect | disk |
  dome, ``position``, ``look_at``, ``up``, ``size``, ``color``, ``intensity``, optional ``image``
  (a path inside the packet) or ``pattern = "broken"``.
* ``[[photos.projectors]]`` — slide-projector lights (lighting chapter section 3, the faked
  caustic): ``position``, ``look_at``, ``up``, ``fov_y_deg`` (vertical; the horizontal follows
  the image aspect), ``image`` (a path inside the packet), optional ``colorspace`` of the image
  (default ``lin_rec709``), ``color``, ``intensity``, ``scatter``, ``gummi``. A separate array,
  not a light ``kind``, so older tools warn and ignore it. Semantics: lookdev.geometry.lights.
* ``[[photos]] colorspace = "camera_raw"`` — a camera RAW file, developed by ``io.raw`` (rawpy);
  sensor-clipped pixels leave the photo's mask. ``raw_white_balance = [r, g, b]`` — multipliers
  instead of the camera's as-shot white balance.
* ``[[photos]] camera_model = "Make Model"`` — the camera body, when the file's metadata does not
  say (a calibration applies to the photos of one camera).
* ``[[photos.chart]]`` — a ColorChecker in this photo: ``position``, ``normal`` (world, packet
  units; the chart's irradiance sets the exposure), optional ``corners`` (4 [x, y] pixels).
* ``[calibration]`` — the colour calibration ``lookdev packet calibrate`` writes (``io.calibration``),
  applied on load to every photo of its camera.
* ``scatter_groups = [["steak", "potato"]]`` — slots listed together share one scatter grid
  (the seed's rotten pile, where irradiance bleeding between foods is wanted).
* ``bounce = false`` (top level) / ``[[photos]] bounce = false`` — no bounce light from the open
  meshes in this packet / photo (default true; the photo's key wins; ``lookdev.shading.bounce``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from .calibration import Calibration, apply_calibration, parse_calibration
from .errors import LookdevError, warn
from .images import COLORSPACES, image_size, read_image, to_lin_rec709, to_rgb
from .units import UNITS
from .validate import NAME_RE, Table, check_number, read_toml, safe_path

FORMAT = "lookdev-packet/1"
LIGHT_KINDS = ("rect", "sphere", "point", "distant", "dome")
CARD_SHAPES = ("rect", "disk", "dome")


@dataclass(frozen=True)
class Camera:
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_y_deg: float


@dataclass(frozen=True)
class Light:
    """One light. Unused placement keys are None. ``radiance`` etc. are ``color * intensity``."""

    kind: str
    color: tuple[float, float, float]
    intensity: float
    position: tuple[float, float, float] | None = None
    look_at: tuple[float, float, float] | None = None
    up: tuple[float, float, float] | None = None
    size: tuple[float, ...] | None = None
    direction: tuple[float, float, float] | None = None
    scatter: float = 1.0
    gummi: float = 1.0
    card: bool = True
    extras: dict = field(default_factory=dict, compare=False)

    @property
    def emitted(self) -> np.ndarray:
        return np.asarray(self.color, np.float32) * np.float32(self.intensity)


@dataclass(frozen=True)
class Card:
    """An extra reflection card declared by the packet (``[[photos.cards]]``)."""

    shape: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    size: tuple[float, ...]
    color: tuple[float, float, float]
    intensity: float
    image: Path | None = None
    pattern: str | None = None


@dataclass(frozen=True)
class Projector:
    """A slide projector (``[[photos.projectors]]``): a pinhole light at ``position`` aimed at
    ``look_at`` that throws ``image`` (a path inside the packet, read in ``colorspace``) with
    vertical field of view ``fov_y_deg``; the horizontal one follows the image's aspect.
    ``color * intensity * texel`` is what a white Lambertian card one packet unit in front of
    the pinhole, facing it, reads (lookdev.geometry.lights.projector_irradiance). ``scatter``,
    ``gummi``: the per-light weights of ``Light``. It takes the Light slots the lights code
    reads (``kind`` = "projector", ``size`` / ``direction`` None) and implies no card."""

    kind: ClassVar[str] = "projector"
    size: ClassVar[None] = None
    direction: ClassVar[None] = None
    card: ClassVar[bool] = False

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_y_deg: float
    image: Path
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    colorspace: str = "lin_rec709"
    image_size: tuple[int, int] = (1, 1)   # (height, width) of ``image``
    scatter: float = 1.0
    gummi: float = 1.0
    extras: dict = field(default_factory=dict, compare=False)

    @property
    def emitted(self) -> np.ndarray:
        return np.asarray(self.color, np.float32) * np.float32(self.intensity)


@dataclass(frozen=True)
class Chart:
    """A ColorChecker in a photo (``[[photos.chart]]``): world position and normal (packet
    units), optional (4, 2) corner pixels [x, y] (any order round the chart)."""

    position: tuple[float, float, float]
    normal: tuple[float, float, float]
    corners: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class Photo:
    name: str
    file: Path
    colorspace: str
    role: str
    camera: Camera
    lights: tuple[Light, ...]
    height: int
    width: int
    mask: Path | None = None
    exposure: float = 0.0
    exposure_uncertain: bool = False
    cards: tuple[Card, ...] = ()
    key: str = ""  # 'photos[i]', for messages
    bounce: bool | None = None   # bounce light from open meshes; None: the packet's ``bounce``
    extras: dict = field(default_factory=dict, compare=False)
    projectors: tuple[Projector, ...] = ()   # [[photos.projectors]], lit like extra lights
    camera_model: str | None = None                        # issue #17: optional keys
    raw_white_balance: tuple[float, float, float] | None = None
    charts: tuple[Chart, ...] = ()
    calibrated: bool = False                               # the packet's [calibration] applies


@dataclass(frozen=True)
class PacketObject:
    name: str
    mesh: Path
    slot: str          # the format's ``material`` key: the material slot a preset binds to
    transform: np.ndarray = field(compare=False)
    key: str = ""


@dataclass(frozen=True)
class Packet:
    root: Path
    file: Path
    name: str
    description: str
    units: str
    objects: tuple[PacketObject, ...]
    photos: tuple[Photo, ...]
    scatter_groups: tuple[tuple[str, ...], ...] = ()
    extras: dict = field(default_factory=dict, compare=False)
    calibration: Calibration | None = field(default=None, compare=False)
    bounce: bool = True          # bounce light from open meshes (photos may override)

    @property
    def slots(self) -> tuple[str, ...]:
        seen: list[str] = []
        for o in self.objects:
            if o.slot not in seen:
                seen.append(o.slot)
        return tuple(seen)

    def photo(self, name: str) -> Photo:
        for p in self.photos:
            if p.name == name:
                return p
        raise LookdevError(f"no photo named {name!r}; photos are: {', '.join(p.name for p in self.photos)}",
                           file=self.file, key="photos")

    def photos_with_role(self, role: str) -> tuple[Photo, ...]:
        return tuple(p for p in self.photos if p.role == role)


def _vec3(t: Table, name: str, default=None, **kw):
    return t.vec(name, 3, default, **kw) if default is not None else t.vec(name, 3, **kw)


def _parse_light(t: Table) -> Light:
    kind = t.str("kind", choices=LIGHT_KINDS)
    color = t.vec("color", 3, (1.0, 1.0, 1.0), lo=0.0)
    intensity = t.float("intensity", lo=0.0)
    kw: dict = {}
    known = {"kind", "color", "intensity", "scatter", "gummi", "card"}
    if kind in ("rect", "sphere", "point"):
        kw["position"] = _vec3(t, "position")
        known.add("position")
    if kind == "rect":
        kw["look_at"] = _vec3(t, "look_at")
        kw["up"] = _vec3(t, "up", (0.0, 1.0, 0.0))
        kw["size"] = t.vec("size", 2, lo=0.0, lo_open=True)
        known |= {"look_at", "up", "size"}
        d = np.subtract(kw["look_at"], kw["position"])
        if np.linalg.norm(d) < 1e-9:
            raise t.err("look_at", "rect light look_at equals its position; it has no facing direction")
        if np.linalg.norm(np.cross(d, kw["up"])) < 1e-6 * np.linalg.norm(d) * max(np.linalg.norm(kw["up"]), 1e-30):
            # e.g. a softbox straight overhead with the default up: only its in-plane rotation
            # is undefined, so pick one deterministically instead of refusing the packet
            dn = d / np.linalg.norm(d)
            kw["up"] = (0.0, 0.0, -1.0) if abs(dn[1]) > 0.9 else (0.0, 1.0, 0.0)
            warn(f"rect light up is parallel to its facing direction; using up = {list(kw['up'])}",
                 file=t.file, key=t.k("up"))
    if kind == "sphere":
        kw["size"] = t.vec("size", 1, lo=0.0, lo_open=True)
        known.add("size")
    if kind == "distant":
        d = _vec3(t, "direction")
        if np.linalg.norm(d) < 1e-12:
            raise t.err("direction", "direction must not be the zero vector")
        kw["direction"] = tuple(float(x) for x in np.asarray(d) / np.linalg.norm(d))
        known.add("direction")
    kw["scatter"] = t.float("scatter", 1.0, lo=0.0)
    kw["gummi"] = t.float("gummi", 1.0, lo=0.0)
    kw["card"] = t.bool("card", True)
    extras = t.extras(known)
    return Light(kind=kind, color=color, intensity=intensity, extras=extras, **kw)


def _parse_camera(t: Table) -> Camera:
    pos = _vec3(t, "position")
    look = _vec3(t, "look_at")
    up = _vec3(t, "up", (0.0, 1.0, 0.0))
    fov = t.float("fov_y_deg", lo=0.0, lo_open=True, hi=179.0)
    d = np.subtract(look, pos)
    if np.linalg.norm(d) < 1e-9:
        raise t.err("look_at", "camera look_at equals its position")
    if np.linalg.norm(np.cross(d / np.linalg.norm(d), up)) < 1e-6:
        raise t.err("up", "camera up is parallel to the viewing direction")
    t.extras({"position", "look_at", "up", "fov_y_deg"})
    return Camera(pos, look, up, fov)


def _parse_card(t: Table, root: Path) -> Card:
    shape = t.str("shape", choices=CARD_SHAPES)
    img = t.raw("image", None)
    known = {"shape", "position", "look_at", "up", "size", "color", "intensity", "image", "pattern"}
    card = Card(
        shape=shape,
        position=_vec3(t, "position", (0.0, 0.0, 0.0)) if shape == "dome" else _vec3(t, "position"),
        look_at=_vec3(t, "look_at", (0.0, 0.0, 0.0)),
        up=_vec3(t, "up", (0.0, 1.0, 0.0)),
        size=t.vec("size", (1, 2), lo=0.0, lo_open=True),
        color=t.vec("color", 3, (1.0, 1.0, 1.0), lo=0.0),
        intensity=t.float("intensity", lo=0.0),
        image=safe_path(root, img, t.file, t.k("image")) if img is not None else None,
        pattern=t.str("pattern", None, choices=("broken",)),
    )
    t.extras(known)
    return card


def _parse_projector(t: Table, root: Path) -> Projector:
    """One ``[[photos.projectors]]`` table; errors name the file and the key."""
    pos = _vec3(t, "position")
    look = _vec3(t, "look_at")
    up = _vec3(t, "up", (0.0, 1.0, 0.0))
    d = np.subtract(look, pos)
    if np.linalg.norm(d) < 1e-9:
        raise t.err("look_at", "projector look_at equals its position; it has no direction")
    if np.linalg.norm(np.cross(d / np.linalg.norm(d), up)) < 1e-6 * max(np.linalg.norm(up), 1e-30):
        raise t.err("up", "projector up is parallel to its direction (or zero); the image orientation is undefined")
    # open interval: 0 throws nothing, 180 is a half-space a pinhole image plane cannot span
    fov = t.float("fov_y_deg")
    if not 0.0 < fov < 180.0:
        raise t.err("fov_y_deg", f"must be in (0, 180) degrees, got {fov}")
    image = safe_path(root, t.raw("image"), t.file, t.k("image"))
    h, w, _ = image_size(image, key=t.k("image"))
    proj = Projector(
        position=pos, look_at=look, up=up, fov_y_deg=fov, image=image,
        color=t.vec("color", 3, (1.0, 1.0, 1.0), lo=0.0), intensity=t.float("intensity", lo=0.0),
        colorspace=t.str("colorspace", "lin_rec709", choices=COLORSPACES), image_size=(h, w),
        scatter=t.float("scatter", 1.0, lo=0.0), gummi=t.float("gummi", 1.0, lo=0.0),
        extras=t.extras({"position", "look_at", "up", "fov_y_deg", "image", "colorspace", "color", "intensity",
                         "scatter", "gummi"}))
    return proj


def _parse_chart(t: Table) -> Chart:
    n = _vec3(t, "normal")
    if np.linalg.norm(n) < 1e-12:
        raise t.err("normal", "normal must not be the zero vector")
    corners = t.raw("corners", None)
    if corners is not None:
        if not (isinstance(corners, list) and len(corners) == 4 and all(isinstance(c, list) and len(c) == 2 for c in corners)):
            raise t.err("corners", "must be 4 [x, y] pixel positions")
        corners = tuple(tuple(check_number(x, t.file, f"{t.k('corners')}[{i}]") for x in c) for i, c in enumerate(corners))
    t.extras({"position", "normal", "corners"})
    return Chart(position=_vec3(t, "position"), normal=tuple(float(x) for x in np.asarray(n) / np.linalg.norm(n)),
                 corners=corners)


def _parse_photo(t: Table, root: Path) -> Photo:
    name = t.str("name", pattern=NAME_RE)
    file = safe_path(root, t.raw("file"), t.file, t.k("file"))
    if t.raw("colorspace", None) == "camera_raw":
        from .raw import raw_size

        h, w = raw_size(file, key=t.k("file"))
    else:
        h, w, _ = image_size(file, key=t.k("file"))
    mask_rel = t.raw("mask", None)
    mask = None
    if mask_rel is not None:
        mask = safe_path(root, mask_rel, t.file, t.k("mask"))
        mh, mw, _ = image_size(mask, key=t.k("mask"))
        if (mh, mw) != (h, w):
            raise t.err("mask", f"mask is {mw}x{mh} but the photo is {w}x{h}")
    # a photo lit only by projectors may leave out [[photos.lights]]
    lights = tuple(_parse_light(lt) for lt in (t.tables("lights", []) if t.has("projectors") else t.tables("lights")))
    projectors = tuple(_parse_projector(pt, root) for pt in t.tables("projectors", []))
    if not lights and not projectors:
        raise t.err("lights", "a photo needs at least one light")
    cards = tuple(_parse_card(ct, root) for ct in t.tables("cards", []))
    cam = _parse_camera(t.table("camera"))
    for i, L in enumerate(lights):
        if L.position is not None and np.linalg.norm(np.subtract(L.position, cam.position)) < 1e-6:
            warn("light is at the camera position (its reflection card, if any, is skipped)",
                 file=t.file, key=f"{t.k('lights')}[{i}].position")
    for dim, have in (("width", w), ("height", h)):
        if t.has(dim):
            want = t.float(dim, lo=1.0)
            if int(want) != have:
                raise t.err(dim, f"declares {dim} {int(want)} but the image {t.data.get('file')!r} has {have}")
    known = {"name", "file", "colorspace", "mask", "role", "exposure", "exposure_uncertain", "camera", "lights", "cards",
             "width", "height", "projectors", "camera_model", "raw_white_balance", "chart", "bounce"}
    wb = t.vec("raw_white_balance", 3, None, lo=0.0, lo_open=True) if t.has("raw_white_balance") else None
    photo = Photo(
        name=name, file=file, colorspace=t.str("colorspace", choices=COLORSPACES), role=t.str("role", choices=("fit", "holdout")),
        camera=cam, lights=lights, height=h, width=w, mask=mask, exposure=t.float("exposure", 0.0, lo=-30.0, hi=30.0),
        exposure_uncertain=t.bool("exposure_uncertain", False), cards=cards, key=t.key, extras=t.extras(known),
        projectors=projectors,
        camera_model=t.str("camera_model", None), raw_white_balance=wb,
        charts=tuple(_parse_chart(c) for c in t.tables("chart", [])),
        bounce=t.bool("bounce") if t.has("bounce") else None,
    )
    return photo


def _non_empty_unique(t: Table, key: str, what: str, items) -> None:
    if not items:
        raise t.err(key, f"a packet needs at least one {what}")
    names = [x.name for x in items]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise t.err(f"{key}[{i}].name", f"duplicate {what} name {n!r}")


def load_packet(folder: str | Path) -> Packet:
    """Load and validate a packet folder (or its ``packet.toml``). Raises LookdevError naming file and key."""
    folder = Path(folder)
    if folder.is_file() and folder.name == "packet.toml":
        folder = folder.parent
    if not folder.is_dir():
        raise LookdevError("packet folder does not exist", file=folder)
    file = folder / "packet.toml"
    t = Table(read_toml(file, "packet.toml"), file)
    fmt = t.str("format")
    if fmt != FORMAT:
        raise t.err("format", f"unsupported packet format {fmt!r}; this lookdev reads {FORMAT!r}")
    name = t.str("name", pattern=NAME_RE)
    if not t.has("units"):
        warn("no units given; assuming mm", file=file, key="units")
    units = t.str("units", "mm", choices=tuple(UNITS))
    objects = []
    for ot in t.tables("objects"):
        tr = ot.raw("transform", None)
        if tr is None:
            m = np.eye(4, dtype=np.float64)
        else:
            if not (isinstance(tr, list) and len(tr) == 4 and all(isinstance(r, list) and len(r) == 4 for r in tr)):
                raise ot.err("transform", "must be a 4x4 row-major matrix (list of 4 lists of 4 numbers)")
            m = np.asarray([[check_number(x, file, f"{ot.k('transform')}[{i}][{j}]") for j, x in enumerate(r)]
                            for i, r in enumerate(tr)], dtype=np.float64)
            if abs(np.linalg.det(m[:3, :3])) < 1e-12:
                raise ot.err("transform", "transform is singular (zero scale)")
        objects.append(PacketObject(
            name=ot.str("name"),
            mesh=safe_path(folder, ot.raw("mesh"), file, ot.k("mesh")),
            slot=ot.str("material", pattern=NAME_RE), transform=m, key=ot.key))
        ot.extras({"name", "mesh", "material", "transform"})
    _non_empty_unique(t, "objects", "object", objects)
    photos = tuple(_parse_photo(pt, folder) for pt in t.tables("photos"))
    _non_empty_unique(t, "photos", "photo", photos)
    slots = {o.slot for o in objects}
    groups = []
    for gi, g in enumerate(t.raw("scatter_groups", [])):
        if not isinstance(g, list) or not all(isinstance(s, str) for s in g):
            raise t.err(f"scatter_groups[{gi}]", "must be a list of slot names")
        for s in g:
            if s not in slots:
                raise t.err(f"scatter_groups[{gi}]", f"unknown slot {s!r}")
        groups.append(tuple(g))
    known = {"format", "name", "description", "units", "objects", "photos", "scatter_groups", "calibration", "bounce"}
    cal = parse_calibration(t.table("calibration")) if t.has("calibration") else None
    if cal is not None:
        photos = _calibrated(photos, cal, file)
    return Packet(root=folder.resolve(), file=file, name=name, description=t.str("description", ""), units=units,
                  objects=tuple(objects), photos=photos, scatter_groups=tuple(groups), extras=t.extras(known),
                  calibration=cal, bounce=t.bool("bounce", True))


def photo_camera(photo: Photo) -> str | None:
    """The camera body of a photo: its ``camera_model`` key, else the file's metadata, else None."""
    from .raw import file_camera

    return photo.camera_model or file_camera(photo.file)


def one_camera(photos, file: Path, want: str | None = None) -> str | None:
    """The one camera of ``photos`` (None if no photo says). Two known, different cameras are an
    error naming the odd photo's file: one colour calibration cannot serve two cameras."""
    for ph in photos:
        c = photo_camera(ph)
        if c is None:
            continue
        if want is None:
            want = c
        elif c != want:
            raise LookdevError(f"photo {ph.name!r} was taken with {c!r} but the packet's other photos (or its "
                               f"calibration) with {want!r}; a packet's photos must come from one camera",
                               file=ph.file, key=f"{ph.key}.file")
    return want


def _calibrated(photos, cal: Calibration, file: Path):
    """Photos marked for the calibration (all of them: one camera per packet)."""
    from dataclasses import replace

    one_camera(photos, file, cal.camera or None)
    return tuple(replace(ph, calibrated=True, exposure_uncertain=ph.exposure_uncertain or cal.exposure_uncertain)
                 for ph in photos)


def decode_photo(photo: Photo) -> tuple[np.ndarray, np.ndarray]:
    """A photo's pixels decoded by its colorspace, before any calibration and exposure.
    Returns (rgb, clipped): (H, W, 3) float32 linear, (H, W) bool where the sensor clipped
    (RAW: the white level; 8/16-bit files: a channel at full scale; float files: none)."""
    if photo.colorspace == "camera_raw":
        from .raw import read_raw

        rgb, clipped = read_raw(photo.file, key=f"{photo.key}.file", white_balance=photo.raw_white_balance)
    else:
        raw = to_rgb(read_image(photo.file, key=f"{photo.key}.file"))
        rgb = to_lin_rec709(raw, photo.colorspace)
        integer = photo.file.suffix.lower() not in (".exr", ".hdr", ".pfm", ".fits")
        clipped = (raw >= 1.0).any(-1) if integer else np.zeros(raw.shape[:2], bool)
    if not np.all(np.isfinite(rgb)):
        bad = int((~np.isfinite(rgb)).any(-1).sum())
        raise LookdevError(f"photo has {bad} NaN or infinite pixels", file=photo.file, key=f"{photo.key}.file")
    return rgb, clipped


def load_photo(packet: Packet, photo: Photo) -> np.ndarray:
    """Photo pixels as (H, W, 3) float32 lin_rec709 with the packet's calibration (photos of its
    camera) and the photo's ``exposure`` (stops) applied."""
    return _developed(packet, photo, decode_photo(photo)[0])


def load_mask(packet: Packet, photo: Photo) -> np.ndarray:
    """(H, W) bool, True where a pixel shows food to fit. No mask -> all True. RAW and calibrated
    photos: clipped pixels are never fitted (False)."""
    clipped = decode_photo(photo)[1] if photo.colorspace == "camera_raw" or photo.calibrated else None
    return _mask(packet, photo, clipped)


def load_photo_and_mask(packet: Packet, photo: Photo) -> tuple[np.ndarray, np.ndarray]:
    """``(load_photo, load_mask)`` with the photo decoded once (a RAW file is developed once)."""
    rgb, clipped = decode_photo(photo)
    return _developed(packet, photo, rgb), _mask(packet, photo, clipped)


def _developed(packet: Packet, photo: Photo, rgb: np.ndarray) -> np.ndarray:
    if photo.calibrated and packet.calibration is not None:
        rgb = apply_calibration(rgb, packet.calibration)
    return (rgb * np.float32(2.0 ** photo.exposure)).astype(np.float32)


def _mask(packet: Packet, photo: Photo, clipped: np.ndarray | None) -> np.ndarray:
    """The mask file (or all True) and, for RAW and calibrated photos, not ``clipped``."""
    if photo.mask is None:
        m = np.ones((photo.height, photo.width) if clipped is None else clipped.shape, bool)
    else:
        img = read_image(photo.mask, key=f"{photo.key}.mask")
        if img.shape[:2] != (photo.height, photo.width):
            raise LookdevError(f"mask is {img.shape[1]}x{img.shape[0]} but the photo is {photo.width}x{photo.height}",
                               file=packet.file, key=f"{photo.key}.mask")
        # alpha-only or RGB masks: any non-zero channel marks food
        m = np.any(np.nan_to_num(img) > 0, axis=-1)
    if photo.colorspace == "camera_raw" or photo.calibrated:
        m = m & ~clipped
    return m


def _plain(v):
    """numpy scalars and arrays -> Python floats / ints / lists (what TOML can hold)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in list(v)]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def write_packet_toml(path: str | Path, data: dict) -> Path:
    """The one packet writer: ``data`` (the packet.toml content as a dict, photo-packet.md keys)
    written atomically as TOML. Used by extras.synth, the gallery rig and references/build.py."""
    import tomli_w

    from .atomic import atomic_write_text

    return atomic_write_text(path, tomli_w.dumps(_plain(data)))
