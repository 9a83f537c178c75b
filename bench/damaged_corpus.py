"""A corpus of damaged inputs, and a harness that runs rawnerf's entry points over it.

Camera files arrive damaged in every way a disk, a card reader, a transfer or a
careless tool can manage: cut short, bits flipped, tags lost or overwritten,
renamed to the wrong extension, emptied, replaced by links or pipes. rawnerf's
promise for all of them is the same: one line naming the file and what is wrong, a
non-zero exit (a folder ingest skips the file with a warning), no hang, no crash,
nothing half-written. This module makes the promise measurable.

**Corpus** (:func:`build_corpus`, deterministic for a seed): small Bayer DNGs
(64x48 and 62x46, written by :func:`rawnerf.rawio.write_dng`) and small EXRs are the
sources; every case derives one damaged file from them by plain byte surgery on the
TIFF structure (classic little-endian TIFF: an 8-byte header, IFDs of 12-byte
entries ``code, type, count, value-or-offset``) or the EXR header. Categories:

============================  ==========================================================
``truncated-dng``             cut at many offsets: header, IFD, tag values, pixels, EXIF
``truncated-arw``             the shared 18 MB Sony ARW cut at a few offsets (when given)
``zeroed-pixels``             the mosaic's bytes zero from 0, 50 or 90 % of them on, and the ARW
                              zero from half or 90 % of it on (a container that declares pixel
                              data it does not hold: LibRaw zero-fills it)
``bitflip-ifd``               one bit flipped in the header, IFD0, its values or the EXIF IFD
``bitflip-pixels``            one bit flipped in the mosaic: harmless, must still develop
``removed-tag``               one IFD0 entry removed (required ones must be refused)
``garbage-tag``               CFA pattern, levels, ActiveArea, dimensions, BitsPerSample,
                              strips, matrices, types, counts, offsets, IFD loops
``wrong-extension``           JPEG, PNG, text, random bytes, EXR ... named as raws and back
``empty``                     zero-byte files and header-only stubs
``huge-dimensions``           absurd declared sizes (refused before allocating), a sparse
                              file beyond the size limit
``jpeg-xl``                   Compression 52546, which the bundled LibRaw cannot decode
``linear-raw``                PhotometricInterpretation LinearRaw (already demosaiced)
``exr-nonfinite``             NaN and Inf pixels, half and float, 1/3/4 channels
``exr-truncated``             EXRs cut short
``exr-bitflip``               one bit flipped in an EXR header or its pixel data
``symlink``                   loops, dangling links, links to a folder or a device
``unreadable``                chmod 000 (where that blocks reads: not as root), folders,
                              FIFOs and a socket named as raws or EXRs
============================  ==========================================================

plus ``control``: the undamaged sources, which must develop and ingest.

Each :class:`Case` says what outcome is right: ``"error"`` (the damage is fatal),
``"success"`` (harmless damage: the output must be complete and valid) or
``"either"`` (the damage may or may not matter, e.g. a flipped bit in a colour
matrix: a clean error or a complete, valid output are both right), and optionally
words one of which the error's reason must contain.

**Harness**: every case goes through two library entry points (:func:`run_cases`),
in worker *processes* (fresh interpreters talking JSON lines over pipes, memory
capped, a timeout per run) so that a segfault in LibRaw is counted as a crash and a
loop as a hang (the worker is killed and replaced) instead of killing the caller:

- ``develop``: what ``rawnerf-develop FILE -o OUT.png`` runs (plan, load, develop,
  write);
- ``ingest``: :func:`rawnerf.dataset.ingest.ingest` of the case's folder (the file
  and a ``transforms.json`` that poses it): a capture of that one file.

The real command lines run as subprocesses on a stratified sample
(:func:`run_cli_cases`: exit status, exactly one ``error:`` line naming the file, no
traceback, nothing left in the output folder), and one folder ingest holds many
damaged files and three good ones (:func:`run_folder_ingest`, by the library or by
``rawnerf-ingest``): the good ones must be ingested, each damaged one skipped with
exactly one warning.

Each outcome is classified (:func:`verdict_of`): clean error, harmless success,
crash, uncaught exception, hang, partial output, plus the stricter failures
out of memory (something allocated for a declared size, under the worker's memory
cap), unnamed error (the message does not name the file, or is not one line), wrong
reason, wrong success (a fatal damage went unnoticed), refused (a harmless one was
refused), bad output and modified input. Whatever the libraries print while a
worker runs lands in its log (:func:`worker_output`): a command line would show it
as stray lines, so it must stay empty.

Run ``python -m bench.damaged_corpus --worker`` only through the harness.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import selectors
import shutil
import stat
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

SEED = 20240917
Expect = Literal["error", "success", "either"]

#: Outcome verdicts; the first two are the right ones.
CLEAN_ERROR = "clean error"
HARMLESS_SUCCESS = "harmless success"
FAILURES = (
    "crash",
    "uncaught",
    "hang",
    "partial output",
    "out of memory",
    "unnamed error",
    "wrong reason",
    "wrong success",
    "refused",
    "bad output",
    "modified input",
)
VERDICTS = (CLEAN_ERROR, HARMLESS_SUCCESS, *FAILURES)

#: Address space of a harness worker: an attempt to allocate for a huge declared
#: size fails loudly (MemoryError, verdict "out of memory" or "uncaught") instead
#: of swapping. The corpus's files are tiny; the largest, a cut ARW, needs ~200 MiB.
WORKER_MEMORY_BYTES = 3 << 30


@dataclasses.dataclass(frozen=True)
class Case:
    """One damaged input.

    Attributes:
        index: position in the corpus.
        category: one of the categories of the module docstring ("control" for the
            undamaged sources).
        detail: what was done, e.g. "cut at byte 1234 of 7298".
        path: the damaged file (or link, folder, FIFO) to develop.
        folder: its capture folder for ingest (the file, companions such as a
            link's target, and a ``transforms.json`` posing it).
        expect: "error", "success" or "either" (see the module docstring).
        reason_words: when non-empty, an error's reason must contain one of them
            (case-insensitive).
        ingest_names: what an ingest error must name: the file, or the folder when
            the file's suffix is not one ingest looks at.
    """

    index: int
    category: str
    detail: str
    path: str
    folder: str
    expect: Expect
    reason_words: tuple[str, ...] = ()
    ingest_names: str = ""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Corpus:
    """The built corpus: cases, where it lies, and notes (e.g. how unreadable files were made)."""

    root: Path
    cases: tuple[Case, ...]
    notes: tuple[str, ...]
    digest: str  # sha256 over every case's kind and bytes: equal for equal seeds

    def damaged(self) -> tuple[Case, ...]:
        return tuple(c for c in self.cases if c.category != "control")

    def categories(self) -> list[str]:
        return list(dict.fromkeys(c.category for c in self.cases))


# ----- TIFF byte surgery (classic little-endian TIFF, as write_dng writes) ---------------------------

_TYPE_SIZE = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8, 13: 4, 16: 8}
#: struct code of one component; rationals (5, 10) have two components per value.
_TYPE_CODE = {1: "B", 2: "B", 3: "H", 4: "I", 5: "I", 6: "b", 7: "B", 8: "h", 9: "i", 10: "i", 11: "f", 12: "d", 13: "I", 16: "Q"}
BYTE, ASCII, SHORT, LONG, RATIONAL, SLONG, SRATIONAL, DOUBLE = 1, 2, 3, 4, 5, 9, 10, 12


@dataclasses.dataclass(frozen=True)
class Entry:
    """One 12-byte IFD entry at byte ``at``."""

    code: int
    type: int
    count: int
    at: int

    @property
    def nbytes(self) -> int:
        return self.count * _TYPE_SIZE.get(self.type, 1)

    def value_at(self, data: bytes) -> int:
        """Offset of the value: inside the entry when it fits in 4 bytes, else where the entry points."""
        if self.nbytes <= 4:
            return self.at + 8
        return struct.unpack_from("<I", data, self.at + 8)[0]


def ifd0_at(data: bytes) -> int:
    return struct.unpack_from("<I", data, 4)[0]


def ifd_entries(data: bytes, ifd: int) -> list[Entry]:
    n = struct.unpack_from("<H", data, ifd)[0]
    out = []
    for k in range(n):
        at = ifd + 2 + 12 * k
        code, typ, count = struct.unpack_from("<HHI", data, at)
        out.append(Entry(code, typ, count, at))
    return out


def ifd_end(data: bytes, ifd: int) -> int:
    """One past the IFD's next-IFD pointer."""
    return ifd + 2 + 12 * struct.unpack_from("<H", data, ifd)[0] + 4


def entry_of(data: bytes, code: int, ifd: int | None = None) -> Entry:
    ifd = ifd0_at(data) if ifd is None else ifd
    for e in ifd_entries(data, ifd):
        if e.code == code:
            return e
    raise KeyError(code)


def _pack(typ: int, values: Sequence[float]) -> bytes:
    return struct.pack("<" + _TYPE_CODE[typ] * len(values), *values)


def _count_of(typ: int, values: Sequence[float]) -> int:
    return len(values) // 2 if typ in (RATIONAL, SRATIONAL) else len(values)


def _append(data: bytes, blob: bytes) -> tuple[bytes, int]:
    """``data`` with ``blob`` appended at an even offset; returns the new bytes and the offset."""
    pad = b"\x00" if len(data) % 2 else b""
    at = len(data) + len(pad)
    return data + pad + blob, at


def with_value(data: bytes, code: int, typ: int, values: Sequence[float], ifd: int | None = None) -> bytes:
    """``data`` with the entry ``code`` set to ``values`` of TIFF type ``typ`` (out-of-line values appended)."""
    blob = _pack(typ, values)
    count = _count_of(typ, values)
    if len(blob) <= 4:
        field = blob.ljust(4, b"\x00")
    else:
        data, at = _append(data, blob)
        field = struct.pack("<I", at)
    return with_entry_fields(data, code, typ=typ, count=count, field=field, ifd=ifd)


def with_entry_fields(
    data: bytes, code: int, *, typ: int | None = None, count: int | None = None, field: bytes | None = None,
    ifd: int | None = None,
) -> bytes:  # fmt: skip
    """``data`` with the raw type, count or 4-byte value field of entry ``code`` overwritten."""
    e = entry_of(data, code, ifd)
    out = bytearray(data)
    struct.pack_into("<HHI", out, e.at, code, e.type if typ is None else typ, e.count if count is None else count)
    if field is not None:
        out[e.at + 8 : e.at + 12] = field
    return bytes(out)


def without_tag(data: bytes, code: int) -> bytes:
    """``data`` with entry ``code`` removed from IFD0 (later entries and the next pointer move up)."""
    ifd = ifd0_at(data)
    entries = ifd_entries(data, ifd)
    keep = [e for e in entries if e.code != code]
    out = bytearray(data)
    struct.pack_into("<H", out, ifd, len(keep))
    for k, e in enumerate(keep):
        out[ifd + 2 + 12 * k : ifd + 14 + 12 * k] = data[e.at : e.at + 12]
    next_at = ifd + 2 + 12 * len(entries)
    out[ifd + 2 + 12 * len(keep) : ifd + 6 + 12 * len(keep)] = data[next_at : next_at + 4]
    return bytes(out)


def with_new_tag(data: bytes, code: int, typ: int, values: Sequence[float]) -> bytes:
    """``data`` with a tag added to IFD0: the IFD is rewritten at the end of the file, the header repointed."""
    ifd = ifd0_at(data)
    entries = ifd_entries(data, ifd)
    blob = _pack(typ, values)
    if len(blob) > 4:
        data, at = _append(data, blob)
        field = struct.pack("<I", at)
    else:
        field = blob.ljust(4, b"\x00")
    rows = [data[e.at : e.at + 12] for e in entries]
    rows.append(struct.pack("<HHI", code, typ, _count_of(typ, values)) + field)
    rows.sort(key=lambda r: struct.unpack_from("<H", r)[0])
    next_ptr = data[ifd + 2 + 12 * len(entries) : ifd + 6 + 12 * len(entries)]
    data, new_ifd = _append(data, struct.pack("<H", len(rows)) + b"".join(rows) + next_ptr)
    out = bytearray(data)
    struct.pack_into("<I", out, 4, new_ifd)
    return bytes(out)


def with_bit_flipped(data: bytes, bit: int) -> bytes:
    out = bytearray(data)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


@dataclasses.dataclass(frozen=True)
class DngLayout:
    """Byte ranges of a DNG written by write_dng: [start, end) of each part."""

    ifd0: tuple[int, int]
    values: tuple[int, int]  # IFD0's out-of-line tag values
    pixels: tuple[int, int]
    exif: tuple[int, int]

    @classmethod
    def of(cls, data: bytes) -> DngLayout:
        ifd = ifd0_at(data)
        strip = entry_of(data, 273)
        start = struct.unpack_from("<I", data, strip.value_at(data))[0]
        nbytes = struct.unpack_from("<I", data, entry_of(data, 279).value_at(data))[0]
        exif = struct.unpack_from("<I", data, entry_of(data, 34665).at + 8)[0]
        return cls((ifd, ifd_end(data, ifd)), (ifd_end(data, ifd), start), (start, start + nbytes), (exif, len(data)))


def exr_header_end(data: bytes) -> int:
    """One past the EXR header's terminating null (magic, version, attributes)."""
    i = 8
    while True:
        j = data.index(b"\x00", i)
        if j == i:
            return j + 1
        k = data.index(b"\x00", j + 1)
        size = struct.unpack_from("<i", data, k + 1)[0]
        i = k + 5 + size


def exr_attribute_at(data: bytes, name: bytes) -> int:
    """Offset of the value of EXR header attribute ``name``."""
    i = 8
    while True:
        j = data.index(b"\x00", i)
        if j == i:
            raise KeyError(name)
        k = data.index(b"\x00", j + 1)
        size = struct.unpack_from("<i", data, k + 1)[0]
        if data[i:j] == name:
            return k + 5
        i = k + 5 + size


# ----- sources ------------------------------------------------------------------------------------


def _mosaic(shape: tuple[int, int], black: float, white: float, rng: np.random.Generator, hot: bool) -> np.ndarray:
    """A smooth gradient with noise (and a saturated patch when ``hot``), uint16 DN."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    signal = 0.05 + 0.5 * (xx / w) * (0.5 + yy / h)
    dn = black + signal * (white - black) + rng.normal(0.0, 20.0, size=shape)
    if hot:
        dn[4:12, 6:18] = white + 50.0
    return np.clip(np.round(dn), 0, 65535).astype(np.uint16)


def _write_source_dngs(folder: Path, rng: np.random.Generator) -> dict[str, Path]:
    from rawnerf.rawio import Metadata, RawImage, write_dng

    cm_a = np.array([[0.9, -0.2, -0.05], [-0.5, 1.3, 0.25], [-0.1, 0.17, 0.65]], np.float32)
    cm_d65 = np.array([[0.7, -0.1, -0.05], [-0.4, 1.2, 0.2], [-0.05, 0.2, 0.7]], np.float32)
    full = Metadata(
        make="Acme", model="Damage 1", unique_camera_model="Acme Damage 1", exposure_time_s=1 / 125, iso=800.0,
        f_number=2.8, focal_length_mm=35.0, baseline_exposure=0.25, as_shot_neutral=np.array([0.5, 1.0, 0.7], np.float32),
        color_matrix_1=cm_a, color_matrix_2=cm_d65, calibration_illuminant_1=17, calibration_illuminant_2=21,
        forward_matrix_1=np.array([[0.6, 0.3, 0.1], [0.25, 0.7, 0.05], [0.0, 0.1, 0.72]], np.float32),
        noise_profile=((2.5e-4, 1.5e-7),),
    )  # fmt: skip
    minimal = Metadata(
        make="Acme", model="Damage 2", unique_camera_model="Acme Damage 2", exposure_time_s=1 / 30, iso=100.0,
        as_shot_neutral=np.array([0.45, 1.0, 0.6], np.float32), color_matrix_1=cm_d65, calibration_illuminant_1=21,
    )  # fmt: skip
    specs = {
        # name: (active shape, pattern, blacks, white, margins, metadata, hot patch)
        "a": ((48, 64), "RGGB", [[500, 510], [520, 530]], 16000.0, (2, 2, 0, 0), full, False),
        "b": ((48, 64), "BGGR", [[256, 256], [256, 256]], 4095.0, (0, 0, 0, 0), minimal, False),
        "c": ((46, 62), "GRBG", [[600, 600], [610, 610]], 15000.0, (1, 3, 1, 1), full, False),
        "d": ((48, 64), "GBRG", [[128, 128], [128, 128]], 16383.0, (0, 0, 0, 0),
              dataclasses.replace(minimal, orientation=6), True),
    }  # fmt: skip
    out = {}
    for name, (shape, pattern, blacks, white, margins, meta, hot) in specs.items():
        black = np.asarray(blacks, np.float32)
        cfa = _mosaic(shape, float(black.mean()), white, rng, hot)
        raw = RawImage(cfa=cfa, cfa_pattern=pattern, black_level=black, white_level=white, metadata=meta)
        out[name] = folder / f"source-{name}.dng"
        write_dng(out[name], raw, margins=margins)
    return out


def write_exr_bytes(path: Path, pixels: np.ndarray, pixel_type: str = "half") -> None:
    """Writes (H, W, C) pixels to an EXR as they are (NaN and Inf included), deterministically."""
    import OpenImageIO as oiio

    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, pixel_type)
    spec.channelnames = {1: ("Y",), 2: ("R", "G"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[c]
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "2024:01:01 00:00:00")  # else OpenImageIO stamps the time of writing
    spec.attribute("ExposureTime", 0.01)
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise RuntimeError(f"{path}: {oiio.geterror()}")
    out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    out.close()


def _exr_pixels(shape: tuple[int, int, int], rng: np.random.Generator) -> np.ndarray:
    h, w, c = shape
    base = np.linspace(0.01, 2.0, h * w, dtype=np.float32).reshape(h, w, 1)
    return (base * (0.8 + 0.4 * rng.random((h, w, c), dtype=np.float32))).astype(np.float32)


# ----- the corpus -----------------------------------------------------------------------------------


@dataclasses.dataclass
class _Builder:
    """Collects cases while the corpus is written (private to :func:`build_corpus`)."""

    root: Path
    cases: list[Case] = dataclasses.field(default_factory=list)

    def folder(self) -> Path:
        f = self.root / "cases" / f"{len(self.cases):04d}"
        f.mkdir(parents=True)
        return f

    def name(self, category: str, suffix: str) -> str:
        return f"{len(self.cases):04d}-{category}{suffix}"

    def add(
        self, category: str, detail: str, suffix: str, data: bytes | None, expect: Expect,
        words: Sequence[str] = (), make: Callable[[Path, Path], None] | None = None, ingest_names: str = "",
    ) -> None:  # fmt: skip
        """Writes ``data`` (or calls ``make(folder, path)``) as a new case's file."""
        folder = self.folder()
        path = folder / self.name(category, suffix)
        if make is not None:
            make(folder, path)
        else:
            assert data is not None
            path.write_bytes(data)
        _write_pose_file(folder, path.name)
        self.cases.append(
            Case(len(self.cases), category, detail, str(path), str(folder), expect, tuple(words),
                 ingest_names or str(path))  # fmt: skip
        )


def _write_pose_file(folder: Path, name: str) -> None:
    """A transforms.json posing ``name`` (an identity camera), so a harmless case can ingest completely."""
    pose = {
        "camera_model": "PINHOLE", "fl_x": 40.0, "fl_y": 40.0, "cx": 16.0, "cy": 12.0, "w": 32, "h": 24,
        "frames": [{"file_path": name, "transform_matrix": np.eye(4).tolist()}],
    }  # fmt: skip
    (folder / "transforms.json").write_text(json.dumps(pose))


TRUNCATED = ("damaged", "truncated", "not a raw", "empty", "ends at", "cannot read")
NOT_RAW = ("not a raw", "not a camera raw", "unknown", "unsupported", "damaged", "not an openexr", "not a readable")
DIMENSIONS = ("dimension", "limit", "pixels", "too large", "size")


def _truncations(b: _Builder, data: bytes, name: str, offsets: Iterable[int], layout: DngLayout) -> None:
    for off in sorted(set(offsets)):
        if not 0 < off < len(data):
            continue
        # Cut after the pixels the file is still complete but for EXIF: it may develop.
        harmless = off >= layout.pixels[1]
        b.add("truncated-dng", f"source {name} cut at byte {off} of {len(data)}", ".dng", data[:off],
              "either" if harmless else "error", () if harmless else TRUNCATED)  # fmt: skip


def _bitflips(b: _Builder, category: str, data: bytes, name: str, lo: int, hi: int, n: int, rng: np.random.Generator,
              expect: Expect, suffix: str = ".dng") -> None:  # fmt: skip
    bits = sorted(set(int(v) for v in rng.integers(8 * lo, 8 * hi, size=n)))
    for bit in bits:
        b.add(category, f"source {name}: bit {bit % 8} of byte {bit // 8} flipped", suffix, with_bit_flipped(data, bit), expect)


# Removing each IFD0 tag of source a: "error" where the tag is required and has no
# usable default, "either" where the DNG spec gives a default or the tag is optional.
_REMOVED = {
    254: ("NewSubfileType", "either"), 256: ("ImageWidth", "error"), 257: ("ImageLength", "error"),
    258: ("BitsPerSample", "error"), 259: ("Compression", "either"), 262: ("PhotometricInterpretation", "error"),
    271: ("Make", "either"), 272: ("Model", "either"), 273: ("StripOffsets", "error"), 274: ("Orientation", "either"),
    277: ("SamplesPerPixel", "either"), 278: ("RowsPerStrip", "either"), 279: ("StripByteCounts", "error"),
    282: ("XResolution", "either"), 305: ("Software", "either"), 33421: ("CFARepeatPatternDim", "either"),
    33422: ("CFAPattern", "error"), 34665: ("ExifIFD", "either"), 50706: ("DNGVersion", "either"),
    50707: ("DNGBackwardVersion", "either"), 50708: ("UniqueCameraModel", "either"), 50710: ("CFAPlaneColor", "either"),
    50711: ("CFALayout", "either"), 50713: ("BlackLevelRepeatDim", "error"), 50714: ("BlackLevel", "either"),
    50717: ("WhiteLevel", "either"), 50721: ("ColorMatrix1", "either"), 50722: ("ColorMatrix2", "either"),
    50728: ("AsShotNeutral", "either"), 50730: ("BaselineExposure", "either"), 50778: ("CalibrationIlluminant1", "either"),
    50829: ("ActiveArea", "either"), 50964: ("ForwardMatrix1", "either"), 51041: ("NoiseProfile", "either"),
}  # fmt: skip


def _garbage_values(data: bytes, layout: DngLayout) -> list[tuple[str, int, int, list[float], Expect, tuple[str, ...]]]:
    """(description, tag, type, values, expect, reason words) of garbage written into source a's tags."""
    eof = len(data)
    px0, px1 = layout.pixels
    n_px = px1 - px0
    big = 0xFFFFFFFF
    cfa = ("cfa", "bayer", "pattern")
    level = ("black", "white", "level")
    dims = ("dimension", "width", "length", "size", "strip", "bits", "limit", "pixels", "damaged")
    strips = ("strip", "truncated", "ends at", "bytes", "header", "damaged")
    return [
        ("CFAPattern 3,3,3,3", 33422, BYTE, [3, 3, 3, 3], "error", cfa),
        ("CFAPattern 0,0,0,0 (all red)", 33422, BYTE, [0, 0, 0, 0], "error", cfa),
        ("CFAPattern 0,1,1,1 (no blue)", 33422, BYTE, [0, 1, 1, 1], "error", cfa),
        ("CFAPattern 9,9,9,9", 33422, BYTE, [9, 9, 9, 9], "error", cfa),
        ("CFAPattern with 3 values", 33422, BYTE, [0, 1, 2], "error", cfa),
        ("CFAPattern with 5 values", 33422, BYTE, [0, 1, 1, 2, 0], "error", cfa),
        ("CFAPattern 1,0,2,1 (another Bayer phase)", 33422, BYTE, [1, 0, 2, 1], "either", ()),
        ("CFARepeatPatternDim 6x6", 33421, SHORT, [6, 6], "error", cfa),
        ("CFARepeatPatternDim 0x0", 33421, SHORT, [0, 0], "error", cfa),
        ("CFARepeatPatternDim 1x1", 33421, SHORT, [1, 1], "error", cfa),
        ("CFARepeatPatternDim 65535x65535", 33421, SHORT, [65535, 65535], "error", cfa),
        ("CFARepeatPatternDim with 1 value", 33421, SHORT, [2], "error", cfa),
        ("BlackLevel 0/0 (NaN)", 50714, RATIONAL, [0, 0] * 4, "error", level),
        ("BlackLevel above white", 50714, RATIONAL, [20000, 1] * 4, "error", level),
        ("BlackLevel equal to white", 50714, RATIONAL, [16000, 1] * 4, "error", level),
        ("BlackLevel 2^32-1", 50714, LONG, [big] * 4, "error", level),
        ("BlackLevel negative (SRATIONAL)", 50714, SRATIONAL, [-100, 1] * 4, "error", level),
        ("BlackLevel with 1 value for a 2x2 repeat", 50714, RATIONAL, [500, 1], "error", level),
        ("BlackLevel with 3 values", 50714, RATIONAL, [500, 1] * 3, "error", level),
        ("BlackLevel 1 (plausible)", 50714, RATIONAL, [1, 1] * 4, "either", ()),
        ("BlackLevel as DOUBLE NaN", 50714, DOUBLE, [float("nan")] * 4, "error", level),
        ("BlackLevelRepeatDim 3x3", 50713, SHORT, [3, 3], "error", level),
        ("BlackLevelRepeatDim 0x0", 50713, SHORT, [0, 0], "error", level),
        ("BlackLevelRepeatDim 1x1 with 4 values", 50713, SHORT, [1, 1], "error", level),
        ("BlackLevelRepeatDim 65535x65535", 50713, SHORT, [65535, 65535], "error", level),
        ("WhiteLevel 0", 50717, LONG, [0], "error", level),
        ("WhiteLevel 1", 50717, LONG, [1], "error", level),
        ("WhiteLevel 500 (below black)", 50717, LONG, [500], "error", level),
        ("WhiteLevel 2^32-1", 50717, LONG, [big], "error", level),
        ("WhiteLevel 65535 (plausible)", 50717, LONG, [65535], "either", ()),
        ("WhiteLevel 4095 (plausible)", 50717, SHORT, [4095], "either", ()),
        ("WhiteLevel with no value", 50717, LONG, [], "error", level),
        ("ActiveArea 0,0,0,0", 50829, LONG, [0, 0, 0, 0], "error", ("activearea",)),
        ("ActiveArea beyond the image", 50829, LONG, [2, 2, 60, 70], "error", ("activearea",)),
        ("ActiveArea inverted", 50829, LONG, [50, 66, 2, 2], "error", ("activearea",)),
        ("ActiveArea 2^32-1", 50829, LONG, [big] * 4, "error", ("activearea", "dimension", "limit")),
        ("ActiveArea with 2 values", 50829, LONG, [2, 2], "error", ("activearea",)),
        ("ActiveArea odd origin 1,1,49,65", 50829, LONG, [1, 1, 49, 65], "either", ()),
        ("ActiveArea 2x2 pixels", 50829, LONG, [2, 2, 4, 4], "either", ()),
        ("ImageWidth 0", 256, LONG, [0], "error", dims),
        ("ImageWidth 1", 256, LONG, [1], "error", dims),
        ("ImageWidth 65 (one too few)", 256, LONG, [65], "error", dims),
        ("ImageWidth 64", 256, LONG, [64], "error", dims),
        ("ImageWidth 67 (one too many)", 256, LONG, [67], "error", dims),
        ("ImageLength 0", 257, LONG, [0], "error", dims),
        ("ImageLength 49 (one row short)", 257, LONG, [49], "error", dims),
        ("ImageLength 51 (one row more)", 257, LONG, [51], "error", dims),
        ("ImageLength 2^16-1", 257, LONG, [65535], "error", dims),
        ("BitsPerSample 0", 258, SHORT, [0], "error", ("bits",)),
        ("BitsPerSample 1", 258, SHORT, [1], "error", ("bits",)),
        ("BitsPerSample 8", 258, SHORT, [8], "error", ("bits", "strip", "bytes")),
        ("BitsPerSample 12", 258, SHORT, [12], "error", ("bits", "strip", "bytes")),
        ("BitsPerSample 14", 258, SHORT, [14], "error", ("bits", "strip", "bytes")),
        ("BitsPerSample 32", 258, SHORT, [32], "error", ("bits", "strip", "bytes")),
        ("BitsPerSample 65535", 258, SHORT, [65535], "error", ("bits",)),
        ("BitsPerSample with 2 values", 258, SHORT, [16, 16], "error", ("bits", "samples")),
        ("SamplesPerPixel 3", 277, SHORT, [3], "error", ("samples",)),
        ("SamplesPerPixel 0", 277, SHORT, [0], "error", ("samples",)),
        ("SamplesPerPixel 65535", 277, SHORT, [65535], "error", ("samples",)),
        ("Compression 7 (lossless JPEG) on raw bytes", 259, SHORT, [7], "error", ()),
        ("Compression 8 (deflate) on raw bytes", 259, SHORT, [8], "error", ()),
        ("Compression 6 (old JPEG)", 259, SHORT, [6], "error", ()),
        ("Compression 65535 (unknown)", 259, SHORT, [65535], "error", ()),
        ("PhotometricInterpretation 2 (RGB)", 262, SHORT, [2], "error", ("photometric", "bayer")),
        ("PhotometricInterpretation 1 (grey)", 262, SHORT, [1], "error", ("photometric", "bayer")),
        ("PhotometricInterpretation 65535", 262, SHORT, [65535], "error", ("photometric", "bayer")),
        ("StripOffsets 0 (into the header)", 273, LONG, [0], "error", strips),
        ("StripOffsets 8 (into IFD0)", 273, LONG, [8], "error", strips),
        ("StripOffsets beyond the end", 273, LONG, [eof + 100], "error", strips),
        ("StripOffsets 2^32-1", 273, LONG, [big], "error", strips),
        ("StripOffsets 100 bytes before the end", 273, LONG, [eof - 100], "error", strips),
        ("StripOffsets shifted by one pixel", 273, LONG, [px0 + 2], "either", ()),
        ("StripByteCounts 0", 279, LONG, [0], "error", strips),
        ("StripByteCounts 1", 279, LONG, [1], "error", strips),
        ("StripByteCounts half", 279, LONG, [n_px // 2], "error", strips),
        ("StripByteCounts double", 279, LONG, [2 * n_px], "error", strips),
        ("StripByteCounts 2^32-1", 279, LONG, [big], "error", strips),
        ("StripByteCounts one pad byte", 279, LONG, [n_px + 1], "either", ()),
        ("RowsPerStrip 0", 278, LONG, [0], "either", ()),
        ("RowsPerStrip 7", 278, LONG, [7], "either", ()),
        ("RowsPerStrip 2^32-1", 278, LONG, [big], "either", ()),
        ("Orientation 0", 274, SHORT, [0], "either", ()),
        ("Orientation 9", 274, SHORT, [9], "either", ()),
        ("Orientation 65535", 274, SHORT, [65535], "either", ()),
        ("ColorMatrix1 all zero", 50721, SRATIONAL, [0, 1] * 9, "either", ()),
        ("ColorMatrix1 0/0 (NaN)", 50721, SRATIONAL, [0, 0] * 9, "error", ("colormatrix", "matrix")),
        ("ColorMatrix1 with 8 values", 50721, SRATIONAL, [1, 1] * 8, "error", ("colormatrix", "matrix")),
        ("ColorMatrix1 3x4", 50721, SRATIONAL, [1, 1] * 12, "error", ("colormatrix", "matrix")),
        ("ColorMatrix1 all 2^31-1", 50721, SRATIONAL, [2**31 - 1, 1] * 9, "either", ()),
        ("AsShotNeutral zero", 50728, RATIONAL, [0, 1] * 3, "error", ("asshotneutral", "neutral")),
        ("AsShotNeutral 0/0 (NaN)", 50728, RATIONAL, [0, 0] * 3, "error", ("asshotneutral", "neutral")),
        ("AsShotNeutral with 2 values", 50728, RATIONAL, [1, 2] * 2, "error", ("asshotneutral", "neutral")),
        ("AsShotNeutral 1,1,1", 50728, RATIONAL, [1, 1] * 3, "either", ()),
        ("CalibrationIlluminant1 0", 50778, SHORT, [0], "either", ()),
        ("CalibrationIlluminant1 65535", 50778, SHORT, [65535], "either", ()),
        ("BaselineExposure 0/0 (NaN)", 50730, SRATIONAL, [0, 0], "error", ("baselineexposure",)),
        ("BaselineExposure +1000 EV", 50730, SRATIONAL, [1000, 1], "either", ()),
        ("BaselineExposure -2^31 EV", 50730, SRATIONAL, [-(2**31), 1], "either", ()),
        ("NoiseProfile NaN", 51041, DOUBLE, [float("nan")] * 2, "error", ("noiseprofile",)),
        ("NoiseProfile with 1 value", 51041, DOUBLE, [1e-4], "error", ("noiseprofile",)),
        ("NoiseProfile 1e308", 51041, DOUBLE, [1e308, 1e308], "either", ()),
        ("DNGVersion 0.0.0.0", 50706, BYTE, [0, 0, 0, 0], "either", ()),
        ("DNGVersion 9.9.9.9", 50706, BYTE, [9, 9, 9, 9], "either", ()),
    ]


def _raw_field_garbage(data: bytes) -> list[tuple[str, bytes, Expect, tuple[str, ...]]]:
    """Garbage in entry types, counts and pointers, and IFD loops (source a)."""
    ifd = ifd0_at(data)
    next_at = ifd_end(data, ifd) - 4
    eof = len(data)
    out = [
        ("ColorMatrix1 type 0 (invalid)", with_entry_fields(data, 50721, typ=0), "either", ()),
        ("ColorMatrix1 type 99 (invalid)", with_entry_fields(data, 50721, typ=99), "either", ()),
        ("BlackLevel type ASCII", with_entry_fields(data, 50714, typ=ASCII), "error", ("black", "level", "damaged")),
        ("ColorMatrix1 count 2^28", with_entry_fields(data, 50721, count=1 << 28), "either", ()),
        ("BlackLevel count 2^32-1", with_entry_fields(data, 50714, count=0xFFFFFFFF), "either", ()),
        ("StripOffsets count 2^30", with_entry_fields(data, 273, count=1 << 30), "error", ()),
        ("CFAPattern count 2^31", with_entry_fields(data, 33422, count=1 << 31), "error", ()),
        ("ColorMatrix1 values beyond the end", with_entry_fields(data, 50721, field=struct.pack("<I", eof + 4096)), "either", ()),
        ("BlackLevel values beyond the end", with_entry_fields(data, 50714, field=struct.pack("<I", 0x7FFFFFF0)), "either", ()),
        ("ActiveArea values beyond the end", with_entry_fields(data, 50829, field=struct.pack("<I", eof)), "either", ()),
        ("ExifIFD pointing at IFD0 (a loop)", with_entry_fields(data, 34665, field=struct.pack("<I", ifd)), "either", ()),
        ("ExifIFD beyond the end", with_entry_fields(data, 34665, field=struct.pack("<I", eof + 64)), "either", ()),
        ("ExifIFD at byte 0", with_entry_fields(data, 34665, field=struct.pack("<I", 0)), "either", ()),
        ("IFD0's next-IFD pointer at itself (a loop)", _patched(data, next_at, struct.pack("<I", ifd)), "either", ()),
        ("IFD0's next-IFD pointer beyond the end", _patched(data, next_at, struct.pack("<I", eof + 8)), "either", ()),
        ("IFD0 entry count 65535", _patched(data, ifd, struct.pack("<H", 65535)), "error", ()),
        ("IFD0 entry count 0", _patched(data, ifd, struct.pack("<H", 0)), "error", ()),
        ("header: IFD0 offset beyond the end", _patched(data, 4, struct.pack("<I", eof + 16)), "error", NOT_RAW),
        ("header: IFD0 offset 0", _patched(data, 4, struct.pack("<I", 0)), "error", NOT_RAW),
        ("header: big-endian mark on a little-endian file", _patched(data, 0, b"MM\x00*"), "error", ()),
        ("header: BigTIFF mark", _patched(data, 0, b"II+\x00"), "error", ()),
        ("SubIFDs pointing at IFD0 (a loop)", with_new_tag(data, 330, LONG, [ifd]), "either", ()),
        ("SubIFDs beyond the end", with_new_tag(data, 330, LONG, [eof + 1000]), "either", ()),
        ("two ActiveArea entries", with_new_tag(data, 50829, LONG, [0, 0, 10, 10]), "either", ()),
    ]
    return out  # type: ignore[return-value]


def _patched(data: bytes, at: int, blob: bytes) -> bytes:
    return data[:at] + blob + data[at + len(blob) :]


def _jpeg_bytes() -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((16, 24, 3), 90, np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def _png_bytes() -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((16, 24, 3), 90, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _rgb_tiff_bytes(folder: Path) -> bytes:
    import tifffile

    p = folder / "rgb.tif"
    tifffile.imwrite(p, np.full((16, 24, 3), 90, np.uint8), photometric="rgb", metadata=None)
    data = p.read_bytes()
    p.unlink()
    return data


def _linear_raw_dng_bytes(folder: Path) -> bytes:
    """A real LinearRaw DNG: (H, W, 3) demosaiced pixels, PhotometricInterpretation 34892."""
    import tifffile

    p = folder / "linear.dng"
    rgb = np.full((24, 32, 3), 3000, np.uint16)
    tifffile.imwrite(
        p, rgb, photometric=34892, subfiletype=0, metadata=None,
        extratags=[(50706, "B", 4, (1, 4, 0, 0), True), (50708, "s", 0, "Acme", True),
                   (50721, 10, 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1), True),
                   (50778, "H", 1, 21, True)],
    )  # fmt: skip
    data = p.read_bytes()
    p.unlink()
    return data


def _chmod_blocks_reads(folder: Path) -> bool:
    """Whether a chmod 000 file is unreadable here (not for root, or anyone with CAP_DAC_OVERRIDE)."""
    probe = folder / "chmod-probe"
    probe.write_bytes(b"x")
    probe.chmod(0)
    try:
        with open(probe, "rb"):
            return False
    except PermissionError:
        return True
    finally:
        probe.unlink()


def build_corpus(root: str | os.PathLike[str], *, arw: str | os.PathLike[str] | None = None, seed: int = SEED) -> Corpus:
    """Writes the corpus under ``root`` (which must be empty or absent) and describes it.

    Args:
        root: where the cases go (``root/cases/NNNN/``) and the sources (``root/sources``).
        arw: a real camera file to cut for ``truncated-arw`` (the shared Sony ARW); none: no such cases.
        seed: picks the bit flips and offsets; equal seeds give byte-identical corpora.
    """
    root = Path(root)
    (root / "sources").mkdir(parents=True)
    rng = np.random.default_rng(seed)
    b = _Builder(root)
    notes: list[str] = []
    sources = _write_source_dngs(root / "sources", rng)
    src = {k: p.read_bytes() for k, p in sources.items()}
    layouts = {k: DngLayout.of(v) for k, v in src.items()}
    exr_sources = {
        "half-rgb": (_exr_pixels((24, 32, 3), rng), "half"),
        "float-rgba": (_exr_pixels((24, 32, 4), rng), "float"),
        "float-y": (_exr_pixels((24, 32, 1), rng), "float"),
    }
    exr_bytes = {}
    for k, (px, pt) in exr_sources.items():
        p = root / "sources" / f"source-{k}.exr"
        write_exr_bytes(p, px, pt)
        exr_bytes[k] = p.read_bytes()

    # Controls: the undamaged sources must develop and ingest.
    for k, data in src.items():
        b.add("control", f"source {k}, undamaged", ".dng", data, "success")
    for k, data in exr_bytes.items():
        b.add("control", f"source {k}.exr, undamaged", ".exr", data, "success")

    # Truncations: densely through source a's header, IFD and tag values, then spread
    # through every source's pixels and EXIF IFD.
    a, la = src["a"], layouts["a"]
    _truncations(b, a, "a", range(1, la.pixels[0] + 6, 6), la)
    for k, data in src.items():
        lay = layouts[k]
        spread = np.linspace(lay.pixels[0], len(data) - 1, 18 if k == "a" else 14).astype(int).tolist()
        spread += [lay.pixels[1] - 1, lay.pixels[1], lay.exif[0] + 2]
        _truncations(b, data, k, spread, lay)
    # Pixel data that is there in size but zero from some point on: what LibRaw makes of pixel
    # data a container (RW2, ORF, ...) declares and does not hold. No container check sees it.
    for k, data in src.items():
        lo, hi = layouts[k].pixels
        for share in (0.0, 0.5, 0.9):
            at = lo + int(share * (hi - lo))
            b.add("zeroed-pixels", f"source {k}: pixel data zero from {100 * share:.0f} % of it on", ".dng",
                  data[:at] + bytes(hi - at) + data[hi:], "error", ("pixel data missing or cut short",))  # fmt: skip
    if arw is not None:
        arw_bytes = Path(arw).read_bytes()
        for off in (16, 4096, 262_144, len(arw_bytes) // 2):
            b.add("truncated-arw", f"{Path(arw).name} cut at byte {off} of {len(arw_bytes)}", ".arw",
                  arw_bytes[:off], "error", TRUNCATED)  # fmt: skip
        for share in (0.5, 0.9):  # whole size, zero from there on: no container check sees it
            at = int(share * len(arw_bytes))
            b.add("zeroed-pixels", f"{Path(arw).name}, zero from byte {at} of {len(arw_bytes)} on", ".arw",
                  arw_bytes[:at] + bytes(len(arw_bytes) - at), "error", ("pixel data missing or cut short",))  # fmt: skip
        del arw_bytes
    else:
        notes.append("no camera file given: no truncated-arw cases")

    # Bit flips: the TIFF structure of every source, the EXIF IFD, the pixels.
    for k, data in src.items():
        lay = layouts[k]
        _bitflips(b, "bitflip-ifd", data, k, 0, lay.pixels[0], 26, rng, "either")
        _bitflips(b, "bitflip-ifd", data, k, lay.exif[0], lay.exif[1], 5, rng, "either")
        _bitflips(b, "bitflip-pixels", data, k, lay.pixels[0], lay.pixels[1], 10, rng, "success")

    # Removed tags (every IFD0 tag of source a, the layout tags of source c).
    for code, (name, expect) in _REMOVED.items():
        b.add("removed-tag", f"source a without {name} ({code})", ".dng", without_tag(a, code), expect)
    for code in (33422, 50713, 50714, 50717, 50829, 258, 273, 279):
        name, expect = _REMOVED[code]
        b.add("removed-tag", f"source c without {name} ({code})", ".dng", without_tag(src["c"], code), expect)

    # Garbage tag values, types, counts, pointers.
    for desc, code, typ, values, expect, words in _garbage_values(a, la):
        b.add("garbage-tag", f"source a: {desc}", ".dng", with_value(a, code, typ, values), expect, words)
    for desc, data, expect, words in _raw_field_garbage(a):
        b.add("garbage-tag", f"source a: {desc}", ".dng", data, expect, words)

    # Wrong extensions.
    jpeg, png = _jpeg_bytes(), _png_bytes()
    text = b"Holiday photos, not a raw file.\n" * 40
    for desc, suffix, data, expect, words in [
        ("JPEG named .dng", ".dng", jpeg, "error", NOT_RAW),
        ("JPEG named .ARW", ".ARW", jpeg, "error", NOT_RAW),
        ("JPEG named .nef", ".nef", jpeg, "error", NOT_RAW),
        ("JPEG named .cr2", ".cr2", jpeg, "error", NOT_RAW),
        ("PNG named .dng", ".dng", png, "error", NOT_RAW),
        ("text named .dng", ".dng", text, "error", NOT_RAW),
        ("text named .raf", ".raf", text, "error", NOT_RAW),
        ("HTML named .arw", ".arw", b"<!doctype html><html><body>404 Not Found</body></html>\n", "error", NOT_RAW),
        ("PDF named .cr2", ".cr2", b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n1 0 obj <<>> endobj\ntrailer <<>>\n%%EOF\n", "error", NOT_RAW),
        ("zip named .dng", ".dng", b"PK\x03\x04" + bytes(rng.integers(0, 256, 600, dtype=np.uint8)), "error", NOT_RAW),
        ("random bytes named .dng (1)", ".dng", bytes(rng.integers(0, 256, 4096, dtype=np.uint8)), "error", NOT_RAW),
        ("random bytes named .dng (2)", ".dng", bytes(rng.integers(0, 256, 777, dtype=np.uint8)), "error", NOT_RAW),
        ("random bytes named .orf", ".orf", bytes(rng.integers(0, 256, 2048, dtype=np.uint8)), "error", NOT_RAW),
        ("random bytes named .exr", ".exr", bytes(rng.integers(0, 256, 2048, dtype=np.uint8)), "error", NOT_RAW),
        ("RGB TIFF named .dng", ".dng", _rgb_tiff_bytes(root), "error", NOT_RAW),
        ("EXR named .dng", ".dng", exr_bytes["half-rgb"], "error", NOT_RAW),
        ("EXR named .nef", ".nef", exr_bytes["float-rgba"], "error", NOT_RAW),
        ("DNG named .exr", ".exr", a, "error", ("not an openexr", "openexr", "exr")),
        ("JPEG named .exr", ".exr", jpeg, "error", ("not an openexr", "openexr", "exr")),
        ("DNG named .nef (content decides: harmless)", ".nef", a, "either", ()),
    ]:
        b.add("wrong-extension", desc, suffix, data, expect, words)
    for desc, suffix in (("DNG named .txt", ".txt"), ("DNG named .jpg", ".jpg")):
        # Ingest does not look at these suffixes: its error names the folder.
        folder_name = str(root / "cases" / f"{len(b.cases):04d}")
        b.add("wrong-extension", desc, suffix, a, "error", ("suffix", "not a camera raw", "no raw"), ingest_names=folder_name)

    # Empty files and stubs.
    for suffix in (".dng", ".ARW", ".nef", ".cr2", ".raf", ".exr", ".orf"):
        b.add("empty", f"zero bytes named {suffix}", suffix, b"", "error", ("empty",))
    for desc, data in [
        ("1 byte", b"I"),
        ("TIFF byte-order mark only", b"II"),
        ("TIFF magic only", b"II*\x00"),
        ("TIFF header, IFD0 offset 0", b"II*\x00\x00\x00\x00\x00"),
        ("TIFF header, IFD0 beyond the end", b"II*\x00\x00\x01\x00\x00"),
        ("TIFF header, IFD0 at 8, nothing there", b"II*\x00\x08\x00\x00\x00"),
        ("TIFF header and an IFD of 0 entries", b"II*\x00\x08\x00\x00\x00\x00\x00\x00\x00\x00\x00"),
        ("512 zero bytes", bytes(512)),
    ]:
        b.add("empty", desc, ".dng", data, "error", NOT_RAW + ("empty", "truncated"))
    b.add("empty", "EXR magic only", ".exr", b"v/1\x01", "error", ("exr", "damaged", "truncated"))
    b.add("empty", "EXR magic and version only", ".exr", b"v/1\x01\x02\x00\x00\x00", "error", ("exr", "damaged"))

    # Huge declared dimensions: refused before anything is allocated.
    for w, h in ((100_000, 100_000), (65_535, 65_535), (0xFFFFFFFF, 0xFFFFFFFF), (30_000, 20_000), (2, 250_000_000),
                 (250_000_000, 2), (70_000, 10)):  # fmt: skip
        data = with_value(with_value(a, 256, LONG, [w]), 257, LONG, [h])
        b.add("huge-dimensions", f"source a declaring {w}x{h}", ".dng", data, "error", DIMENSIONS)
    nodng = without_tag(with_value(with_value(a, 256, LONG, [60_000]), 257, LONG, [60_000]), 50706)
    b.add("huge-dimensions", "source a without DNGVersion declaring 60000x60000", ".dng", nodng, "error", DIMENSIONS + NOT_RAW)
    b.add("huge-dimensions", "source a: ActiveArea 0,0,2^31,2^31", ".dng",
          with_value(a, 50829, LONG, [0, 0, 2**31, 2**31]), "error", ("activearea", "dimension", "limit"))  # fmt: skip
    exr = exr_bytes["half-rgb"]
    window = exr_attribute_at(exr, b"dataWindow")
    for desc, box in (("99999x99999", (0, 0, 99_998, 99_998)), ("2^31-1 wide", (0, 0, 2**31 - 2, 23)),
                      ("inverted window", (31, 23, 0, 0)), ("-2^31..2^31-1", (-(2**31), -(2**31), 2**31 - 1, 2**31 - 1))):  # fmt: skip
        data = _patched(exr, window, struct.pack("<iiii", *box))
        b.add("huge-dimensions", f"EXR with dataWindow {desc}", ".exr", data, "error", DIMENSIONS + ("exr", "damaged"))

    def sparse(size: int) -> Callable[[Path, Path], None]:
        def make(folder: Path, path: Path) -> None:
            with open(path, "wb") as f:
                f.write(a)
                f.truncate(size)  # a hole: no disk used

        return make

    b.add("huge-dimensions", "a valid DNG header in a sparse 64 GiB file", ".dng", None, "error",
          ("file size", "too large", "limit", "GiB", "bytes"), make=sparse(64 << 30))  # fmt: skip

    # JPEG XL and LinearRaw: refused with the reason, before decoding.
    for k, data in src.items():
        b.add("jpeg-xl", f"source {k} with Compression 52546", ".dng", with_value(data, 259, SHORT, [52546]), "error", ("JPEG XL",))
    b.add("jpeg-xl", "source a with Compression 52546 and 8 bits per sample", ".dng",
          with_value(with_value(a, 259, SHORT, [52546]), 258, SHORT, [8]), "error", ("JPEG XL",))  # fmt: skip
    b.add("jpeg-xl", "source a with Compression 52546 and LinearRaw", ".dng",
          with_value(with_value(a, 259, SHORT, [52546]), 262, SHORT, [34892]), "error", ("JPEG XL", "LinearRaw"))  # fmt: skip
    for k, data in src.items():
        b.add("linear-raw", f"source {k} with PhotometricInterpretation 34892", ".dng",
              with_value(data, 262, SHORT, [34892]), "error", ("LinearRaw",))  # fmt: skip
    b.add("linear-raw", "a real 3-channel LinearRaw DNG", ".dng", _linear_raw_dng_bytes(root), "error", ("LinearRaw", "non-Bayer"))

    # Non-finite EXRs.
    base = _exr_pixels((24, 32, 4), rng)
    nan, inf = float("nan"), float("inf")
    for desc, channels, pt, edit, expect in [
        ("one NaN in R, float RGB", 3, "float", lambda x: x.__setitem__((0, 0, 0), nan), "error"),
        ("one +Inf in G, float RGB", 3, "float", lambda x: x.__setitem__((5, 7, 1), inf), "error"),
        ("one -Inf in B, float RGB", 3, "float", lambda x: x.__setitem__((23, 31, 2), -inf), "error"),
        ("all NaN, float RGB", 3, "float", lambda x: x.fill(nan), "error"),
        ("a tenth NaN, half RGB", 3, "half", lambda x: x.reshape(-1)[::10].__setitem__(slice(None), nan), "error"),
        ("one Inf, half RGB", 3, "half", lambda x: x.__setitem__((3, 3, 0), inf), "error"),
        ("70000 overflowing half to Inf", 3, "half", lambda x: x.__setitem__((1, 1, 1), 70000.0), "error"),
        ("one NaN, 1-channel float", 1, "float", lambda x: x.__setitem__((2, 2, 0), nan), "error"),
        ("one Inf, 1-channel half", 1, "half", lambda x: x.__setitem__((2, 2, 0), inf), "error"),
        ("one NaN in R, float RGBA", 4, "float", lambda x: x.__setitem__((0, 0, 0), nan), "error"),
        ("NaN only in alpha (dropped: harmless)", 4, "float", lambda x: x[..., 3].fill(nan), "either"),
        ("1e30 finite values (harmless)", 3, "float", lambda x: x.__setitem__((4, 4, 0), 1e30), "either"),
    ]:
        px = np.array(base[..., :channels])
        edit(px)

        def make(folder: Path, path: Path, px: np.ndarray = px, pt: str = pt) -> None:
            write_exr_bytes(path, px, pt)

        b.add("exr-nonfinite", desc, ".exr", None, expect, ("NaN", "Inf") if expect == "error" else (), make=make)

    # Truncated EXRs and bit flips in EXRs.
    for k in ("half-rgb", "float-rgba"):
        data = exr_bytes[k]
        head = exr_header_end(data)
        offsets = sorted(set(np.linspace(1, head + 40, 10).astype(int).tolist() + np.linspace(head + 41, len(data) - 1, 12).astype(int).tolist()))
        for off in offsets:
            b.add("exr-truncated", f"source {k}.exr cut at byte {off} of {len(data)}", ".exr", data[:off], "error",
                  ("exr", "damaged", "truncated", "empty"))  # fmt: skip
        _bitflips(b, "exr-bitflip", data, k, 0, head + 8, 12, rng, "either", ".exr")
        _bitflips(b, "exr-bitflip", data, k, head + 8, len(data), 6, rng, "either", ".exr")

    # Symbolic links.
    def link(target: str | Callable[[Path, Path], str]) -> Callable[[Path, Path], None]:
        def make(folder: Path, path: Path) -> None:
            os.symlink(target(folder, path) if callable(target) else target, path)

        return make

    def two_cycle(folder: Path, path: Path) -> None:
        other = path.with_name(path.stem + "-b" + path.suffix)
        os.symlink(other.name, path)
        os.symlink(path.name, other)

    def to_folder(folder: Path, path: Path) -> None:
        (folder / "a-folder").mkdir()
        os.symlink("a-folder", path)

    loop_words = ("symbolic link", "symlink", "loop")
    b.add("symlink", "a link to itself", ".dng", None, "error", loop_words, make=link(lambda f, p: p.name))
    b.add("symlink", "two links pointing at each other", ".dng", None, "error", loop_words, make=two_cycle)
    b.add("symlink", "a link to itself named .exr", ".exr", None, "error", loop_words, make=link(lambda f, p: p.name))
    b.add("symlink", "a dangling link", ".dng", None, "error", ("no such file", "broken", "dangling"), make=link("missing.dng"))
    b.add("symlink", "a link to a folder", ".dng", None, "error", ("folder", "directory"), make=to_folder)
    b.add("symlink", "a link to /dev/zero", ".dng", None, "error", ("not a regular file", "device"), make=link("/dev/zero"))
    b.add("symlink", "a link to /dev/null", ".exr", None, "error", ("not a regular file", "device"), make=link("/dev/null"))
    b.add("symlink", "a link to a good DNG (harmless)", ".dng", None, "success",
          make=link(lambda f, p: os.path.relpath(sources["a"], f)))  # fmt: skip

    # Unreadable inputs. chmod 000 blocks reads except for root, which reads anyway:
    # then other inputs that cannot be read as files stand in for it (said in the notes).
    def unreadable_file(data: bytes) -> Callable[[Path, Path], None]:
        def make(folder: Path, path: Path) -> None:
            path.write_bytes(data)
            path.chmod(0)

        return make

    if not _chmod_blocks_reads(root):
        notes.append("chmod 000 does not block reads here (running as root): folders, FIFOs and a socket named as raws stand in")
    else:
        b.add("unreadable", "chmod 000 DNG", ".dng", None, "error", ("permission",), make=unreadable_file(a))
        b.add("unreadable", "chmod 000 EXR", ".exr", None, "error", ("permission",), make=unreadable_file(exr))
    b.add("unreadable", "a folder named .dng", ".dng", None, "error", ("folder", "directory"), make=lambda f, p: p.mkdir())
    b.add("unreadable", "a folder named .exr", ".exr", None, "error", ("folder", "directory"), make=lambda f, p: p.mkdir())
    b.add("unreadable", "a FIFO named .dng", ".dng", None, "error", ("not a regular file", "pipe"), make=lambda f, p: os.mkfifo(p))
    b.add("unreadable", "a FIFO named .exr", ".exr", None, "error", ("not a regular file", "pipe"), make=lambda f, p: os.mkfifo(p))

    def socket_file(folder: Path, path: Path) -> None:
        import socket

        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.bind(str(path))
        finally:
            s.close()

    if len(str(root)) < 80:  # AF_UNIX paths are limited to ~107 bytes
        b.add("unreadable", "a socket named .arw", ".arw", None, "error", ("not a regular file", "socket"), make=socket_file)
    return Corpus(root=root, cases=tuple(b.cases), notes=tuple(notes), digest=_digest(b.cases))


def _digest(cases: Sequence[Case]) -> str:
    h = hashlib.sha256()
    for c in cases:
        h.update(f"{c.category}|{c.detail}|{c.expect}|{Path(c.path).name}|".encode())
        st = os.lstat(c.path)
        if stat.S_ISREG(st.st_mode) and st.st_size < (1 << 26) and st.st_mode & 0o400:
            h.update(Path(c.path).read_bytes())
        elif stat.S_ISLNK(st.st_mode):
            h.update(f"link {os.readlink(c.path)}".encode())
        else:
            h.update(f"{stat.S_IFMT(st.st_mode)}:{st.st_size}".encode())
    return h.hexdigest()


def stratified(cases: Sequence[Case], per_category: int) -> list[Case]:
    """Up to ``per_category`` cases of each category, spread through it (first, middle, ...), deterministic."""
    by_cat: dict[str, list[Case]] = {}
    for c in cases:
        by_cat.setdefault(c.category, []).append(c)
    out = []
    for group in by_cat.values():
        picks = np.linspace(0, len(group) - 1, min(per_category, len(group))).round().astype(int)
        out.extend(group[int(i)] for i in dict.fromkeys(picks.tolist()))
    return out


# ----- snapshots: nothing the user gave may change -------------------------------------------------


def snapshot(folder: str | os.PathLike[str]) -> dict[str, str]:
    """name -> kind and content hash of everything under ``folder``; links are not followed, FIFOs not opened."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in sorted(dirnames + filenames):
            p = os.path.join(dirpath, name)
            st = os.lstat(p)
            rel = os.path.relpath(p, folder)
            if stat.S_ISREG(st.st_mode):
                if st.st_size > (1 << 26):
                    out[rel] = f"file {st.st_size} {st.st_mtime_ns}"
                elif not os.access(p, os.R_OK):
                    out[rel] = f"unreadable {st.st_size} {st.st_mtime_ns}"
                else:
                    with open(p, "rb") as f:
                        out[rel] = "file " + hashlib.sha256(f.read()).hexdigest()
            elif stat.S_ISLNK(st.st_mode):
                out[rel] = "link " + os.readlink(p)
            else:
                out[rel] = f"mode {stat.S_IFMT(st.st_mode)}"
    return out


def listing(folder: str | os.PathLike[str]) -> list[str]:
    """Every entry under ``folder`` (hidden temporary files included), relative, sorted."""
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        out += [os.path.relpath(os.path.join(dirpath, n), folder) for n in dirnames + filenames]
    return sorted(out)


# ----- the entry points, run inside a worker --------------------------------------------------------


def _develop_entry(case: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """What ``rawnerf-develop FILE -o OUT/out.png`` runs, without the progress display."""
    from rawnerf.cli.develop import DevelopConfig, params_from_config, plan_jobs
    from rawnerf.isp.batch import develop_job
    from rawnerf.isp import load_input

    config = DevelopConfig(inputs=(Path(case["path"]),), output=out_dir / "out.png")
    params, options = params_from_config(config)
    jobs = plan_jobs(config)
    shapes = []
    for job in jobs:
        loaded = load_input(job.source, job.kind, limits=config.limits)
        develop_job(job, loaded, params, options)
        shapes.append(loaded.rgb.shape[:2])
    problems = []
    left = listing(out_dir)
    if left != ["out.png"]:
        problems.append(f"output folder holds {left}, expected ['out.png']")
    else:
        from PIL import Image

        with Image.open(out_dir / "out.png") as im:
            im.load()  # decodes every row: a truncated file raises here
            size = im.size
        h, w = shapes[0]
        if size not in ((w, h), (h, w)):
            problems.append(f"out.png is {size[0]}x{size[1]}, the input binned to {w}x{h}")
    return {"problems": problems}


def _ingest_entry(case: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """``ingest`` of the case's folder (a capture of one file) into ``out_dir/ds``."""
    from rawnerf.dataset.format import load_dataset
    from rawnerf.dataset.ingest import IngestConfig, ingest

    report = ingest(case["folder"], out_dir / "ds", IngestConfig(workers=1))
    problems = []
    left = [p for p in listing(out_dir) if not p.startswith("ds" + os.sep)]
    if left != ["ds"]:
        problems.append(f"output folder holds {left}, expected ['ds']")
    ds = load_dataset(out_dir / "ds")
    if ds.images.shape[0] != report.kept or report.kept < 1:
        problems.append(f"dataset holds {ds.images.shape[0]} images, the report says {report.kept}")
    if not np.all(np.isfinite(np.asarray(ds.images, dtype=np.float32))):
        problems.append("dataset images hold NaN or Inf")
    return {"problems": problems, "kept": report.kept, "dropped": [list(d) for d in report.dropped]}


def _folder_ingest_entry(case: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """``ingest`` of a folder of many damaged files and a few good ones, with a decode pool."""
    from rawnerf.dataset.format import load_dataset
    from rawnerf.dataset.ingest import IngestConfig, ingest

    report = ingest(case["folder"], out_dir / "ds", IngestConfig(workers=2))
    ds = load_dataset(out_dir / "ds")
    return {
        "problems": [],
        "kept": report.kept,
        "names": [f.name for f in ds.frames],
        "dropped": [list(d) for d in report.dropped],
    }


def _crash_entry(case: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Dies of a segfault, as a crash in LibRaw would: to check that the harness counts crashes."""
    import signal

    os.kill(os.getpid(), signal.SIGSEGV)
    return {}


def _hang_entry(case: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Never answers, as a decoder stuck in a loop would: to check that the harness counts hangs."""
    while True:
        time.sleep(1.0)


_ENTRIES = {
    "develop": _develop_entry,
    "ingest": _ingest_entry,
    "folder-ingest": _folder_ingest_entry,
    "selftest-crash": _crash_entry,
    "selftest-hang": _hang_entry,
}


def run_entry(request: dict[str, Any]) -> dict[str, Any]:
    """Runs one entry point on one case and describes what happened (in a worker)."""
    import traceback
    import warnings

    from rawnerf.rawio import RawnerfError

    case, entry = request["case"], request["entry"]
    out_dir = Path(request["out"])
    out_dir.mkdir(parents=True, exist_ok=False)
    before = snapshot(case["folder"])
    t0 = time.perf_counter()
    result: dict[str, Any] = {"index": case["index"], "entry": entry, "problems": []}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result.update(_ENTRIES[entry](case, out_dir))
        result["status"] = "success"
        result["warnings"] = [str(w.message) for w in caught][:5]
    except RawnerfError as exc:
        result.update(status="error", message=str(exc), reason=exc.reason, error_path=exc.path)
        result["leftovers"] = listing(out_dir)
    except BaseException as exc:  # noqa: BLE001 - this is what the harness is for
        tb = traceback.extract_tb(exc.__traceback__)
        where = f"{Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else "?"
        result.update(status="uncaught", message=f"{type(exc).__name__}: {exc} (at {where})"[:600])
        result["leftovers"] = listing(out_dir)
    result["seconds"] = time.perf_counter() - t0
    result["modified"] = sorted(set(before.items()) ^ set(snapshot(case["folder"]).items()))[:4]
    return result


def _worker_main() -> None:
    """Serves requests (one JSON line each on stdin) with results (one JSON line each) on a private pipe."""
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_BYTES, WORKER_MEMORY_BYTES))
    # Libraries may print to stdout: keep it apart from the answers.
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    # Load what the entries use before saying so: a request's time limit is for its work, not
    # for the interpreter's start and colour's 1.5-2 s import on a loaded machine.
    import colour  # noqa: F401

    import rawnerf.dataset.ingest  # noqa: F401
    import rawnerf.isp  # noqa: F401

    answers.write(json.dumps({"ready": True}) + "\n")
    for line in sys.stdin:
        if line.strip():
            answers.write(json.dumps(run_entry(json.loads(line)), default=str) + "\n")


# ----- the pool of workers (in the caller) ------------------------------------------------------------


#: How long a fresh worker may take to load its libraries (a loaded 2-core machine takes 10-20 s).
STARTUP_S = 180.0


@dataclasses.dataclass
class _Worker:
    proc: subprocess.Popen
    log: Path
    request: dict[str, Any] | None = None
    started: float = 0.0
    buffer: bytes = b""
    ready: bool = False  # it said it has loaded what the entries use (requests go only to ready workers)


def _start_worker(log: Path) -> _Worker:
    # The worker runs in the log's folder, so the repository root (the folder above bench/) goes on its path.
    path = os.pathsep.join([str(Path(__file__).resolve().parents[1]), *filter(None, [os.environ.get("PYTHONPATH")])])
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONFAULTHANDLER="1", PYTHONPATH=path)
    with open(log, "ab") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "bench.damaged_corpus", "--worker"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, env=env, cwd=str(log.parent),
        )  # fmt: skip
    return _Worker(proc, log)


def _stop(worker: _Worker) -> None:
    if worker.proc.poll() is None:
        worker.proc.kill()
    worker.proc.wait()
    for f in (worker.proc.stdin, worker.proc.stdout):
        if f is not None:
            f.close()


def _log_tail(log: Path, n: int = 600) -> str:
    try:
        return log.read_text(errors="replace")[-n:].strip()
    except OSError:
        return ""


def run_requests(
    requests: Sequence[dict[str, Any]], work: Path, *, workers: int = 2, timeout_s: float = 60.0,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:  # fmt: skip
    """Runs each request in a worker process; a dead worker is a crash, a late one a hang (it is killed).

    A worker gets requests once it has said it is ready (its imports done), so ``timeout_s``
    bounds the work of a request, not a fresh interpreter's start. Results come back in the
    order of ``requests``.
    """
    work.mkdir(parents=True, exist_ok=True)
    todo = list(enumerate(requests))[::-1]
    results: dict[int, dict[str, Any]] = {}
    pool = [_start_worker(work / f"worker-{k}.log") for k in range(max(1, min(workers, len(requests))))]
    sel = selectors.DefaultSelector()

    def assign(w: _Worker) -> None:
        if not todo:
            return
        k, req = todo.pop()
        w.request, w.started, w.buffer = {"k": k, **req}, time.monotonic(), b""
        assert w.proc.stdin is not None
        try:
            w.proc.stdin.write((json.dumps(req) + "\n").encode())
            w.proc.stdin.flush()
        except BrokenPipeError:
            pass  # it died while idle: its stdout ends next, and this request counts as its crash

    def replace(w: _Worker, status: str, message: str) -> _Worker:
        assert w.request is not None
        req = w.request
        results[req["k"]] = {"index": req["case"]["index"], "entry": req["entry"], "status": status, "message": message,
                             "seconds": time.monotonic() - w.started, "leftovers": listing(req["out"]) if os.path.isdir(req["out"]) else [],
                             "problems": [], "modified": []}  # fmt: skip
        sel.unregister(w.proc.stdout)
        _stop(w)
        fresh = _start_worker(w.log)
        fresh.started = time.monotonic()
        sel.register(fresh.proc.stdout, selectors.EVENT_READ, fresh)
        return fresh

    try:
        for w in pool:
            w.started = time.monotonic()
            sel.register(w.proc.stdout, selectors.EVENT_READ, w)
        while len(results) < len(requests):
            waiting = [key.data for key in sel.get_map().values() if key.data.request is not None or not key.data.ready]
            if not waiting:
                break
            wait = max(0.05, min(w.started + (timeout_s if w.ready else STARTUP_S) - time.monotonic() for w in waiting))
            for key, _ in sel.select(timeout=wait):
                w = key.data
                chunk = os.read(w.proc.stdout.fileno(), 1 << 16)
                if not chunk and not w.ready:
                    raise RuntimeError(f"a harness worker died while starting: {_log_tail(w.log)}")
                if not chunk:  # the worker died mid-request
                    code = w.proc.wait()
                    what = f"signal {-code}" if code < 0 else f"exit status {code}"
                    replace(w, "crash", f"worker died ({what}): {_log_tail(w.log)}")
                    continue
                w.buffer += chunk
                while b"\n" in w.buffer and not w.ready:
                    _, w.buffer = w.buffer.split(b"\n", 1)
                    w.ready = True
                    assign(w)
                if b"\n" in w.buffer:
                    line, w.buffer = w.buffer.split(b"\n", 1)
                    assert w.request is not None
                    results[w.request["k"]] = json.loads(line)
                    w.request = None
                    if progress is not None:
                        progress(len(results), len(requests))
                    assign(w)
            now = time.monotonic()
            for key in list(sel.get_map().values()):
                w = key.data
                if w.request is not None and now - w.started > timeout_s:
                    replace(w, "hang", f"no answer after {timeout_s:.0f} s")
                elif not w.ready and now - w.started > STARTUP_S:
                    raise RuntimeError(f"a harness worker did not start in {STARTUP_S:.0f} s: {_log_tail(w.log)}")
    finally:
        for key in list(sel.get_map().values()):
            _stop(key.data)
        sel.close()
    return [results[k] for k in range(len(requests))]


def worker_output(work: str | os.PathLike[str]) -> str:
    """Everything the harness's workers printed (to stdout or stderr) while running: should be nothing."""
    return "".join(p.read_text(errors="replace") for p in sorted(Path(work).glob("worker-*.log")))


def run_cases(
    cases: Sequence[Case], work: str | os.PathLike[str], *, entries: Sequence[str] = ("develop", "ingest"),
    workers: int = 2, timeout_s: float = 60.0, progress: Callable[[int, int], None] | None = None,
) -> list[tuple[Case, dict[str, Any], str]]:  # fmt: skip
    """Every case through every entry point, in worker processes; (case, outcome, verdict) for each."""
    work = Path(work)
    requests = [
        {"case": c.to_json(), "entry": e, "out": str(work / "out" / f"{c.index:04d}-{e}")} for c in cases for e in entries
    ]
    outcomes = run_requests(requests, work, workers=workers, timeout_s=timeout_s, progress=progress)
    by_index = {c.index: c for c in cases}
    return [(by_index[o["index"]], o, verdict_of(by_index[o["index"]], o)) for o in outcomes]


def ingest_name(case: Case) -> str:
    """What an ingest error must contain: the file's name, or the folder's path when ingest does not look at the file."""
    return Path(case.path).name if case.ingest_names == case.path else case.ingest_names


def verdict_of(case: Case, outcome: dict[str, Any]) -> str:
    """Classifies an outcome (see the module docstring); the first failure found wins."""
    status = outcome["status"]
    if status in ("crash", "hang", "uncaught"):
        return status
    if outcome.get("modified"):
        return "modified input"
    if status == "error":
        if outcome.get("leftovers"):
            return "partial output"
        # develop names the path given; ingest names the capture folder and the file in it.
        names = case.path if outcome["entry"] == "develop" else ingest_name(case)
        message = outcome["message"]
        if names not in message or "\n" in message or not outcome.get("reason", "").strip():
            return "unnamed error"
        if "out of memory" in message:
            return "out of memory"  # under the worker's memory cap: something allocated for a declared size
        if case.expect == "success":
            return "refused"
        if case.reason_words and not any(w.lower() in message.lower() for w in case.reason_words):
            return "wrong reason"
        return CLEAN_ERROR
    if outcome.get("problems"):
        return "bad output"
    if case.expect == "error":
        return "wrong success"
    return HARMLESS_SUCCESS


# ----- the real command lines ------------------------------------------------------------------------


def _console_script(name: str) -> list[str]:
    script = Path(sys.executable).parent / name
    if script.is_file():
        return [str(script)]
    module = {"rawnerf-develop": "rawnerf.cli.develop", "rawnerf-ingest": "rawnerf.cli.ingest"}[name]
    return [sys.executable, "-m", module]


def run_cli(args: Sequence[str], timeout_s: float = 120.0) -> dict[str, Any]:
    """Runs a command line; status "hang" when it outlives ``timeout_s`` (it is killed)."""
    t0 = time.perf_counter()
    env = dict(os.environ, COLUMNS="200")
    try:
        p = subprocess.run(list(args), capture_output=True, text=True, timeout=timeout_s, env=env, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        return {"status": "hang", "rc": None, "stderr": str(exc.stderr or ""), "stdout": "", "seconds": timeout_s}
    return {"status": "ran", "rc": p.returncode, "stderr": p.stderr, "stdout": p.stdout, "seconds": time.perf_counter() - t0}


def cli_verdict(case: Case, run: dict[str, Any], prog: str, out_dir: Path, names: str, valid_output: Callable[[], str]) -> str:
    """Classifies a command-line run: exit status, stderr lines, leftovers, output."""
    if run["status"] == "hang":
        return "hang"
    rc, err = run["rc"], run["stderr"]
    if rc < 0:
        return "crash"
    if "Traceback" in err or rc not in (0, 1):
        return "uncaught"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if rc == 1:
        if listing(out_dir):
            return "partial output"
        if len(lines) != 1 or not lines[0].startswith(f"{prog}: error: ") or names not in lines[0]:
            return "unnamed error"
        if case.expect == "success":
            return "refused"
        if case.reason_words and not any(w.lower() in lines[0].lower() for w in case.reason_words):
            return "wrong reason"
        return CLEAN_ERROR
    if any("error" in ln for ln in lines):
        return "bad output"
    problem = valid_output()
    if problem:
        return "bad output"
    return "wrong success" if case.expect == "error" else HARMLESS_SUCCESS


def run_cli_cases(cases: Sequence[Case], work: str | os.PathLike[str], *, timeout_s: float = 120.0, parallel: int = 2) -> list[tuple[Case, str, dict[str, Any], str]]:
    """``rawnerf-develop FILE -o OUT/out.png`` and ``rawnerf-ingest FOLDER -o OUT/ds`` for each case, as subprocesses.

    Returns (case, command name, run, verdict) for each.
    """
    from concurrent.futures import ThreadPoolExecutor

    work = Path(work)

    def develop(case: Case) -> tuple[Case, str, dict[str, Any], str]:
        out = work / f"{case.index:04d}-develop-cli"
        out.mkdir(parents=True)
        before = snapshot(case.folder)
        run = run_cli([*_console_script("rawnerf-develop"), case.path, "-o", str(out / "out.png")], timeout_s)

        def valid() -> str:
            from PIL import Image

            if listing(out) != ["out.png"]:
                return f"output folder holds {listing(out)}"
            with Image.open(out / "out.png") as im:
                im.load()
            return ""

        verdict = cli_verdict(case, run, "rawnerf-develop", out, case.path, valid)
        if verdict in (CLEAN_ERROR, HARMLESS_SUCCESS) and snapshot(case.folder) != before:
            verdict = "modified input"
        return case, "rawnerf-develop", run, verdict

    def ingest(case: Case) -> tuple[Case, str, dict[str, Any], str]:
        out = work / f"{case.index:04d}-ingest-cli"
        out.mkdir(parents=True)
        before = snapshot(case.folder)
        run = run_cli([*_console_script("rawnerf-ingest"), case.folder, "-o", str(out / "ds"), "--workers", "1"], timeout_s)

        def valid() -> str:
            from rawnerf.dataset.format import load_dataset

            if [p for p in listing(out) if not p.startswith("ds" + os.sep)] != ["ds"]:
                return f"output folder holds {listing(out)}"
            load_dataset(out / "ds")
            return ""

        verdict = cli_verdict(case, run, "rawnerf-ingest", out, ingest_name(case), valid)
        if verdict in (CLEAN_ERROR, HARMLESS_SUCCESS) and snapshot(case.folder) != before:
            verdict = "modified input"
        return case, "rawnerf-ingest", run, verdict

    jobs = [(f, c) for c in cases for f in (develop, ingest)]
    with ThreadPoolExecutor(parallel) as pool:
        return list(pool.map(lambda fc: fc[0](fc[1]), jobs))


# ----- a folder of many damaged files and a few good ones ------------------------------------------------


GOOD_NAMES = ("0000-good-1.dng", "0000-good-2.dng", "0000-good-3.dng")


def build_folder_capture(corpus: Corpus, cases: Sequence[Case], dest: str | os.PathLike[str]) -> Path:
    """A capture folder: three good DNGs posed by a transforms.json, and every entry of ``cases``' folders.

    Regular files are copied, links recreated with the same target, FIFOs and folders
    remade, so each damaged input is there as it was.
    """
    dest = Path(dest)
    dest.mkdir(parents=True)
    good = (corpus.root / "sources" / "source-a.dng").read_bytes()
    frames = []
    for k, name in enumerate(GOOD_NAMES):
        (dest / name).write_bytes(good)
        m = np.eye(4)
        m[0, 3] = 0.1 * k
        frames.append({"file_path": name, "transform_matrix": m.tolist()})
    pose = {"camera_model": "PINHOLE", "fl_x": 40.0, "fl_y": 40.0, "cx": 16.0, "cy": 12.0, "w": 32, "h": 24, "frames": frames}
    (dest / "transforms.json").write_text(json.dumps(pose))
    for case in cases:
        for entry in sorted(os.listdir(case.folder)):
            if entry == "transforms.json":
                continue
            src = os.path.join(case.folder, entry)
            st = os.lstat(src)
            target = dest / entry
            if stat.S_ISLNK(st.st_mode):
                link = os.readlink(src)
                if not os.path.isabs(link) and os.path.dirname(link):
                    link = os.path.join(case.folder, link)  # it leads out of the case's folder: keep it leading there
                os.symlink(link, target)
            elif stat.S_ISFIFO(st.st_mode):
                os.mkfifo(target)
            elif stat.S_ISDIR(st.st_mode):
                target.mkdir()
            elif stat.S_ISREG(st.st_mode):
                if st.st_size > (1 << 26):  # the sparse file: its head, and the same hole
                    with open(src, "rb") as f:
                        head = f.read(1 << 16)
                    with open(target, "wb") as f:
                        f.write(head)
                        f.truncate(st.st_size)
                else:
                    mode = stat.S_IMODE(st.st_mode)
                    os.chmod(src, mode | 0o400)  # a chmod 000 case (not root): readable just to copy it
                    try:
                        shutil.copyfile(src, target)
                    finally:
                        os.chmod(src, mode)
                    os.chmod(target, mode)
            elif stat.S_ISSOCK(st.st_mode):
                import socket

                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                try:
                    s.bind(str(target))
                except OSError:
                    pass  # a path too long for AF_UNIX: leave the socket out
                finally:
                    s.close()
    return dest


def _folder_listed(case: Case) -> bool:
    """Whether ingest looks at the case's file in a folder (its suffix is a raw or EXR one)."""
    from rawnerf.rawio import RAW_SUFFIXES

    return Path(case.path).suffix.lower() in RAW_SUFFIXES | {".exr"}


NO_POSE = "no pose for it"
OTHER_SIZE = "binned size"


def folder_verdicts(
    cases: Sequence[Case], kept_names: Iterable[str], warnings: Iterable[tuple[str, str]]
) -> dict[int, str]:
    """Per case of a folder ingest: its file must be in the dataset (harmless) or warned about exactly once.

    ``kept_names`` are the dataset's frame names (file stems); ``warnings`` the
    (file name, reason) of every warning, repeats included. A file that decoded but
    has no pose in the folder's transforms.json (only the good files have one) is a
    success left out for that reason alone; one that decodes to another size than the
    good files is rightly skipped.
    """
    kept = set(kept_names)
    count = Counter(name for name, reason in warnings if not reason.startswith(NO_POSE))
    unposed = {name for name, reason in warnings if reason.startswith(NO_POSE)}  # pose warnings name stems
    other_size = {name for name, reason in warnings if reason.startswith(OTHER_SIZE)}
    out = {}
    for case in cases:
        name, stem = Path(case.path).name, Path(case.path).stem
        decoded = stem in kept or stem in unposed
        if name in other_size and count[name] == 1:
            out[case.index] = CLEAN_ERROR  # decodes, but cannot join frames of another size: rightly left out
        elif not _folder_listed(case):
            out[case.index] = "wrong success" if stem in kept else CLEAN_ERROR  # not an image to ingest: ignored
        elif count[name] > 1 or (stem in kept and count[name]):
            out[case.index] = "unnamed error"  # warned about more than once
        elif decoded:
            out[case.index] = "wrong success" if case.expect == "error" else HARMLESS_SUCCESS
        elif count[name] == 1:
            out[case.index] = "refused" if case.expect == "success" else CLEAN_ERROR
        else:
            out[case.index] = "unnamed error"  # left out without a word
    return out


def _folder_request(folder: Path, out: Path) -> dict[str, Any]:
    case = Case(-1, "folder", "folder ingest", str(folder), str(folder), "success")
    return {"case": case.to_json(), "entry": "folder-ingest", "out": str(out)}


@dataclasses.dataclass(frozen=True)
class FolderResult:
    """A folder ingest over damaged files and good ones, by the library or the command line."""

    status: str  # "success", or how the run failed: "error", "uncaught", "crash", "hang"
    message: str
    kept: tuple[str, ...]  # frame names in the dataset
    warnings: tuple[tuple[str, str], ...]  # (file name, reason) per warning line
    good_kept: bool  # every good file made it into the dataset
    stray_lines: tuple[str, ...]  # stderr lines that are neither warnings nor progress
    verdicts: dict[int, str]
    seconds: float


def run_folder_ingest(corpus: Corpus, cases: Sequence[Case], work: str | os.PathLike[str], *, cli: bool,
                      timeout_s: float = 300.0) -> FolderResult:  # fmt: skip
    """Ingests a folder holding ``cases``' files and three good DNGs, in a worker (``cli=False``) or by ``rawnerf-ingest``."""
    import re

    work = Path(work)
    folder = build_folder_capture(corpus, cases, work / "capture")
    out = work / "out"
    before = snapshot(folder)
    if cli:
        out.mkdir(parents=True)
        run = run_cli([*_console_script("rawnerf-ingest"), str(folder), "-o", str(out / "ds"), "--workers", "2"], timeout_s)
        status = "hang" if run["status"] == "hang" else "crash" if run["rc"] < 0 else "success" if run["rc"] == 0 else "error"
        if "Traceback" in run["stderr"]:
            status = "uncaught"
        warnings, stray = [], []
        for line in run["stderr"].splitlines():
            m = re.match(r"^rawnerf-ingest: warning: left out ([^:]+): (.*)$", line)
            if m:
                warnings.append((m.group(1), m.group(2)))
            elif line.strip():
                stray.append(line)
        kept: list[str] = []
        if status == "success":
            from rawnerf.dataset.format import load_dataset

            kept = [f.name for f in load_dataset(out / "ds").frames]
        message, seconds = (run["stderr"].strip().splitlines() or [""])[-1], run["seconds"]
    else:
        [o] = run_requests([_folder_request(folder, out)], work / "workers", workers=1, timeout_s=timeout_s)
        status, message, seconds = o["status"], o.get("message", ""), o["seconds"]
        kept = o.get("names", [])
        warnings, stray = [tuple(d) for d in o.get("dropped", [])], []
    if snapshot(folder) != before:
        status = "modified input"
    good = all(Path(n).stem in kept for n in GOOD_NAMES)
    return FolderResult(status, message, tuple(kept), tuple(warnings), good, tuple(stray),  # type: ignore[arg-type]
                        folder_verdicts(cases, kept, warnings) if status == "success" else {}, seconds)  # fmt: skip


def summary_table(rows: Iterable[tuple[str, str]]) -> dict[str, dict[str, int]]:
    """category -> verdict -> count, for (category, verdict) pairs; "all" totals every category."""
    table: dict[str, dict[str, int]] = {}
    for category, verdict in rows:
        for key in (category, "all"):
            table.setdefault(key, dict.fromkeys(VERDICTS, 0))[verdict] += 1
    if "all" in table:
        table["all"] = table.pop("all")
    return table


def failures_of(results: Iterable[tuple[Case, dict[str, Any], str]]) -> list[str]:
    """One line per failed outcome: case, entry, verdict and message."""
    return [
        f"#{c.index} {c.category} ({c.detail}) via {o['entry']}: {v}: {o.get('message', o.get('problems', ''))}"
        for c, o, v in results
        if v not in (CLEAN_ERROR, HARMLESS_SUCCESS)
    ]


def make_workdir(prefix: str = "rawnerf-damaged-") -> Path:
    return Path(tempfile.mkdtemp(prefix=prefix))


if __name__ == "__main__" and sys.argv[1:] == ["--worker"]:
    _worker_main()
