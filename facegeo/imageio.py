"""Reading photos as RGB arrays, with clear errors and bounded memory (video frames: :mod:`facegeo.video.io`).

Image files are checked before anything is decoded: the size comes from the file's header
(PNG IHDR, JPEG SOFn, BMP, WebP, TIFF, PNM/PFM, Radiance HDR, GIF; any other format through Pillow's lazy header
reader when Pillow is installed) and must stay under a pixel cap, so a small file that claims
30000 x 30000 pixels (a decompression bomb) is refused without allocating its image. Truncated
PNG and JPEG files are refused too (PNG: every chunk's CRC, a complete zlib stream of the
expected length and an IEND chunk; JPEG: an EOI marker after the scan), instead of decoding to a
half-grey picture. Every failure is an :class:`~facegeo.errors.InputError` naming the file.

The cap is ``max_pixels`` (keyword) or else the environment variable ``FACEGEO_MAX_PIXELS``,
else :data:`DEFAULT_MAX_PIXELS` (100 megapixels).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

from .errors import InputError, ShapeError

__all__ = ["load_image", "image_header_size", "max_pixels_limit", "check_pixels", "DEFAULT_MAX_PIXELS",
           "MAX_PIXELS_ENV"]

DEFAULT_MAX_PIXELS = 100_000_000
MAX_PIXELS_ENV = "FACEGEO_MAX_PIXELS"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, extended, progressive, lossless, hierarchical, arithmetic)
_JPEG_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))


def max_pixels_limit(max_pixels: int | None = None) -> int:
    """The pixel cap in force: ``max_pixels`` if given, else ``$FACEGEO_MAX_PIXELS``, else 100 MP.

    Raises
    ------
    InputError
        A cap (argument or environment variable) that is not a positive integer.
    """
    source = "max_pixels"
    if max_pixels is None:
        env = os.environ.get(MAX_PIXELS_ENV)
        if env is None or not env.strip():
            return DEFAULT_MAX_PIXELS
        max_pixels, source = env.strip(), MAX_PIXELS_ENV
    try:
        value = int(max_pixels)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{source}: expected a positive integer pixel count, got {max_pixels!r}") from None
    if value <= 0:
        raise InputError(f"{source}: expected a positive integer pixel count, got {value}")
    return value


def _u16(data: bytes, off: int, endian: str = ">") -> int:
    return struct.unpack_from(endian + "H", data, off)[0]


def _u32(data: bytes, off: int, endian: str = ">") -> int:
    return struct.unpack_from(endian + "I", data, off)[0]


def _png(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    """Width, height of a PNG; with ``check_stream`` also every CRC, IEND and the zlib stream."""
    if len(data) < 33 or data[12:16] != b"IHDR" or _u32(data, 8) != 13:
        raise InputError(f"{path}: malformed PNG: no IHDR chunk at the start")
    width, height, depth, colour, _, _, interlace = struct.unpack_from(">IIBBBBB", data, 16)
    if not check_stream:
        return width, height
    if colour not in _PNG_CHANNELS or depth not in (1, 2, 4, 8, 16):
        raise InputError(f"{path}: malformed PNG: colour type {colour}, bit depth {depth}")
    pos, idat, seen_iend = 8, [], False
    while pos + 12 <= len(data):
        n = _u32(data, pos)
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + n
        if end > len(data):
            raise InputError(f"{path}: truncated PNG: chunk {kind!r} at offset {pos} needs {n} bytes, "
                             f"file ends after {len(data) - pos - 12}")
        if zlib.crc32(data[pos + 4:pos + 8 + n]) != _u32(data, pos + 8 + n):
            raise InputError(f"{path}: corrupt PNG: CRC mismatch in chunk {kind!r} at offset {pos}")
        if kind == b"IDAT":
            idat.append(data[pos + 8:pos + 8 + n])
        pos = end
        if kind == b"IEND":
            seen_iend = True
            break
    if not seen_iend:
        raise InputError(f"{path}: truncated PNG: no IEND chunk (file cut short?)")
    if not idat:
        raise InputError(f"{path}: malformed PNG: no IDAT chunk")
    bits = _PNG_CHANNELS[colour] * depth
    passes = _ADAM7 if interlace else ((0, 0, 1, 1),)
    expected = 0
    for x0, y0, dx, dy in passes:  # each (sub)image: rows of a filter byte and the packed pixels
        pw, ph = -(-(width - x0) // dx), -(-(height - y0) // dy)
        if pw > 0 and ph > 0:
            expected += ph * (1 + (pw * bits + 7) // 8)
    _check_zlib(b"".join(idat), expected, path)
    return width, height


def _check_zlib(stream: bytes, expected: int, path) -> None:
    """Inflate ``stream`` in bounded pieces (output discarded): complete, and ``expected`` bytes long."""
    d = zlib.decompressobj()
    total, buf, limit = 0, stream, expected + 1
    try:
        while buf and not d.eof:
            out = d.decompress(buf, 1 << 20)
            total += len(out)
            if total >= limit:
                raise InputError(f"{path}: corrupt PNG: image data inflates past the {expected} bytes of its header")
            buf = d.unconsumed_tail
        while not d.eof:  # flush what zlib still holds
            out = d.decompress(b"", 1 << 20)
            if not out:
                break
            total += len(out)
            if total >= limit:
                raise InputError(f"{path}: corrupt PNG: image data inflates past the {expected} bytes of its header")
    except zlib.error as exc:
        raise InputError(f"{path}: corrupt PNG: image data ({exc})") from None
    if not d.eof:
        raise InputError(f"{path}: truncated PNG: image data stream ends early")
    if total != expected:
        raise InputError(f"{path}: truncated PNG: image data holds {total} bytes, header implies {expected}")


def _jpeg(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    """Width, height of a JPEG from its SOFn segment; with ``check_stream`` an EOI must follow the scan."""
    pos, size = 2, None
    while True:
        while pos < len(data) and data[pos] == 0xFF and pos + 1 < len(data) and data[pos + 1] == 0xFF:
            pos += 1  # fill bytes
        if pos + 4 > len(data) or data[pos] != 0xFF:
            raise InputError(f"{path}: truncated or malformed JPEG: no marker at offset {pos}")
        marker = data[pos + 1]
        if marker in (0x01, *range(0xD0, 0xD8)):
            pos += 2
            continue
        if marker == 0xD9:
            raise InputError(f"{path}: malformed JPEG: end of image before any scan")
        n = _u16(data, pos + 2)
        if n < 2 or pos + 2 + n > len(data):
            raise InputError(f"{path}: truncated JPEG: segment 0x{marker:02X} at offset {pos} runs past the file's end")
        if marker in _JPEG_SOF:
            if n < 8:
                raise InputError(f"{path}: malformed JPEG: short frame header")
            height, width = _u16(data, pos + 5), _u16(data, pos + 7)
            size = (width, height)
        if marker == 0xDA:
            break
        pos += 2 + n
    if size is None:
        raise InputError(f"{path}: malformed JPEG: no frame header (SOFn) before the scan")
    if size[1] == 0:
        raise InputError(f"{path}: unsupported JPEG: height defined by a DNL marker")
    if check_stream and data.rfind(b"\xff\xd9", pos) < 0:
        raise InputError(f"{path}: truncated JPEG: no end-of-image marker (file cut short?)")
    return size


def _bmp(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    if len(data) < 26:
        raise InputError(f"{path}: truncated BMP header")
    offset, dib = _u32(data, 10, "<"), _u32(data, 14, "<")
    if dib == 12:
        width, height, bpp, compression = _u16(data, 18, "<"), _u16(data, 20, "<"), _u16(data, 24, "<"), 0
    else:
        if len(data) < 34:
            raise InputError(f"{path}: truncated BMP header")
        width, height = struct.unpack_from("<ii", data, 18)
        bpp, compression = _u16(data, 28, "<"), _u32(data, 30, "<")
        height = abs(height)
    if width <= 0 or height <= 0:
        raise InputError(f"{path}: malformed BMP: size {width} x {height}")
    if check_stream and compression in (0, 3) and bpp:
        needed = offset + ((width * bpp + 31) // 32) * 4 * height
        if len(data) < needed:
            raise InputError(f"{path}: truncated BMP: {len(data)} bytes, pixel data needs {needed}")
    return width, height


def _webp(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    if len(data) < 30:
        raise InputError(f"{path}: truncated WebP header")
    if check_stream and _u32(data, 4, "<") + 8 > len(data):
        raise InputError(f"{path}: truncated WebP: RIFF size {_u32(data, 4, '<') + 8}, file has {len(data)} bytes")
    kind = data[12:16]
    if kind == b"VP8 ":
        if data[23:26] != b"\x9d\x01\x2a":
            raise InputError(f"{path}: malformed WebP (VP8 start code)")
        return _u16(data, 26, "<") & 0x3FFF, _u16(data, 28, "<") & 0x3FFF
    if kind == b"VP8L":
        bits = _u32(data, 21, "<")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8X":
        return (int.from_bytes(data[24:27], "little") + 1, int.from_bytes(data[27:30], "little") + 1)
    raise InputError(f"{path}: malformed WebP: unknown chunk {kind!r}")


def _tiff(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    endian = "<" if data[:2] == b"II" else ">"
    try:
        ifd = _u32(data, 4, endian)
        count = _u16(data, ifd, endian)
        found = {}
        for k in range(count):
            tag, typ = struct.unpack_from(endian + "HH", data, ifd + 2 + 12 * k)
            if tag in (256, 257):
                found[tag] = _u16(data, ifd + 10 + 12 * k, endian) if typ == 3 else _u32(data, ifd + 10 + 12 * k, endian)
    except struct.error:
        raise InputError(f"{path}: truncated or malformed TIFF directory") from None
    if 256 not in found or 257 not in found:
        raise InputError(f"{path}: malformed TIFF: no image width/length in the first directory")
    return found[256], found[257]


def _pnm(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    tokens, pos = [], 2
    while len(tokens) < 2 and pos < min(len(data), 4096):
        c = data[pos:pos + 1]
        if c == b"#":
            nl = data.find(b"\n", pos)
            pos = len(data) if nl < 0 else nl + 1
        elif c.isspace():
            pos += 1
        else:
            start = pos
            while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b"#":
                pos += 1
            tokens.append(data[start:pos])
    try:
        width, height = (int(t) for t in tokens)
    except ValueError:
        raise InputError(f"{path}: malformed PNM header") from None
    return width, height


def _hdr(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    end = data.find(b"\n\n", 0, 65536)
    line_end = data.find(b"\n", end + 2) if end >= 0 else -1
    fields = data[end + 2:line_end].split() if line_end > 0 else []
    if len(fields) != 4 or fields[0][1:] not in (b"Y", b"X") or fields[2][1:] not in (b"X", b"Y"):
        raise InputError(f"{path}: malformed Radiance HDR header (no resolution line)")
    try:
        a, b = int(fields[1]), int(fields[3])
    except ValueError:
        raise InputError(f"{path}: malformed Radiance HDR resolution line") from None
    return (b, a) if fields[0][1:] == b"Y" else (a, b)


def _gif(data: bytes, path, *, check_stream: bool) -> tuple[int, int]:
    if len(data) < 10:
        raise InputError(f"{path}: truncated GIF header")
    return _u16(data, 6, "<"), _u16(data, 8, "<")


def _pillow(data: bytes, path) -> tuple[int, int]:
    try:
        from PIL import Image
    except ImportError:
        raise InputError(f"{path}: cannot read image file: format not recognised from its header (PNG, JPEG, "
                         "BMP, WebP, TIFF, PNM, PFM, HDR, GIF are; install Pillow to check other formats)") from None
    import io

    try:
        with Image.open(io.BytesIO(data)) as im:  # lazy: reads the header only
            return im.size
    except Exception as exc:  # Pillow raises many types on hostile headers
        raise InputError(f"{path}: cannot read image file: not an image, or an unsupported format "
                         f"({type(exc).__name__})") from None


def image_header_size(data: bytes, path="<bytes>", *, check_stream: bool = False) -> tuple[int, int]:
    """``(width, height)`` in pixels read from an encoded image's header, without decoding it.

    Parameters
    ----------
    data : bytes
        The whole file.
    path : str or Path
        Named in error messages.
    check_stream : bool
        Also check that the file is complete (PNG: chunk CRCs, IEND, zlib stream of the header's
        length; JPEG: EOI after the scan; BMP, WebP: the sizes their headers give).

    Raises
    ------
    InputError
        Unrecognised, malformed or (with ``check_stream``) truncated file.
    """
    if data.startswith(_PNG_SIGNATURE):
        reader = _png
    elif data.startswith(b"\xff\xd8"):
        reader = _jpeg
    elif data.startswith(b"BM"):
        reader = _bmp
    elif data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        reader = _webp
    elif data[:4] in (b"II*\x00", b"MM\x00*"):
        reader = _tiff
    elif len(data) > 2 and data[:1] == b"P" and data[1:2] in b"123456Ff" and data[2:3].isspace():
        reader = _pnm  # and PFM
    elif data.startswith((b"#?RADIANCE", b"#?RGBE")):
        reader = _hdr
    elif data[:6] in (b"GIF87a", b"GIF89a"):
        reader = _gif
    else:
        return _pillow(data, path)
    try:
        return reader(data, path, check_stream=check_stream)
    except struct.error:
        raise InputError(f"{path}: truncated image header") from None


def check_pixels(width: int, height: int, cap: int, path) -> None:
    """Raise :class:`InputError` naming ``path`` when ``width x height`` is empty or over ``cap`` pixels
    (the cap of :func:`max_pixels_limit`); images and video frames alike."""
    if width <= 0 or height <= 0:
        raise InputError(f"{path}: image header gives an empty size {width} x {height}")
    if width * height > cap:
        raise InputError(f"{path}: image is {width} x {height} = {width * height / 1e6:.1f} megapixels, over the "
                         f"cap of {cap / 1e6:.1f} (raise it with max_pixels= or ${MAX_PIXELS_ENV})")


def load_image(image, *, max_pixels: int | None = None) -> np.ndarray:
    """Image as a C-contiguous uint8 array: ``(H, W, 3)`` RGB or ``(H, W)`` grayscale.

    Parameters
    ----------
    image : str, Path or ndarray
        A file path (size checked from the header, then decoded with OpenCV and returned as
        ``(H, W, 3)`` RGB), or an ``(H, W)`` / ``(H, W, 3)`` / ``(H, W, 4)`` uint8 array (RGB(A);
        alpha is dropped).
    max_pixels : int, optional
        Refuse files whose header gives more than this many pixels (default
        ``$FACEGEO_MAX_PIXELS`` or 100 megapixels). Arrays are not capped.

    Raises
    ------
    InputError
        Missing, unreadable, truncated, oversized or non-image file (the message names it).
    ShapeError
        Array of the wrong dtype or shape.
    """
    if isinstance(image, (str, Path)):
        return _read_image_file(Path(image), max_pixels_limit(max_pixels))
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ShapeError(f"image: expected dtype uint8, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or min(arr.shape[:2]) == 0:
        raise ShapeError(f"image: expected shape (H, W) or (H, W, 3), got {arr.shape}")
    return np.ascontiguousarray(arr)


def _read_image_file(path: Path, cap: int) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: image file not found")
    try:
        nbytes = path.stat().st_size
        # an encoded image is no larger than 8 bytes per pixel (16-bit RGBA, uncompressed) plus headers
        if nbytes > 8 * cap + (16 << 20):
            raise InputError(f"{path}: image file of {nbytes} bytes is larger than any image under the cap of "
                             f"{cap} pixels (raise it with max_pixels= or ${MAX_PIXELS_ENV})")
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read image file ({exc.strerror or exc})") from None
    if not data:
        raise InputError(f"{path}: empty image file")
    width, height = image_header_size(data, path)
    check_pixels(width, height, cap, path)  # before anything is inflated
    image_header_size(data, path, check_stream=True)
    import cv2

    try:
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise InputError(f"{path}: cannot decode image file ({str(exc).strip().splitlines()[-1]})") from None
    if arr is None or arr.ndim != 3 or arr.shape[2] != 3 or arr.size == 0:
        raise InputError(f"{path}: cannot read image file (not an image, or an unsupported or corrupt one)")
    if sorted(arr.shape[:2]) != sorted((height, width)):  # EXIF orientation may swap the sides
        raise InputError(f"{path}: decoded size {arr.shape[1]} x {arr.shape[0]} differs from the header's "
                         f"{width} x {height}")
    return np.ascontiguousarray(arr[:, :, ::-1])
