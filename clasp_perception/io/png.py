"""Strict PNG decoding (:func:`read_png`) and the images of one RGBD frame stored as PNGs
(:func:`read_frame_images`), shared by the v1 log and TUM RGB-D readers.

Every chunk's length and CRC, the IHDR and the inflated size are checked before libpng sees the
file, so that a truncated, corrupt or oversized PNG is refused with a
:class:`~clasp_perception.errors.ClaspError` naming the file.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from clasp_perception.errors import ClaspError
from clasp_perception.types import CameraIntrinsics

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MAX_PNG_PIXELS = 100_000_000
"""Most pixels a PNG may claim (each is also checked against the camera's size where known)."""
_PNG_BIT_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 4: (8, 16), 6: (8, 16)}  # by colour type
_PNG_SAMPLES = {0: 1, 2: 3, 4: 2, 6: 4}
_ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
_INFLATE_BLOCK = 1 << 20


def _png_chunks(data: bytes, path: Path) -> list[tuple[bytes, bytes]]:
    """(type, payload) of each chunk after the signature, up to IEND; each must be complete with a
    matching CRC, and IHDR (13 bytes) must come first."""
    pos, chunks = len(PNG_SIGNATURE), []
    while not chunks or chunks[-1][0] != b"IEND":
        if pos + 12 > len(data):
            raise ClaspError("truncated PNG (file ends before the IEND chunk)", path)
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        chunk_type = data[pos + 4 : pos + 8]
        name = chunk_type.decode("ascii", "backslashreplace")
        end = pos + 8 + length
        if end + 4 > len(data):
            raise ClaspError(f"truncated PNG (file ends inside a {name} chunk)", path)
        (crc,) = struct.unpack(">I", data[end : end + 4])
        if zlib.crc32(data[pos + 4 : end]) != crc:
            raise ClaspError(f"corrupt PNG (CRC mismatch in a {name} chunk)", path)
        if (chunk_type == b"IHDR") != (not chunks) or (chunk_type == b"IHDR" and length != 13):
            raise ClaspError("corrupt PNG (it must start with one 13-byte IHDR chunk)", path)
        chunks.append((chunk_type, data[pos + 8 : end]))
        pos = end + 4
    return chunks


