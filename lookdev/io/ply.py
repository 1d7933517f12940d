"""A fast path for the simplest binary PLY triangle meshes (no trimesh import, one read).

``lookdev render`` of a 1.3M-triangle scan spent ~0.7 s importing trimesh and ~1 s in its
generic PLY parser. Most packets' meshes (every reference packet's, and what trimesh itself
exports) are binary PLY with only ``x y z`` vertex properties and one ``vertex_indices`` list
of triangles. Those are read here with numpy; everything else (ASCII, colours, normals, UVs,
primvars, polygons, other elements) returns None and the caller uses trimesh as before.

Public API
    read_simple_ply(path) -> (vertices (V,3) f64, faces (F,3) i64) or None
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

# PLY scalar types (both spellings of the spec) -> numpy type codes
_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_MAX_HEADER = 1 << 16


def read_simple_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (V,3) float64 and faces (F,3) int64 of a binary PLY whose only elements are
    ``vertex`` (properties exactly x, y, z of one float type) and ``face`` (one list property
    ``vertex_indices`` / ``vertex_index`` of triangles only), the same arrays trimesh's
    ``load(..., process=False)`` gives for it. None for any other file (the caller falls
    back to trimesh, which also reports broken files), including empty meshes."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(_MAX_HEADER)
            end = head.find(b"end_header\n")
            if not head.startswith(b"ply\n") or end < 0:
                return None
            lines = head[:end].decode("ascii").split("\n")[1:]
            body_at = end + len(b"end_header\n")
            order = None
            elements: list[list] = []   # [name, count, [(prop tokens)]]
            for ln in lines:
                tok = ln.split()
                if not tok or tok[0] in ("comment", "obj_info"):
                    continue
                if tok[0] == "format":
                    if len(tok) != 3 or tok[2] != "1.0" or tok[1] not in ("binary_little_endian", "binary_big_endian"):
                        return None
                    order = "<" if tok[1] == "binary_little_endian" else ">"
                elif tok[0] == "element" and len(tok) == 3:
                    elements.append([tok[1], int(tok[2]), []])
                elif tok[0] == "property" and elements:
                    elements[-1][2].append(tok[1:])
                else:
                    return None
            if order is None or [e[0] for e in elements] != ["vertex", "face"]:
                return None
            (_, nv, vprops), (_, nf, fprops) = elements
            if nv <= 0 or nf <= 0 or [p[-1] for p in vprops] != ["x", "y", "z"]:
                return None
            vt = {_TYPES.get(p[0]) if len(p) == 2 else None for p in vprops}
            if len(vt) != 1 or next(iter(vt)) not in ("f4", "f8"):
                return None
            if len(fprops) != 1 or len(fprops[0]) != 4 or fprops[0][0] != "list" \
                    or fprops[0][3] not in ("vertex_indices", "vertex_index"):
                return None
            ct, it = _TYPES.get(fprops[0][1]), _TYPES.get(fprops[0][2])
            if ct is None or it is None or ct[0] == "f" or it[0] == "f":
                return None
            vdt = np.dtype(order + next(iter(vt)))
            fdt = np.dtype([("n", order + ct), ("i", order + it, (3,))])
            fh.seek(body_at)
            data = fh.read()
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    nvb = nv * 3 * vdt.itemsize
    if len(data) != nvb + nf * fdt.itemsize:   # polygons other than triangles, or a broken file
        return None
    faces = np.frombuffer(data, fdt, count=nf, offset=nvb)
    if not np.all(faces["n"] == 3):
        return None
    v = np.frombuffer(data, vdt, count=nv * 3).reshape(nv, 3).astype(np.float64)
    return v, faces["i"].astype(np.int64)
