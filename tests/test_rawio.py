"""rawio: DNG round trips, binning, saturation, crops, EXR, errors, and the real camera file."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import rawpy
import tifffile

from rawnerf.rawio import (
    Metadata,
    RawImage,
    RawnerfError,
    bin_bayer,
    cfa_to_binned_rgb,
    read_exr,
    read_raw,
    write_dng,
    write_exr,
)
from rawnerf.rawio.raw import container_make_model

PATTERNS = ["RGGB", "BGGR", "GRBG", "GBRG"]
# Four different blacks, one per site of the tile, to catch any site mix-up.
BLACKS = np.array([[500.0, 510.0], [520.0, 530.0]], dtype=np.float32)
WHITE = 16000.0


def _metadata(**overrides) -> Metadata:
    base = dict(
        make="Acme",
        model="Test 1",
        unique_camera_model="Acme Test 1",
        exposure_time_s=1 / 640,
        iso=3200.0,
        f_number=2.8,
        focal_length_mm=35.0,
        orientation=1,
        baseline_exposure=0.5,
        as_shot_neutral=np.array([0.5, 1.0, 0.7], np.float32),
        color_matrix_1=np.array([[0.9, -0.2, -0.05], [-0.5, 1.3, 0.25], [-0.1, 0.17, 0.65]], np.float32),
        color_matrix_2=np.array([[0.7, -0.1, -0.05], [-0.4, 1.2, 0.2], [-0.05, 0.2, 0.7]], np.float32),
        calibration_illuminant_1=17,
        calibration_illuminant_2=21,
        forward_matrix_1=np.array([[0.6, 0.3, 0.1], [0.25, 0.7, 0.05], [0.0, 0.1, 0.72]], np.float32),
        camera_calibration_1=np.eye(3, dtype=np.float32),
        analog_balance=np.ones(3, np.float32),
        noise_profile=((2.5e-4, 1.5e-7),),
    )
    base.update(overrides)
    return Metadata(**base)


def _raw(shape=(34, 48), pattern="RGGB", seed=0, **meta) -> RawImage:
    rng = np.random.default_rng(seed)
    cfa = rng.integers(0, int(WHITE) + 300, size=shape).astype(np.uint16)
    return RawImage(cfa=cfa, cfa_pattern=pattern, black_level=BLACKS.copy(), white_level=WHITE, metadata=_metadata(**meta))


def _binned_reference(cfa: np.ndarray, pattern: str, black: np.ndarray, white: float) -> np.ndarray:
    """Float64 binning by the definition, one site at a time."""
    h2, w2 = cfa.shape[0] // 2, cfa.shape[1] // 2
    out = np.zeros((h2, w2, 3))
    for k, letter in enumerate(pattern):
        dy, dx = divmod(k, 2)
        x = (cfa[dy : 2 * h2 : 2, dx : 2 * w2 : 2].astype(np.float64) - black[dy, dx]) / (white - black[dy, dx])
        out[..., "RGB".index(letter)] += x / (2.0 if letter == "G" else 1.0)
    return np.minimum(out, 1.0)


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("margins", [(0, 0, 0, 0), (2, 4, 2, 6), (3, 5, 1, 1)])
def test_dng_round_trip_all_phases(tmp_path: Path, pattern: str, margins) -> None:
    raw = _raw(pattern=pattern)
    path = tmp_path / f"{pattern}.dng"
    write_dng(path, raw, margins=margins)
    back = read_raw(path)
    assert back.cfa_pattern == pattern
    np.testing.assert_array_equal(back.cfa, raw.cfa)
    np.testing.assert_array_equal(back.black_level, BLACKS)
    assert back.white_level == WHITE
    m, b = raw.metadata, back.metadata
    assert b.exposure_time_s == pytest.approx(1 / 640, rel=1e-9)
    assert (b.iso, b.f_number, b.focal_length_mm) == (3200.0, pytest.approx(2.8), 35.0)
    assert (b.make, b.model, b.unique_camera_model) == ("Acme", "Test 1", "Acme Test 1")
    assert b.baseline_exposure == pytest.approx(0.5)
    assert (b.calibration_illuminant_1, b.calibration_illuminant_2) == (17, 21)
    for name in ("as_shot_neutral", "color_matrix_1", "color_matrix_2", "forward_matrix_1", "camera_calibration_1", "analog_balance"):
        np.testing.assert_allclose(getattr(b, name), getattr(m, name), rtol=1e-6, atol=1e-7, err_msg=name)
    assert b.forward_matrix_2 is None and b.camera_calibration_2 is None
    np.testing.assert_allclose(b.noise_profile, m.noise_profile, rtol=1e-12)
    assert b.matrix_source == "dng" and b.is_dng


@pytest.mark.parametrize("pattern", PATTERNS)
def test_rawpy_reads_written_dng(tmp_path: Path, pattern: str) -> None:
    """A second reader (LibRaw directly) agrees on pixels, pattern, levels and ISO."""
    raw = _raw(pattern=pattern)
    path = tmp_path / "x.dng"
    write_dng(path, raw, margins=(2, 2, 0, 0))
    with rawpy.imread(str(path)) as r:
        np.testing.assert_array_equal(r.raw_image_visible, raw.cfa)
        letters = "".join(r.color_desc.decode()[c] for c in r.raw_pattern.ravel())
        assert letters == pattern
        per_colour = np.asarray(r.black_level_per_channel, np.float32)
        np.testing.assert_array_equal(per_colour[r.raw_pattern], BLACKS)
        assert r.white_level == WHITE
        assert r.other.iso_speed == 3200.0
        assert r.other.shutter_speed == pytest.approx(1 / 640)


def test_exif_lives_in_exif_ifd(tmp_path: Path) -> None:
    path = tmp_path / "x.dng"
    write_dng(path, _raw())
    with tifffile.TiffFile(path) as tif:
        tags = tif.pages[0].tags
        assert 33434 not in tags  # ExposureTime only in the EXIF IFD
        exif = tags[34665].value
    assert exif["ExposureTime"] == (1, 640) and exif["ISOSpeedRatings"] == 3200


def test_focal_plane_and_35mm_tags_round_trip(tmp_path: Path) -> None:
    """FocalPlaneXResolution (per mm) and FocalLengthIn35mmFilm come back as written; absent, None."""
    path = tmp_path / "x.dng"
    write_dng(path, _raw(focal_plane_px_per_mm=14.222222, focal_length_35mm=29.0))
    with tifffile.TiffFile(path) as tif:
        exif = tif.pages[0].tags[34665].value
    assert exif["FocalPlaneResolutionUnit"] == 4 and exif["FocalLengthIn35mmFilm"] == 29
    meta = read_raw(path).metadata
    assert meta.focal_plane_px_per_mm == pytest.approx(14.222222, rel=1e-6) and meta.focal_length_35mm == 29.0
    write_dng(path, _raw())
    meta = read_raw(path).metadata
    assert meta.focal_plane_px_per_mm is None and meta.focal_length_35mm is None


def test_iso_above_short_range(tmp_path: Path) -> None:
    path = tmp_path / "x.dng"
    write_dng(path, _raw(iso=102400.0))
    assert read_raw(path).metadata.iso == 102400.0


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("shape", [(34, 48), (35, 49), (2, 2), (3, 7)])
def test_binning_matches_definition(pattern: str, shape) -> None:
    raw = _raw(shape=shape, pattern=pattern, seed=3)
    rgb, saturated = bin_bayer(raw)
    ref = _binned_reference(raw.cfa, pattern, BLACKS, WHITE)
    assert rgb.dtype == np.float32 and rgb.shape == (shape[0] // 2, shape[1] // 2, 3)
    np.testing.assert_allclose(rgb, ref, rtol=0, atol=2e-7)
    # Odd sizes: the last row/column is dropped, tile (i, j) covers rows 2i, 2i+1.
    assert saturated.shape == rgb.shape[:2]


def test_binning_values_and_saturation_by_hand() -> None:
    cfa = np.array([[600, 1000, 16000, 16500], [2000, 530, 515, 800]], dtype=np.uint16)
    rgb, sat = cfa_to_binned_rgb(cfa, "RGGB", BLACKS, WHITE)
    r = (600 - 500) / (WHITE - 500)
    g = ((1000 - 510) / (WHITE - 510) + (2000 - 520) / (WHITE - 520)) / 2
    b = (530 - 530) / (WHITE - 530)
    np.testing.assert_allclose(rgb[0, 0], [r, g, b], rtol=1e-6)
    assert sat.tolist() == [[False, True]]
    assert rgb[0, 1, 0] == 1.0  # 16000 is exactly white: x = 1
    assert rgb[0, 1, 1] == pytest.approx(((16500 - 510) / (WHITE - 510) + (515 - 520) / (WHITE - 520)) / 2, rel=1e-6)
    assert rgb[0, 1, 2] == pytest.approx((800 - 530) / (WHITE - 530), rel=1e-6)


def test_binning_extremes_keep_negative_and_clip_at_one() -> None:
    cfa = np.array([[0, 0], [0, 65535]], dtype=np.uint16)
    rgb, sat = cfa_to_binned_rgb(cfa, "RGGB", BLACKS, WHITE)
    assert rgb[0, 0, 0] == pytest.approx(-500 / (WHITE - 500), rel=1e-6)  # below black stays negative
    assert rgb[0, 0, 2] == 1.0 and bool(sat[0, 0])
    assert np.all(np.isfinite(rgb))


def test_binning_threads_do_not_change_result() -> None:
    raw = _raw(shape=(402, 300), seed=9)
    one = cfa_to_binned_rgb(raw.cfa, raw.cfa_pattern, raw.black_level, raw.white_level, threads=1)
    many = cfa_to_binned_rgb(raw.cfa, raw.cfa_pattern, raw.black_level, raw.white_level, threads=4)
    np.testing.assert_array_equal(one[0], many[0])
    np.testing.assert_array_equal(one[1], many[1])


def test_active_area_crop_keeps_phase(tmp_path: Path) -> None:
    """An odd margin must not shift the phase nor lose a row (LibRaw alone does both)."""
    raw = _raw(shape=(40, 60), pattern="GRBG")
    path = tmp_path / "m.dng"
    write_dng(path, raw, margins=(3, 5, 2, 7))
    with rawpy.imread(str(path)) as r:
        assert r.raw_image.shape == (45, 72)
        assert r.raw_image_visible.shape != (40, 60)  # LibRaw rounds the odd origin
    back = read_raw(path)
    assert back.shape == (40, 60) and back.cfa_pattern == "GRBG"
    np.testing.assert_array_equal(bin_bayer(back)[0], bin_bayer(raw)[0])


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_input_is_never_modified(tmp_path: Path) -> None:
    path = tmp_path / "x.dng"
    write_dng(path, _raw())
    before = _sha(path), path.stat().st_mtime_ns
    read_raw(path)
    bin_bayer(read_raw(path))
    assert (_sha(path), path.stat().st_mtime_ns) == before


# ----- errors -----------------------------------------------------------------------------


def _patch_ifd0_tag(path: Path, code: int, value: int) -> None:
    """Overwrites the (inline, SHORT/LONG) value of an IFD0 tag in place."""
    with tifffile.TiffFile(path) as tif:
        tag = tif.pages[0].tags[code]
        offset, dtype = tag.valueoffset, int(tag.dtype)
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(struct.pack("<H" if dtype == 3 else "<I", value))


def _expect_error(path: Path, *words: str) -> RawnerfError:
    with pytest.raises(RawnerfError) as info:
        read_raw(path)
    message = str(info.value)
    assert str(path) in message
    for w in words:
        assert w.lower() in message.lower(), message
    return info.value


def test_error_missing_file(tmp_path: Path) -> None:
    _expect_error(tmp_path / "nope.dng", "no such file")


def test_error_empty_and_directory(tmp_path: Path) -> None:
    empty = tmp_path / "empty.ARW"
    empty.write_bytes(b"")
    _expect_error(empty, "empty")
    _expect_error(tmp_path, "directory")


def test_error_not_a_raw(tmp_path: Path) -> None:
    text = tmp_path / "notes.dng"
    text.write_text("hello, I am not a raw file\n" * 100)
    _expect_error(text, "not a raw")
    jpeg = tmp_path / "photo.nef"
    from PIL import Image

    Image.fromarray(np.zeros((16, 16, 3), np.uint8)).save(jpeg, format="JPEG")
    _expect_error(jpeg, "not a raw")


@pytest.mark.parametrize("keep", [0.05, 0.3, 0.6, 0.95])
def test_error_truncated(tmp_path: Path, keep: float) -> None:
    path = tmp_path / "t.dng"
    write_dng(path, _raw(shape=(64, 64)))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    err = _expect_error(path)
    assert any(w in err.reason for w in ("damaged", "truncated", "not a raw"))


def test_error_jpeg_xl_dng(tmp_path: Path) -> None:
    path = tmp_path / "jxl.dng"
    write_dng(path, _raw())
    _patch_ifd0_tag(path, 259, 52546)
    _expect_error(path, "JPEG XL")


def test_error_linear_raw_dng(tmp_path: Path) -> None:
    path = tmp_path / "linear.dng"
    write_dng(path, _raw())
    _patch_ifd0_tag(path, 262, 34892)
    _expect_error(path, "non-Bayer", "LinearRaw")


def test_error_xtrans_dng(tmp_path: Path) -> None:
    path = tmp_path / "xtrans.dng"
    xtrans = (1, 1, 0, 1, 1, 2, 1, 1, 2, 1, 1, 0, 2, 0, 1, 0, 2, 1,
              1, 1, 2, 1, 1, 0, 1, 1, 0, 1, 1, 2, 0, 2, 1, 2, 0, 1)  # fmt: skip
    cfa = np.full((36, 36), 1000, np.uint16)
    tifffile.imwrite(
        path, cfa, photometric="cfa", subfiletype=0, metadata=None,
        extratags=[(33421, "H", 2, (6, 6), True), (33422, "B", 36, xtrans, True), (50706, "B", 4, (1, 4, 0, 0), True),
                   (50708, "s", 0, "X", True), (50717, "I", 1, 16000, True),
                   (50721, 10, 9, (1, 1, 0, 1, 0, 1, 0, 1, 1, 1, 0, 1, 0, 1, 0, 1, 1, 1), True),
                   (50778, "H", 1, 21, True)],
    )  # fmt: skip
    _expect_error(path, "non-Bayer", "X-Trans")


def test_error_absurd_dimensions(tmp_path: Path) -> None:
    path = tmp_path / "huge.dng"
    write_dng(path, _raw())
    _patch_ifd0_tag(path, 256, 900_000)
    _patch_ifd0_tag(path, 257, 900_000)
    _expect_error(path, "absurd")


def test_error_missing_exposure_time_says_how(tmp_path: Path) -> None:
    path = tmp_path / "noexp.dng"
    write_dng(path, _raw(exposure_time_s=None))
    raw = read_raw(path)
    assert raw.metadata.exposure_time_s is None
    with pytest.raises(RawnerfError, match="--exposure-time"):
        raw.metadata.require_exposure_time(str(path))
    assert read_raw(path, exposure_time_s=0.25).metadata.require_exposure_time(str(path)) == 0.25


def test_error_bad_neutral(tmp_path: Path) -> None:
    path = tmp_path / "neutral.dng"
    write_dng(path, _raw(as_shot_neutral=np.array([0.0, 1.0, 0.5], np.float32)))
    _expect_error(path, "AsShotNeutral")


# ----- EXR --------------------------------------------------------------------------------


def test_exr_round_trip_float_and_half(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    img = (rng.random((12, 17, 3), dtype=np.float32) * 100).astype(np.float32)
    attrs = {"ExposureTime": 0.25, "FNumber": 4.0, "rawnerf:iso": 800, "rawnerf:camera": "Acme Test 1"}
    write_exr(tmp_path / "f.exr", img, pixel_type="float", attributes=attrs)
    back, meta = read_exr(tmp_path / "f.exr")
    np.testing.assert_array_equal(back, img)
    assert meta["ExposureTime"] == pytest.approx(0.25) and meta["FNumber"] == pytest.approx(4.0)
    assert meta["rawnerf:iso"] == 800 and meta["rawnerf:camera"] == "Acme Test 1"
    np.testing.assert_allclose(meta["chromaticities"], (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), rtol=1e-6)
    write_exr(tmp_path / "h.exr", img, pixel_type="half")
    half, _ = read_exr(tmp_path / "h.exr")
    np.testing.assert_allclose(half, img, rtol=1e-3)


def test_exr_single_channel_is_not_scrambled(tmp_path: Path) -> None:
    depth = np.arange(6 * 5, dtype=np.float32).reshape(6, 5)
    write_exr(tmp_path / "d.exr", depth, pixel_type="float")
    back, _ = read_exr(tmp_path / "d.exr")
    np.testing.assert_array_equal(back[..., 0], depth)


def test_exr_half_overflow_is_written_as_float(tmp_path: Path) -> None:
    img = np.full((4, 4, 3), 1e5, np.float32)
    with pytest.warns(UserWarning, match="half-float"):
        write_exr(tmp_path / "o.exr", img, pixel_type="half")
    back, _ = read_exr(tmp_path / "o.exr")
    assert np.all(np.isfinite(back)) and back.max() == 1e5


def test_exr_nan_inf_refused(tmp_path: Path) -> None:
    import OpenImageIO as oiio

    img = np.ones((4, 4, 3), np.float32)
    img[1, 2, 0] = np.nan
    img[0, 0, 1] = np.inf
    with pytest.raises(ValueError, match="NaN"):
        write_exr(tmp_path / "n.exr", img)
    assert not (tmp_path / "n.exr").exists() and list(tmp_path.iterdir()) == []
    # A file written by another tool with NaNs in it is refused on read.
    path = tmp_path / "other.exr"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(4, 4, 3, "float"))
    out.write_image(img)
    out.close()
    with pytest.raises(RawnerfError, match="2 NaN or Inf"):
        read_exr(path)


def test_exr_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * 40)
    with pytest.raises(RawnerfError, match="bad.exr"):
        read_exr(bad)
    with pytest.raises(RawnerfError, match="no such file"):
        read_exr(tmp_path / "missing.exr")


# ----- the real camera file ---------------------------------------------------------------


def test_real_sony_arw(sony_arw: Path) -> None:
    raw = read_raw(sony_arw)
    m = raw.metadata
    # Values read with a second tool: exiftool 12.57 (`exiftool -a -G1 -s`): CFAPattern2 0 1 1 2,
    # BlackLevel 512 x4, WhiteLevel 16383, ExposureTime 1/640, ISO 3200, FNumber 6.3,
    # FocalLength 129 mm, WB_RGGBLevels 2528 1024 1024 1564, SonyImageWidthMax/HeightMax 5184x3464.
    assert raw.cfa_pattern == "RGGB"
    np.testing.assert_array_equal(raw.black_level, np.full((2, 2), 512.0))
    assert raw.white_level == 16383.0
    assert raw.shape == (3464, 5184)
    assert m.exposure_time_s == pytest.approx(1 / 640, rel=1e-12)
    assert (m.iso, m.f_number, m.focal_length_mm) == (3200.0, pytest.approx(6.3), 129.0)
    np.testing.assert_allclose(m.as_shot_neutral, [1024 / 2528, 1.0, 1024 / 1564], rtol=1e-6)
    assert (m.make, m.model) == ("SONY", "ILCE-7RM3")
    assert m.matrix_source == "libraw-table" and not m.is_dng and m.calibration_illuminant_1 == 21
    # tifffile as an independent reader of the EXIF IFD.
    with tifffile.TiffFile(sony_arw) as tif:
        exif = tif.pages[0].tags[34665].value
    assert exif["ExposureTime"] == (1, 640) and exif["ISOSpeedRatings"] == 3200
    rgb, sat = bin_bayer(raw)
    assert rgb.shape == (1732, 2592, 3) and rgb.dtype == np.float32
    assert int(sat.sum()) > 0 and float(rgb.max()) == 1.0
    # The binned mean equals the mean of the normalised sites (a second computation).
    x = (raw.cfa[0::2, 0::2].astype(np.float64) - 512) / (16383 - 512)
    assert float(rgb[..., 0].mean()) == pytest.approx(float(np.minimum(x, 1).mean()), rel=1e-5)


@pytest.mark.parametrize("lost", ["all", "bottom rows", "scattered sites"])
def test_a_mosaic_whose_pixel_data_is_missing_is_refused(tmp_path: Path, lost: str) -> None:
    # LibRaw zero-fills what a file declares but does not hold, whatever the container: with a black
    # level above 0, a mosaic of exact zeros (or with whole rows of them) lost its data.
    raw = _raw(shape=(40, 48), seed=3)
    cfa = raw.cfa.copy()
    if lost == "all":
        cfa[:] = 0
    elif lost == "bottom rows":
        cfa[30:] = 0  # a file cut short three quarters of the way through
    else:
        cfa[np.random.default_rng(1).random(cfa.shape) < 0.75] = 0  # scattered: no whole row is lost
    path = tmp_path / "lost.dng"
    write_dng(path, dataclasses.replace(raw, cfa=cfa))
    with pytest.raises(RawnerfError, match="pixel data missing or cut short") as info:
        read_raw(path)
    assert info.value.path == str(path)
    # A real dark frame scatters around black and keeps its rows; at a black level of 0 an exact
    # 0 is an ordinary dark site.
    dark = np.clip(np.rint(np.random.default_rng(0).normal(BLACKS.max(), 3.0, (40, 48))), 0, None).astype(np.uint16)
    write_dng(path, dataclasses.replace(raw, cfa=dark))
    assert read_raw(path).cfa.shape == (40, 48)
    write_dng(path, dataclasses.replace(raw, cfa=cfa, black_level=np.zeros_like(BLACKS)))
    np.testing.assert_array_equal(read_raw(path).cfa, cfa)


def test_make_and_model_come_from_a_tiff_like_container(tmp_path: Path) -> None:
    # Panasonic RW2 and Olympus ORF are TIFF-like (magic "IIU\0", "IIRO", ...) but tifffile does not
    # open them, and rawpy does not expose LibRaw's make and model: IFD0 is read directly.
    make, model = b"Panasonic\x00", b"DMC-LX3\x00"
    ifd = struct.pack("<H", 2) + struct.pack("<HHII", 271, 2, len(make), 38)
    ifd += struct.pack("<HHII", 272, 2, len(model), 38 + len(make))
    data = b"IIU\x00" + struct.pack("<I", 8) + ifd + struct.pack("<I", 0) + make + model
    assert len(b"IIU\x00" + struct.pack("<I", 8) + ifd + struct.pack("<I", 0)) == 38
    path = tmp_path / "P1000001.RW2"
    path.write_bytes(data)
    assert container_make_model(str(path)) == ("Panasonic", "DMC-LX3")
    path.write_bytes(data[:20])  # cut inside IFD0: nothing, not an error
    assert container_make_model(str(path)) == (None, None)
    path.write_bytes(b"II*\x00" + data[4:])  # a plain TIFF is tifffile's to read
    assert container_make_model(str(path)) == (None, None)


def test_a_file_libraw_reports_damaged_while_decoding_it_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """LibRaw zero-fills what it cannot read and says so only on its stderr: that report refuses the file."""
    path = tmp_path / "IMG_0001.dng"
    write_dng(path, _raw())
    real = rawpy.RawPy

    class Reporting:
        """LibRaw decoding a file with a corrupt block: its printed report, and pixels all the same."""

        def __init__(self) -> None:
            self._raw = real()

        def __getattr__(self, name: str):  # noqa: ANN204
            if name in ("raw_image", "raw_image_visible"):
                os.write(2, f"{path}: data corrupted at 1378\n".encode())
            return getattr(self._raw, name)

    monkeypatch.setattr(rawpy, "RawPy", Reporting)
    err = _expect_error(path, "pixel data damaged or cut short")
    assert "(LibRaw: data corrupted at 1378)" in str(err)
