"""Photos and masks: every bit depth and channel layout loads; broken or hostile files are one error line."""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from .conftest import SIZE, assert_check_fail, edit_packet, run_cli


def check(packet):
    return run_cli(["packet", "check", packet])


def _write(path, arr, fmt):
    import OpenImageIO as oiio

    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    c = arr.shape[2] if arr.ndim == 3 else 1
    spec = oiio.ImageSpec(w, h, c, fmt)
    if c == 4:
        spec.channelnames = ("R", "G", "B", "A")
        spec.alpha_channel = 3
        spec.attribute("oiio:UnassociatedAlpha", 1)  # store RGB as given (PNG, TIFF)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), spec), oiio.geterror()
    assert out.write_image(arr), out.geterror()
    out.close()


def _ramp(c=3):
    y, x = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    base = np.stack([x / (SIZE[1] - 1), y / (SIZE[0] - 1), np.full(SIZE, 0.25)], -1)
    if c == 4:
        base = np.concatenate([base, np.full(SIZE + (1,), 0.5)], -1)
    if c == 1:
        base = base[..., :1]
    if c == 2:
        base = np.concatenate([base[..., :1], np.ones(SIZE + (1,))], -1)
    return base.astype(np.float32)


@pytest.mark.parametrize("name, fmt, channels, colorspace, tol", [
    ("png8.png", "uint8", 3, "srgb", 1 / 255),
    ("png16.png", "uint16", 3, "srgb", 1 / 65535),
    ("rgba8.png", "uint8", 4, "srgb", 1 / 255),
    ("rgba16.png", "uint16", 4, "srgb", 1 / 65535),
    ("grey8.png", "uint8", 1, "srgb", 1 / 255),
    ("greyalpha8.png", "uint8", 2, "srgb", 1 / 255),
    ("tiff16.tif", "uint16", 3, "lin_rec709", 1 / 65535),
    ("tiff-float.tif", "float", 4, "lin_rec709", 0.0),
    ("half.exr", "half", 3, "lin_rec709", 1e-3),
    ("float.exr", "float", 3, "acescg", 0.0),
    ("rgba-half.exr", "half", 4, "lin_rec709", 1e-3),
    ("jpeg8.jpg", "uint8", 3, "srgb", 12 / 255),
])
def test_photo_formats_load(packet, name, fmt, channels, colorspace, tol):
    from lookdev.io.images import to_lin_rec709
    from lookdev.io.packet import load_packet, load_photo

    ref = _ramp(channels)
    _write(packet / "photos" / name, ref, fmt)
    edit_packet(packet, lambda d: d["photos"][0].update(file=f"photos/{name}", colorspace=colorspace))
    rc, out, err = check(packet)
    assert rc == 0, err
    pk = load_packet(packet)
    img = load_photo(pk, pk.photos[0])
    assert img.shape == SIZE + (3,) and img.dtype == np.float32 and np.all(np.isfinite(img))
    rgb = np.repeat(ref[..., :1], 3, -1) if channels < 3 else ref[..., :3]
    want = to_lin_rec709(rgb, colorspace)
    assert np.allclose(img, want, atol=max(tol, 1e-6) * 3), float(np.abs(img - want).max())


@pytest.mark.parametrize("name, fmt, channels", [
    ("mask-alpha.png", "uint8", 4), ("mask-grey16.png", "uint16", 1), ("mask.exr", "half", 1), ("mask.tif", "uint8", 3)])
def test_mask_formats_load(packet, name, fmt, channels):
    from lookdev.io.packet import load_mask, load_packet

    m = np.zeros(SIZE + (channels,), np.float32)
    m[6:18, 6:18] = 1.0
    _write(packet / "photos" / name, m, fmt)
    edit_packet(packet, lambda d: d["photos"][0].update(mask=f"photos/{name}"))
    rc, out, err = check(packet)
    assert rc == 0, err
    pk = load_packet(packet)
    got = load_mask(pk, pk.photos[0])
    assert got.shape == SIZE and got.dtype == bool and got.sum() == 144


def test_mask_of_wrong_size(packet):
    _write(packet / "photos" / "small.png", np.ones((12, 12, 3), np.float32), "uint8")
    f = edit_packet(packet, lambda d: d["photos"][0].update(mask="photos/small.png"))
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, str(f), "photos[0].mask", "12x12", "24x24")


# ----------------------------------------------------------------------------- broken files


def _photo(packet):
    return packet / "photos" / "key.exr"


