"""Scene assembly: packet objects -> world-space triangle meshes (static, numpy).

Everything here is built once per packet and never changes during a fit, so it is
plain numpy (float32 / int32 arrays), not JAX.

Public API
    SceneObject, Scene                       dataclasses
    build_scene(packet_or_objects, units=None, root=None) -> Scene
    merged(scene) -> (vertices (V,3) f32, faces (F,3) i32, object_index (F,) i32)
    surface_samples(obj, n=None, density=None, seed=0, return_faces=False)
        -> points (N,3) f32, normals (N,3) f32, weights (N,) f32 [, face (N,) i32, bary (N,2) f32, geo normals (N,3)]
    smooth_normals(vertices, faces) -> (V,3) f32 ; face_normals(vertices, faces) -> (F,3) f32
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from lookdev.io.errors import LookdevError

# PLY vertex properties that are geometry/standard attributes, not user primvars.
_STANDARD_PLY_PROPS = {"x", "y", "z", "nx", "ny", "nz", "u", "v", "s", "t",
                       "texture_u", "texture_v", "red", "green", "blue", "alpha"}


@dataclass
class SceneObject:
    """One world-space triangle mesh.

    vertices (V,3) f32 world; faces (F,3) i32; normals (V,3) f32 unit, smooth, world;
    uv (V,2) f32 or None; primvars {name: (V,) f32}; closed: watertight after welding
    coincident vertices; bounds (2,3) f32 [min, max]; mesh_file: the source file.
    """
    name: str
    slot: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None = None
    primvars: dict[str, np.ndarray] = field(default_factory=dict)
    closed: bool = False
    bounds: np.ndarray | None = None
    mesh_file: Path | None = None

    @property
    def area(self) -> float:
        return float(face_areas(self.vertices, self.faces).sum())


class DerivedCache:
    """Static data derived from one scene (its lights' shadow maps), bounded, thread-safe.

    It lives on its Scene, so two scenes (or two fits) never share entries and nothing is
    keyed by ``id()``, which a later object may reuse. Pickling drops the entries (workers
    rebuild them)."""

    def __init__(self, max_entries: int = 64):
        import threading

        self.max_entries = max_entries
        self._items: dict = {}
        self._lock = threading.Lock()

    def get(self, key):
        return self._items.get(key)

    def put(self, key, value) -> None:
        with self._lock:   # the fitter builds photos on two threads
            while len(self._items) >= self.max_entries:
                self._items.pop(next(iter(self._items)))
            self._items[key] = value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)

    def __getstate__(self):
        return {"max_entries": self.max_entries}

    def __setstate__(self, state):
        self.__init__(state["max_entries"])


@dataclass
class Scene:
    """All objects of a packet. bounds (2,3) f32 over every object; units 'mm'|'cm'|'m'.
    ``cache``: shadow maps derived from this scene (lights.light_shadows fills it)."""
    objects: list[SceneObject]
    units: str = "mm"
    bounds: np.ndarray | None = None
    cache: DerivedCache = field(default_factory=DerivedCache, repr=False, compare=False)

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """Centre (3,) f64 and radius of a sphere enclosing all geometry (box half-diagonal)."""
        lo, hi = np.asarray(self.bounds, np.float64)
        c = 0.5 * (lo + hi)
        r = 0.5 * float(np.linalg.norm(hi - lo))
        return c, max(r, 1e-6)

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)


# ----------------------------------------------------------------------------- geometry helpers

def face_cross(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F,3) cross products (v1 - v0) x (v2 - v0) of faces ``f`` (F,3) over vertices ``v`` (V,3),
    in v's dtype; length = twice the area, direction = the winding's normal.

    The same products and differences as ``np.cross`` (bit-identical), written out per
    component: np.cross moves axes and allocates temporaries, ~3x slower on 1.3M faces."""
    a = v[f[:, 1]] - v[f[:, 0]]
    b = v[f[:, 2]] - v[f[:, 0]]
    out = np.empty(a.shape, np.result_type(a, b))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def face_areas(vertices: np.ndarray, faces: np.ndarray, cross: np.ndarray | None = None) -> np.ndarray:
    """(F,) f64 triangle areas (``cross``: face_cross of the f64 vertices when the caller has it)."""
    c = face_cross(np.asarray(vertices, np.float64), np.asarray(faces)) if cross is None else cross
    return 0.5 * np.linalg.norm(c, axis=1)


def _weld_index(vertices: np.ndarray) -> np.ndarray:
    """(V,) welded id of each vertex: equal ids for exactly equal positions (UV/normal seams).

    Ids number the distinct positions in lexicographic (x, y, z) order, as ``np.unique(axis=0)``
    would, but by one lexsort: unique over rows is a slow structured sort on million-vertex scans.
    """
    v = np.asarray(vertices)
    if len(v) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((v[:, 2], v[:, 1], v[:, 0]))
    vs = v[order]
    new = np.empty(len(v), bool)
    new[0] = True
    new[1:] = np.any(vs[1:] != vs[:-1], axis=1)
    ids = np.empty(len(v), np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def smooth_normals(vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None,
                   cross: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted smooth vertex normals (V,3) f32, welded across seams of coincident vertices.

    Vertices used by no non-degenerate face get (0,0,1) so nothing downstream sees NaN.
    ``weld``: the vertices' ``_weld_index`` when the caller has it (one sort per mesh load);
    ``cross``: face_cross of the f64 vertices, likewise.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    # cross product length = 2*area, so summing raw crosses weights by area
    fn = face_cross(v, f) if cross is None else cross
    weld = _weld_index(v) if weld is None else weld
    nw = int(weld.max()) + 1 if len(weld) else 0
    # corners in the order (all faces' corner 0, then 1, then 2): bincount adds in that order,
    # as the np.add.at loop over corners did (the same sums), at a fraction of its cost
    cw = weld[f.T.reshape(-1)]
    acc = np.stack([np.bincount(cw, weights=np.tile(fn[:, j], 3), minlength=nw) for j in range(3)], 1) \
        if len(f) else np.zeros((nw, 3))
    n = acc[weld]
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.where(ln > 1e-30, n / np.maximum(ln, 1e-30), np.array([0.0, 0.0, 1.0]))
    return out.astype(np.float32)


CREASE_DEG = 60.0  # faces meeting at a sharper angle keep their own normals (box edges, wedge cuts)


def crease_normals(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = CREASE_DEG,
                   weld: np.ndarray | None = None, cross: np.ndarray | None = None):
    """Smooth normals that stay sharp across creases, splitting vertices where they must.

    Each corner averages (area-weighted, welded across seams) the normals of the faces around
    its vertex that lie within ``crease_deg`` of its own face. Returns (index (V',) into the
    input vertices, faces (F,3) into the new vertices, normals (V',3) f32). A smooth mesh (a
    sphere) comes back unchanged; a box gets flat faces instead of a pillow shading.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    weld = _weld_index(v) if weld is None else weld
    if len(f) > 400_000:  # huge scans are smooth enough; skip the pair expansion
        return np.arange(len(v)), f, smooth_normals(v, f, weld, cross)
    c = face_cross(v, f) if cross is None else cross
    fn = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-30)
    cf = np.repeat(np.arange(len(f)), 3)          # corner -> face
    cv = f.reshape(-1)                            # corner -> original vertex
    cw = weld[cv]                                 # corner -> welded vertex
    order = np.argsort(cw, kind="stable")
    cw_s = cw[order]
    first = np.r_[True, cw_s[1:] != cw_s[:-1]]
    gstart = np.maximum.accumulate(np.where(first, np.arange(len(cw_s)), 0))
    deg = np.bincount(cw_s)[cw_s]
    i = np.repeat(np.arange(len(cw_s)), deg)
    j = np.repeat(gstart, deg) + (np.arange(len(i)) - np.repeat(np.cumsum(deg) - deg, deg))
    fi, fj = cf[order[i]], cf[order[j]]
    ok = np.einsum("nc,nc->n", fn[fi], fn[fj]) > np.cos(np.radians(crease_deg))
    acc = np.zeros((len(cw_s), 3))
    for k in range(3):
        acc[:, k] = np.bincount(i[ok], weights=c[fj[ok], k], minlength=len(cw_s))
    n_corner = np.empty_like(acc)
    n_corner[order] = acc
    ln = np.linalg.norm(n_corner, axis=1, keepdims=True)
    n_corner = np.where(ln > 1e-30, n_corner / np.maximum(ln, 1e-30), fn[cf])
    key = np.concatenate([cv[:, None].astype(np.float64), np.round(n_corner * 1e4)], axis=1)
    _, first_idx, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    index = cv[first_idx]
    return index, inv.reshape(-1, 3), n_corner[first_idx].astype(np.float32)


def _is_closed(vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None) -> bool:
    """Watertight (every welded edge shared by exactly two faces) and consistently wound."""
    f = (_weld_index(vertices) if weld is None else weld)[np.asarray(faces, np.int64)]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    if not keep.all():   # (no copy of a million-face mesh without degenerate faces)
        f = f[keep]
    if len(f) == 0:
        return False
    a = f.T.reshape(-1)                               # directed edges a -> b
    b = f[:, [1, 2, 0]].T.reshape(-1)
    n = int(f.max()) + 1
    # one int64 key per directed edge, its undirected edge times 2 plus its direction (n < 2^31:
    # no overflow); sorting scalars is far faster than unique over (E,2) rows, and one sort answers
    # both questions: closed (every undirected edge exactly twice) and consistently wound (once
    # each way) <=> the sorted keys come in pairs 2u, 2u + 1 (then u strictly increases: no third)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    key *= 2
    key += a > b
    key.sort()   # in place: a fresh array
    if len(key) % 2:
        return False
    first, second = key[0::2], key[1::2]
    return bool(np.all(first % 2 == 0) and np.all(second == first + 1))


# ----------------------------------------------------------------------------- loading

def _ply_vertex_props(mesh) -> dict[str, np.ndarray]:
    raw = (mesh.metadata or {}).get("_ply_raw")
    if not raw or "vertex" not in raw:
        return {}
    data = raw["vertex"].get("data") if isinstance(raw["vertex"], dict) else None
    if data is None:
        return {}
    if isinstance(data, np.ndarray) and data.dtype.names:   # binary PLY: structured array
        return {k: np.asarray(data[k]) for k in data.dtype.names}
    if isinstance(data, dict):
        return {k: np.asarray(v) for k, v in data.items()}
    return {}


def _read_mesh(path: Path, key: str):
    """(vertices (V,3) f64, faces (F,3) i64, the trimesh mesh or None) of a mesh file: the
    plain binary PLYs (x y z, triangles) by io.ply without importing trimesh, the rest by
    trimesh (process=False: vertices kept as stored)."""
    from ..io.ply import read_simple_ply

    fast = read_simple_ply(path) if path.suffix.lower() == ".ply" else None
    if fast is not None:
        return fast[0], fast[1], None
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise LookdevError(f"cannot read mesh: {exc}", file=path, key=key) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise LookdevError("mesh is empty (no triangles)", file=path, key=key)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), mesh


def _load_object(obj: Any, index: int, root: Path | None) -> SceneObject:
    okey = getattr(obj, "key", "") or f"objects[{index}]"
    key = f"{okey}.mesh"
    path = Path(obj.mesh)
    if root is not None and not path.is_absolute():
        path = Path(root) / path
    if not path.is_file():
        raise LookdevError("mesh file not found", file=path, key=key)
    v_obj, faces, mesh = _read_mesh(path, key)
    if not np.all(np.isfinite(v_obj)):
        raise LookdevError("mesh has non-finite vertex positions", file=path, key=key)
    if faces.min() < 0 or faces.max() >= len(v_obj):
        raise LookdevError("mesh face indices out of range", file=path, key=key)

    T = np.asarray(getattr(obj, "transform", None) if getattr(obj, "transform", None) is not None
                   else np.eye(4), np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise LookdevError("transform must be a finite 4x4 matrix",
                           file=path, key=f"{okey}.transform")
    A = T[:3, :3]
    if abs(np.linalg.det(A)) < 1e-12:
        raise LookdevError("transform is singular", file=path, key=f"{okey}.transform")
    if np.array_equal(T, np.eye(4)):
        # no transform (the usual case): [v, 1] @ I.T / 1 is v exactly, save that the 1 * 0 term
        # turns a -0.0 coordinate into +0.0, as v + 0.0 does (the million-row product costs ~0.1-0.3 s)
        v_world = v_obj + 0.0
    else:
        v_h = np.concatenate([v_obj, np.ones((len(v_obj), 1))], axis=1) @ T.T
        w = v_h[:, 3:4]
        if np.any(np.abs(w) < 1e-12):
            raise LookdevError("transform maps vertices to infinity", file=path,
                               key=f"{okey}.transform")
        v_world = v_h[:, :3] / w

    cross = face_cross(v_obj, faces)   # one cross product for the area check and the normals
    if face_areas(v_obj, faces, cross).max(initial=0.0) <= 0.0:
        raise LookdevError("mesh has only degenerate (zero-area) triangles", file=path, key=key)

    weld = _weld_index(v_obj)   # one sort for the closed check and the normals
    closed = _is_closed(v_obj, faces, weld)
    # Normals: area-weighted in object space with creases kept sharp (vertices split there),
    # then inverse-transpose (correct for any affine map).
    index, faces, n_obj = crease_normals(v_obj, faces, weld=weld, cross=cross)
    n_obj = n_obj.astype(np.float64)
    v_obj_full = v_obj
    v_obj = v_obj[index]
    v_world = v_world[index]
    n_world = n_obj @ np.linalg.inv(A)  # == (inv(A).T @ n.T).T
    if np.linalg.det(A) < 0:  # mirrored transform flips the winding; keep normals outward
        faces = faces[:, [0, 2, 1]]
    n_world /= np.maximum(np.linalg.norm(n_world, axis=1, keepdims=True), 1e-30)

    uv = None
    vis_uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if vis_uv is not None and len(vis_uv) == len(v_obj_full):
        uv = np.asarray(vis_uv, np.float32)[index]

    primvars: dict[str, np.ndarray] = {}
    for name, arr in (_ply_vertex_props(mesh) if mesh is not None else {}).items():
        if name.lower() in _STANDARD_PLY_PROPS:
            continue
        arr = np.asarray(arr)
        if arr.ndim == 2 and arr.shape[1] == 1:   # trimesh's ascii reader keeps a column axis
            arr = arr[:, 0]
        if arr.ndim == 1 and len(arr) == len(v_obj_full) and np.issubdtype(arr.dtype, np.number):
            primvars[name] = arr.astype(np.float32)[index]

    v32 = v_world.astype(np.float32)
    return SceneObject(
        name=str(obj.name),
        # duck-typed objects may carry the packet format's own key, ``material``
        slot=str(getattr(obj, "slot", None) or getattr(obj, "material", None) or obj.name),
        vertices=v32,
        faces=faces.astype(np.int32),
        normals=n_world.astype(np.float32),
        uv=uv,
        primvars=primvars,
        closed=closed,
        bounds=np.stack([v32.min(0), v32.max(0)]),
        mesh_file=path,
    )


def build_scene(packet_or_objects: Any, units: str | None = None, root: str | Path | None = None) -> Scene:
    """Load every object's mesh (trimesh, process=False) into world space.

    packet_or_objects: a packet (with .objects, .units, .root) or a list of objects with
    .name, .mesh (path; relative paths are joined to root), .slot (or the format's .material), .transform (4x4 or None).
    Raises LookdevError naming the mesh file and key 'objects[i].mesh' for unreadable,
    empty or degenerate-only meshes.
    """
    objs: Sequence[Any]
    if hasattr(packet_or_objects, "objects"):
        objs = packet_or_objects.objects
        units = units or getattr(packet_or_objects, "units", None)
        root = root if root is not None else getattr(packet_or_objects, "root", None)
    else:
        objs = list(packet_or_objects)
    if len(objs) == 0:
        raise LookdevError("packet has no objects", key="objects")
    loaded = [_load_object(o, i, Path(root) if root is not None else None) for i, o in enumerate(objs)]
    lo = np.min([o.bounds[0] for o in loaded], axis=0)
    hi = np.max([o.bounds[1] for o in loaded], axis=0)
    return Scene(objects=loaded, units=units or "mm", bounds=np.stack([lo, hi]).astype(np.float32))


def scene_from_arrays(meshes: Sequence[tuple[str, np.ndarray, np.ndarray]], units: str = "mm",
                      closed: Sequence[bool] | None = None) -> Scene:
    """Scene from in-memory (name, vertices (V,3), faces (F,3)) world-space meshes (tests, tools)."""
    objs = []
    for i, (name, v, f) in enumerate(meshes):
        v = np.asarray(v, np.float32)
        f = np.asarray(f, np.int32)
        objs.append(SceneObject(
            name=name, slot=name, vertices=v, faces=f, normals=smooth_normals(v, f),
            closed=_is_closed(v, f) if closed is None else bool(closed[i]),
            bounds=np.stack([v.min(0), v.max(0)])))
    lo = np.min([o.bounds[0] for o in objs], axis=0)
    hi = np.max([o.bounds[1] for o in objs], axis=0)
    return Scene(objects=objs, units=units, bounds=np.stack([lo, hi]).astype(np.float32))


def merged(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All objects concatenated: vertices (V,3) f32, faces (F,3) i32 (global indices),
    object_index (F,) i32 (index into scene.objects of each face)."""
    vs, fs, ids = [], [], []
    off = 0
    for i, o in enumerate(scene.objects):
        vs.append(o.vertices)
        fs.append(o.faces.astype(np.int64) + off)
        ids.append(np.full(len(o.faces), i, np.int32))
        off += len(o.vertices)
    return (np.concatenate(vs).astype(np.float32), np.concatenate(fs).astype(np.int32),
            np.concatenate(ids))


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,3) f32 unit geometric normals from the winding ((0,0,1) for degenerate faces)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    c = face_cross(v, f)
    ln = np.linalg.norm(c, axis=1, keepdims=True)
    return np.where(ln > 1e-30, c / np.maximum(ln, 1e-30), np.array([0.0, 0.0, 1.0])).astype(np.float32)


def surface_samples(obj: SceneObject, n: int | None = None, density: float | None = None,
                    seed: int = 0, return_faces: bool = False):
    """Deterministic stratified samples over the WHOLE surface of one object.

    Give n (number of samples) or density (samples per unit area, packet units).
    Samples are stratified by area: sample k sits at cumulative area (k + u_k)/n * total, so
    every triangle gets samples in proportion to its area; inside the triangle the position
    is uniform (square-root warp). Normals are the interpolated smooth normals.

    Returns points (N,3) f32, normals (N,3) f32 unit, weights (N,) f32 = area per sample
    (sum = surface area); with return_faces also face (N,) i32, bary (N,2) f32
    (weights of vertices 1 and 2, like raster.Raster.bary) and geometric normals (N,3) f32
    of the triangles (for lights.irradiance(..., geo_normals=)).

    """
    areas = face_areas(obj.vertices, obj.faces)
    total = float(areas.sum())
    if n is None:
        if density is None:
            raise ValueError("give n or density")
        n = int(np.ceil(total * float(density)))
    n = max(int(n), 1)
    rng = np.random.default_rng(seed)
    u = (np.arange(n) + rng.random(n)) / n * total
    cdf = np.cumsum(areas)
    face = np.clip(np.searchsorted(cdf, u, side="right"), 0, len(areas) - 1)
    # skip zero-area faces that searchsorted could land on at exact boundaries
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b1 = s * (1.0 - r2)
    b2 = s * r2
    b0 = 1.0 - b1 - b2
    f = obj.faces[face]
    v = obj.vertices.astype(np.float64)
    nrm = obj.normals.astype(np.float64)
    pts = b0[:, None] * v[f[:, 0]] + b1[:, None] * v[f[:, 1]] + b2[:, None] * v[f[:, 2]]
    nn = b0[:, None] * nrm[f[:, 0]] + b1[:, None] * nrm[f[:, 1]] + b2[:, None] * nrm[f[:, 2]]
    ln = np.linalg.norm(nn, axis=1, keepdims=True)
    # fall back to the geometric normal where smooth normals cancel
    gn = face_cross(v, f)
    gn /= np.maximum(np.linalg.norm(gn, axis=1, keepdims=True), 1e-30)
    nn = np.where(ln > 1e-8, nn / np.maximum(ln, 1e-30), gn)
    w = np.full(n, total / n, np.float32)
    out = (pts.astype(np.float32), nn.astype(np.float32), w)
    if return_faces:
        out = out + (face.astype(np.int32), np.stack([b1, b2], 1).astype(np.float32), gn.astype(np.float32))
    return out