def _png_layout(ihdr: bytes, size: tuple[int, int] | None, path: Path) -> tuple[np.ndarray, int]:
    """Check an IHDR payload and the image size it gives against ``size`` (width, height), or
    against MAX_PNG_PIXELS without one. Returns the offsets of the rows' filter bytes in the
    inflated image data and that data's total length."""
    width, height, bit_depth, colour, compression, filtering, interlace = struct.unpack(">IIBBBBB", ihdr)
    if colour == 3:
        raise ClaspError("palette PNGs are not supported (store grey or RGB(A) samples)", path)
    if bit_depth not in _PNG_BIT_DEPTHS.get(colour, ()) or (compression, filtering) != (0, 0) or interlace > 1:
        raise ClaspError(f"corrupt PNG (invalid IHDR: {bit_depth}-bit colour type {colour})", path)
    if size is not None and (width, height) != tuple(size):
        raise ClaspError(f"image is {width}x{height} but the camera is {size[0]}x{size[1]}", path)
    if not 0 < width * height <= MAX_PNG_PIXELS:
        raise ClaspError(f"image is {width}x{height} (PNGs may hold 1 to {MAX_PNG_PIXELS} pixels)", path)
    bits_per_pixel = bit_depth * _PNG_SAMPLES[colour]
    starts, offset = [], 0
    for x0, y0, dx, dy in _ADAM7 if interlace else ((0, 0, 1, 1),):
        w, h = max(0, (width - x0 + dx - 1) // dx), max(0, (height - y0 + dy - 1) // dy)
        if w and h:
            stride = 1 + (w * bits_per_pixel + 7) // 8
            starts.append(offset + stride * np.arange(h, dtype=np.int64))
            offset += stride * h
    return np.concatenate(starts), offset


def _check_image_data(image_data: bytes, row_starts: np.ndarray, size: int, path: Path) -> None:
    """Inflate the IDAT data a block at a time (never more than ``size`` bytes, the length the
    header gives): one complete zlib stream of exactly ``size`` bytes, each row's filter byte
    (at ``row_starts``) a valid filter type."""
    stream, offset, pending = zlib.decompressobj(), 0, image_data
    try:
        while not stream.eof:
            block = stream.decompress(pending, _INFLATE_BLOCK)
            pending = stream.unconsumed_tail
            if offset + len(block) > size:
                raise ClaspError(f"corrupt PNG (more image data than the {size} bytes its header gives)", path)
            lo, hi = np.searchsorted(row_starts, [offset, offset + len(block)])
            if np.any(np.frombuffer(block, np.uint8)[row_starts[lo:hi] - offset] > 4):
                raise ClaspError("corrupt PNG (invalid row filter type)", path)
            offset += len(block)
            if not block and not pending:
                break
    except zlib.error as exc:
        raise ClaspError(f"corrupt PNG (image data: {exc})", path) from None
    if not stream.eof or offset != size:
        raise ClaspError("corrupt PNG (image data ends early)", path)
    if stream.unused_data:
        raise ClaspError("corrupt PNG (data after the end of the image data)", path)


def _png_chunk(chunk_type: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + chunk_type + payload + struct.pack(">I", zlib.crc32(chunk_type + payload))


def read_png(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """Strictly decode the PNG file at ``path``, of ``size`` (width, height) pixels if given.

    Returns (H, W) grey or (H, W, 3 | 4) RGB(A), uint8 or uint16 as stored. A missing file, a
    file without the PNG signature, a truncated or corrupt one and one of another size are
    refused with a ClaspError naming the file. The size is read from the IHDR chunk before
    anything is inflated, and the image data is inflated in bounded blocks, so that a small file
    claiming a huge image costs nothing. libpng (which prints to stderr) only sees a rebuilt file
    of the checked IHDR and image data: ancillary chunks are dropped.
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ClaspError("image file not found", path) from None
    except OSError as exc:
        raise ClaspError(f"cannot read image file ({exc.strerror})", path) from None
    if not data.startswith(PNG_SIGNATURE):
        raise ClaspError("not a PNG file (bad 8-byte signature)", path)
    if len(data) < len(PNG_SIGNATURE) + 25 or data[12:16] != b"IHDR":
        raise ClaspError("truncated PNG (no IHDR chunk)" if len(data) < 33 else "corrupt PNG (no IHDR chunk)", path)
    row_starts, raw_size = _png_layout(data[16:29], size, path)
    chunks = _png_chunks(data, path)
    image_data = b"".join(payload for chunk_type, payload in chunks if chunk_type == b"IDAT")
    _check_image_data(image_data, row_starts, raw_size, path)
    checked = PNG_SIGNATURE + _png_chunk(b"IHDR", chunks[0][1]) + _png_chunk(b"IDAT", image_data)
    image = cv2.imdecode(np.frombuffer(checked + _png_chunk(b"IEND", b""), np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ClaspError("corrupt PNG (cannot be decoded)", path)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB if image.shape[2] == 3 else cv2.COLOR_BGRA2RGBA)
    return image


def _describe(image: np.ndarray) -> str:
    channels = 1 if image.ndim == 2 else image.shape[2]
    return f"{image.dtype.itemsize * 8}-bit with {channels} channel(s)"


def read_frame_images(
    intrinsics: CameraIntrinsics, depth_path: Path, rgb_path: Path, mask_path: Path | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Load one frame's images, checked against ``intrinsics``.

    Returns depth (H, W) float32 metres (value / depth_scale, 0 = no reading), rgb (H, W, 3) uint8
    RGB and mask (H, W) uint16 labels (None without ``mask_path``). Depth must be 16-bit
    single-channel with at least one reading, rgb 8-bit colour (an alpha channel is dropped), the
    mask 8- or 16-bit single-channel; all of the camera's size.
    """
    size = (intrinsics.width, intrinsics.height)
    raw = read_png(depth_path, size)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ClaspError(f"depth image must be 16-bit single-channel, got {_describe(raw)}", depth_path)
    if not raw.any():
        raise ClaspError("no valid depth reading (every pixel is 0)", depth_path)
    depth = (raw / intrinsics.depth_scale).astype(np.float32)

    rgb = read_png(rgb_path, size)
    if rgb.dtype != np.uint8 or rgb.ndim != 3:
        raise ClaspError(f"rgb image must be 8-bit colour, got {_describe(rgb)}", rgb_path)
    rgb = np.ascontiguousarray(rgb[:, :, :3])

    mask = None
    if mask_path is not None:
        mask = read_png(mask_path, size)
        if mask.ndim != 2:
            raise ClaspError(f"mask image must be single-channel labels, got {_describe(mask)}", mask_path)
        mask = mask.astype(np.uint16)
    return depth, rgb, mask