def test_missing_photo(packet):
    _photo(packet).unlink()
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "packet.toml", "photos[0].file", "does not exist")


def test_empty_photo(packet):
    _photo(packet).write_bytes(b"")
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "key.exr", "photos[0].file", "empty")


@pytest.mark.parametrize("keep", [0.3, 0.6, 0.9])
def test_truncated_exr(packet, keep):
    data = _photo(packet).read_bytes()
    _photo(packet).write_bytes(data[: int(len(data) * keep)])
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "key.exr", "photos[0].file")


def test_truncated_png_mask(packet):
    m = packet / "photos" / "key.mask.png"
    m.write_bytes(m.read_bytes()[:60])
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "key.mask.png", "photos[0].mask")


@pytest.mark.parametrize("payload", [b"not an image at all\n" * 20, bytes(range(256)) * 8, b"\x89PNG\r\n\x1a\nxxxx"])
def test_corrupt_photo(packet, payload):
    _photo(packet).write_bytes(payload)
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "key.exr", "photos[0].file")


def test_exr_with_garbage_pixels(packet):
    data = bytearray(_photo(packet).read_bytes())
    for i in range(len(data) // 2, len(data)):
        data[i] = (data[i] * 7 + 13) & 0xFF
    _photo(packet).write_bytes(bytes(data))
    rc, out, err = check(packet)
    # the header survives, the zip-compressed scanline blocks do not (zlib's checksum rejects them):
    # a corrupt photo is an error (docs/robustness.md), never a silently garbled image
    assert_check_fail(rc, out, err, "key.exr", "photos[0].file", "cannot decode image")


def test_photo_with_nan_pixels(packet):
    from lookdev.io.images import write_exr

    img = np.full(SIZE + (3,), 0.2, np.float32)
    img[3, 4] = np.nan
    img[5, 6, 1] = np.inf
    write_exr(_photo(packet), img)
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "key.exr", "photos[0].file", "2 NaN or infinite")


# ----------------------------------------------------------------------------- hostile headers


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def huge_png(w=100000, h=100000) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" + b"\x00" * 30)  # far fewer bytes than the header promises
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", idat) + _png_chunk(b"IEND", b"")


def huge_tiff(w=100000, h=100000) -> bytes:
    """A little-endian baseline RGB TIFF whose IFD claims w x h pixels in one tiny strip."""
    entries = [(256, 4, 1, w), (257, 4, 1, h), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 2),
               (273, 4, 1, 8), (277, 3, 1, 3), (278, 4, 1, h), (279, 4, 1, 16)]
    ifd_off = 8 + 16
    head = b"II*\x00" + struct.pack("<I", ifd_off) + b"\x00" * 16
    ifd = struct.pack("<H", len(entries))
    for tag, typ, cnt, val in entries:
        ifd += struct.pack("<HHI", tag, typ, cnt) + (struct.pack("<HH", val, 0) if typ == 3 else struct.pack("<I", val))
    return head + ifd + struct.pack("<I", 0)


def huge_exr(small: bytes, n=99999) -> bytes:
    """A real EXR with its dataWindow / displayWindow patched to (n+1) x (n+1)."""
    data = bytearray(small)
    for attr in (b"dataWindow\x00box2i\x00", b"displayWindow\x00box2i\x00"):
        i = data.index(attr) + len(attr) + 4
        data[i:i + 16] = struct.pack("<iiii", 0, 0, n, n)
    return bytes(data)


@pytest.mark.parametrize("kind", ["png", "tiff", "exr"])
def test_enormous_declared_size_is_refused(packet, kind):
    name = {"png": "huge.png", "tiff": "huge.tif", "exr": "huge.exr"}[kind]
    blob = {"png": huge_png, "tiff": huge_tiff}.get(kind, lambda: huge_exr(_photo(packet).read_bytes()))()
    assert len(blob) < 10_000
    (packet / "photos" / name).write_bytes(blob)
    f = edit_packet(packet, lambda d: d["photos"][0].update(file=f"photos/{name}"))
    rc, out, err = check(packet)
    line = assert_check_fail(rc, out, err, name, "photos[0].file")
    assert "100000x100000" in line or "cannot" in line, line


def test_enormous_mask_is_refused(packet):
    (packet / "photos" / "huge.png").write_bytes(huge_png(200000, 30000))
    edit_packet(packet, lambda d: d["photos"][0].update(mask="photos/huge.png"))
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "huge.png", "photos[0].mask")
