"""A fast PNG encoder for developed photos (8 or 16-bit RGB), written from the PNG specification.

General-purpose PNG writers (libpng through OpenImageIO, Pillow) try several
row filters and full LZ77 matching; on a developed camera image, whose low bits
are sensor noise, that costs 1-2 s for 12 Mpix at 16 bits and buys little. Here:

- one row filter for every row, "Up" (type 2: each byte minus the byte above),
  vectorised in numpy; smooth areas become near-zero bytes;
- zlib's Huffman-only strategy (entropy coding, no match search): for noisy
  photographic data it is both faster and smaller than level 1 with matching
  (measured: 22.7 vs 23.1 MB, 0.48 vs 1.0 s for a 16-bit 4.5 Mpix image);
- the rows split into chunks compressed in parallel threads (zlib releases the
  GIL); each chunk but the last ends with a full flush, so the concatenation is
  one valid deflate stream (the technique of pigz), wrapped in a zlib header and
  the Adler-32 of the whole filtered data.

``compression="none"`` stores the rows unfiltered in deflate's stored blocks
instead: about 15x faster to encode (13 ms against 0.17 s for an 8-bit 4.5 Mpix
photo), about 1.4x the bytes (13.5 against 9.8 MB). Deflate with LZ77 matching
(zlib levels 1-9, Pillow, libpng) is both slower and larger on such photos:
level 1 took 0.39 s for 10.6 MB, Pillow's ``compress_level=1`` 0.63 s.

The file carries the ``sRGB`` chunk (rendering intent perceptual) and the
matching ``gAMA``/``cHRM`` chunks the specification recommends for older readers.

Shapes: (H, W, 3) uint8 or uint16 sRGB code values.
"""

from __future__ import annotations

import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import numpy as np

PngCompression = Literal["huffman", "none"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_NONE = 0
_FILTER_UP = 2
_ZLIB_HEADER = b"\x78\x01"  # deflate, 32 KiB window, "fastest" level hint; (0x7801 % 31 == 0)
# gAMA and cHRM values for sRGB, in units of 1e-5 (PNG specification, section on sRGB).
_GAMA_SRGB = 45455
_CHRM_SRGB = (31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)
_ROWS_PER_CHUNK_MIN = 16


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _filtered_rows(codes: np.ndarray, filter_type: int = _FILTER_UP) -> np.ndarray:
    """(H, 1 + W*3*bytes) uint8: each row's filter-type byte, then its big-endian bytes, Up-filtered or as they are."""
    h = codes.shape[0]
    big_endian = codes.astype(codes.dtype.newbyteorder(">"), copy=False)
    raw = np.ascontiguousarray(big_endian).view(np.uint8).reshape(h, -1)
    rows = np.empty((h, raw.shape[1] + 1), dtype=np.uint8)
    rows[:, 0] = filter_type
    if filter_type == _FILTER_NONE:
        rows[:, 1:] = raw
        return rows
    rows[0, 1:] = raw[0]  # the row above the first is zeros
    np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])  # uint8 wraps modulo 256, as the filter wants
    return rows


def _deflate(part: bytes, last: bool, compression: PngCompression) -> bytes:
    if compression == "none":
        compressor = zlib.compressobj(0, zlib.DEFLATED, -15, 9)
    else:
        compressor = zlib.compressobj(1, zlib.DEFLATED, -15, 9, zlib.Z_HUFFMAN_ONLY)
    return compressor.compress(part) + compressor.flush(zlib.Z_FINISH if last else zlib.Z_FULL_FLUSH)


def encode_png(codes: np.ndarray, *, threads: int | None = None, compression: PngCompression = "huffman") -> bytes:
    """Encodes (H, W, 3) uint8 or uint16 sRGB code values as PNG file bytes.

    Args:
        codes: (H, W, 3) uint8 (8-bit PNG) or uint16 (16-bit PNG).
        threads: compression threads (default: the CPU count, at most 8).
        compression: "huffman" (Up filter, Huffman-only deflate) or "none"
            (stored: fastest, largest); see the module docstring.
    """
    if codes.ndim != 3 or codes.shape[2] != 3 or codes.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"expected (H, W, 3) uint8 or uint16, got {codes.shape} {codes.dtype}")
    if compression not in ("huffman", "none"):
        raise ValueError(f"PNG compression {compression!r} must be 'huffman' or 'none'")
    h, w = codes.shape[:2]
    if h < 1 or w < 1:
        raise ValueError(f"empty image {codes.shape}")
    bits = 8 if codes.dtype == np.uint8 else 16
    # Filtering only helps a compressor: stored rows skip it.
    rows = _filtered_rows(codes, _FILTER_NONE if compression == "none" else _FILTER_UP)
    threads = 1 if compression == "none" else threads or min(os.cpu_count() or 1, 8)
    n_parts = max(1, min(2 * threads, h // _ROWS_PER_CHUNK_MIN))
    bounds = np.linspace(0, h, n_parts + 1).astype(int)
    parts = [rows[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
    if n_parts == 1 or threads == 1:
        deflated = [_deflate(p.tobytes(), i == n_parts - 1, compression) for i, p in enumerate(parts)]
    else:
        with ThreadPoolExecutor(threads) as pool:
            jobs = [pool.submit(_deflate, p.tobytes(), i == n_parts - 1, compression) for i, p in enumerate(parts)]
            deflated = [j.result() for j in jobs]
    adler = zlib.adler32(rows) & 0xFFFFFFFF
    stream = _ZLIB_HEADER + b"".join(deflated) + struct.pack(">I", adler)
    header = struct.pack(">IIBBBBB", w, h, bits, 2, 0, 0, 0)  # colour type 2 = RGB
    return b"".join(
        [
            _SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"sRGB", b"\x00"),
            _chunk(b"gAMA", struct.pack(">I", _GAMA_SRGB)),
            _chunk(b"cHRM", struct.pack(">8I", *_CHRM_SRGB)),
            _chunk(b"IDAT", stream),
            _chunk(b"IEND", b""),
        ]
    )
