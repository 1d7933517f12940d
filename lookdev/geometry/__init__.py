"""Static, parameter-free geometry of a photo: scene meshes, the camera (one look-at basis), the
rasterizer (one depth convention: NDC z), shadow maps and direct light (lighting chapter section 2)."""
