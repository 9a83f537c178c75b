"""Tests of rawnerf.isp: DNG colour maths, pixel stages, the develop, writers, inputs.

Oracles: colour-hdri's DNG functions for the matrix maths, colour's sRGB
functions for the transfer curves, rawpy/LibRaw for the develop of the real
camera file, and exact round trips through synthetic DNGs (:mod:`bench.colour_oracle`).
"""

from __future__ import annotations

import dataclasses
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.colour_oracle import camera_from_rec709, colour_chart, load_colour, raw_from_rec709
from rawnerf.isp import (
    ColourTransform,
    DevelopParams,
    DevelopPlan,
    OutputOptions,
    apply_white_balance,
    auto_exposure_gain,
    camera_to_rec709,
    classify_input,
    clip_highlights,
    colour_transform_from_matrix,
    colour_transform_from_neutral,
    daylight_neutral,
    develop_display,
    develop_display_codes,
    develop_linear,
    encode_png,
    expand_inputs,
    exposure_gain,
    gray_world_means,
    linear_to_display_srgb,
    linear_to_srgb,
    load_input,
    orient,
    output_format,
    plan_develop,
    quantize,
    srgb_to_linear,
    tonemap_aces,
    tonemap_reinhard,
    white_xy_from_neutral,
    write_developed,
    write_display_image,
)
from rawnerf.isp.colour_dng import (
    D50_XY,
    D65_XY,
    BRADFORD,
    DngProfile,
    LIGHT_SOURCE_CCT,
    bradford,
    calibration_weight,
    camera_from_xyz,
    illuminant_cct,
    neutral_from_white_xy,
    profile_from_metadata,
    rec709_from_xyz_d50,
    xy_to_cct,
    xyz_d50_from_camera,
    xyz_from_rec709,
)
from rawnerf.isp.stages import linear_to_display_codes
from rawnerf.rawio import Metadata, RawnerfError, bin_bayer, read_exr, read_raw, write_dng

colour = load_colour()
import colour_hdri  # noqa: E402  (after load_colour, which silences colour's matplotlib notice)

#: LibRaw's table ColorMatrix (XYZ -> camera, D65) of the Sony ILCE-7RM3: a realistic matrix.
CM_D65 = np.array([[0.664, -0.1847, -0.0503], [-0.5238, 1.301, 0.2474], [-0.0993, 0.1673, 0.6527]])
#: A made-up but plausible matrix for illuminant A.
CM_A = CM_D65 @ np.array([[1.06, 0.03, -0.02], [0.02, 0.96, 0.015], [-0.03, 0.05, 1.12]])
CC_1 = np.diag([1.02, 1.0, 0.97])
CC_2 = np.diag([1.01, 1.0, 0.99])
AB = np.array([1.0, 1.0, 1.05])


def dual_metadata(**changes) -> Metadata:
    fields = dict(
        color_matrix_1=CM_A.astype(np.float32),
        calibration_illuminant_1=17,
        color_matrix_2=CM_D65.astype(np.float32),
        calibration_illuminant_2=21,
        as_shot_neutral=np.array([0.55, 1.0, 0.62], np.float32),
        make="rawnerf",
        model="test",
        is_dng=True,
        matrix_source="dng",
    )
    fields.update(changes)
    return Metadata(**fields)


def identity_plan(**changes) -> DevelopPlan:
    return DevelopPlan(colour=ColourTransform.identity(), **changes)


def hdri_xy(neutral, cm1, cm2, cc1=np.eye(3), cc2=np.eye(3), ab=np.ones(3)):
    return colour_hdri.camera_neutral_to_xy(np.asarray(neutral, np.float64), 2850, 6500, cm1, cm2, cc1, cc2, ab)


# --- DNG colour maths ------------------------------------------------------------------------------


def test_illuminant_temperatures_follow_the_dng_table():
    from colour_hdri.models.datasets.dng import CCT_ILLUMINANTS_ADOBEDNG, LIGHT_SOURCE_TAG_TO_DNG_ILLUMINANTS

    for code, name in LIGHT_SOURCE_TAG_TO_DNG_ILLUMINANTS.items():
        expected = CCT_ILLUMINANTS_ADOBEDNG.get(name)
        assert illuminant_cct(code) == expected, (code, name)
    known = {code for code, name in LIGHT_SOURCE_TAG_TO_DNG_ILLUMINANTS.items() if name in CCT_ILLUMINANTS_ADOBEDNG}
    assert set(LIGHT_SOURCE_CCT) == known
    assert illuminant_cct(21) == 6500.0 and illuminant_cct(17) == 2850.0
    assert illuminant_cct(0) is None and illuminant_cct(None) is None


def test_cct_is_robertsons_and_within_0_06_mired_of_the_exact_cct():
    from colour.temperature import CCT_to_uv_Ohno2013, uv_to_CCT_Robertson1968

    def xy_of(uv):
        d = 2 * uv[..., 0] - 8 * uv[..., 1] + 4
        return np.stack([3 * uv[..., 0] / d, 2 * uv[..., 1] / d], axis=-1)

    # Every 5 K over 2000-10000 K, on the locus and at Duv +-0.005, +-0.01 (the docstring's
    # figures, 0.049 and 0.058 mired, come from the same check every 1 K).
    cct = np.arange(2000.0, 10000.1, 5.0)
    for duv, bound in ((0.0, 0.050), (0.005, 0.059), (-0.005, 0.059), (0.01, 0.059), (-0.01, 0.059)):
        uv = np.asarray(CCT_to_uv_Ohno2013(np.stack([cct, np.full_like(cct, duv)], axis=-1)))
        ours = np.array([xy_to_cct(p) for p in xy_of(uv)])
        np.testing.assert_allclose(ours, uv_to_CCT_Robertson1968(uv)[:, 0], rtol=1e-12)
        assert np.max(np.abs(1e6 / ours - 1e6 / cct)) < bound, duv
    assert xy_to_cct(np.array(D65_XY)) == pytest.approx(6503.7, abs=0.1)
    # Beyond the ends of Robertson's table (10 and 600 mired) the answer is the table's end.
    assert xy_to_cct(np.array([0.2, 0.2])) == pytest.approx(1e5)
    assert xy_to_cct(np.array([0.6, 0.38])) == pytest.approx(1e6 / 600)


def test_bradford_and_rec709_matrices_match_colour():
    from colour.adaptation import CHROMATIC_ADAPTATION_TRANSFORMS, matrix_chromatic_adaptation_VonKries

    np.testing.assert_array_equal(np.array(BRADFORD), CHROMATIC_ADAPTATION_TRANSFORMS["Bradford"])
    for a, b in ((D50_XY, D65_XY), ((0.4476, 0.4074), D50_XY)):
        xyz = [np.array([p[0] / p[1], 1.0, (1 - p[0] - p[1]) / p[1]]) for p in (a, b)]
        expected = matrix_chromatic_adaptation_VonKries(xyz[0], xyz[1], transform="Bradford")
        np.testing.assert_allclose(bradford(a, b), expected, atol=1e-12)
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    derived = colour.normalised_primary_matrix(srgb.primaries, srgb.whitepoint)
    np.testing.assert_allclose(xyz_from_rec709(), derived, atol=1e-12)
    np.testing.assert_allclose(xyz_from_rec709(), srgb.matrix_RGB_to_XYZ, atol=1e-4)  # the IEC table, 4 decimals


def test_calibration_weight_is_linear_in_mired_and_clamped_in_either_order():
    assert calibration_weight(2850, 2850, 6500) == 1.0
    assert calibration_weight(6500, 2850, 6500) == 0.0
    mid = 1e6 / (0.5 * (1e6 / 2850 + 1e6 / 6500))
    assert calibration_weight(mid, 2850, 6500) == pytest.approx(0.5, abs=1e-12)
    assert calibration_weight(2000, 2850, 6500) == 1.0 and calibration_weight(9000, 2850, 6500) == 0.0
    # D65 stored first: the weight of calibration 1 is the complement.
    assert calibration_weight(mid, 6500, 2850) == pytest.approx(0.5, abs=1e-12)
    assert calibration_weight(4000, 6500, 2850) == pytest.approx(1 - calibration_weight(4000, 2850, 6500), abs=1e-12)
    assert calibration_weight(float("nan"), 2850, 6500) == 0.0


def test_white_xy_from_neutral_matches_colour_hdri():
    neutral = np.array([0.55, 1.0, 0.62])
    meta = dual_metadata(
        camera_calibration_1=CC_1.astype(np.float32),
        camera_calibration_2=CC_2.astype(np.float32),
        analog_balance=AB.astype(np.float32),
    )
    ours = white_xy_from_neutral(profile_from_metadata(meta), neutral)
    cm1, cm2 = (meta.color_matrix_1.astype(np.float64), meta.color_matrix_2.astype(np.float64))
    fields = ("camera_calibration_1", "camera_calibration_2", "analog_balance")
    stored = [getattr(meta, f).astype(np.float64) for f in fields]  # the float32 values the profile holds
    expected = hdri_xy(neutral, cm1, cm2, *stored)
    np.testing.assert_allclose(ours, expected, atol=2e-7)
    # The same profile stored the other way round (D65 first) gives the same white.
    swapped = dual_metadata(
        color_matrix_1=meta.color_matrix_2, calibration_illuminant_1=21,
        color_matrix_2=meta.color_matrix_1, calibration_illuminant_2=17,
        camera_calibration_1=CC_2.astype(np.float32), camera_calibration_2=CC_1.astype(np.float32),
        analog_balance=AB.astype(np.float32),
    )  # fmt: skip
    np.testing.assert_allclose(white_xy_from_neutral(profile_from_metadata(swapped), neutral), ours, atol=1e-10)


def test_neutral_and_white_xy_are_inverse():
    profile = profile_from_metadata(dual_metadata())
    xy = np.array([0.4, 0.39])
    neutral = neutral_from_white_xy(profile, xy)
    assert neutral[1] == 1.0
    np.testing.assert_allclose(white_xy_from_neutral(profile, neutral), xy, atol=1e-7)


def test_camera_to_xyz_without_forward_matrix_matches_colour_hdri():
    meta = dual_metadata(camera_calibration_1=CC_1.astype(np.float32), analog_balance=AB.astype(np.float32))
    profile = profile_from_metadata(meta)
    neutral = np.array([0.5, 1.0, 0.7])
    xy = white_xy_from_neutral(profile, neutral)
    ours, method = xyz_d50_from_camera(profile, neutral, xy)
    cm1, cm2 = meta.color_matrix_1.astype(np.float64), meta.color_matrix_2.astype(np.float64)
    eye = np.eye(3)
    cc1, ab = meta.camera_calibration_1.astype(np.float64), meta.analog_balance.astype(np.float64)  # as stored
    expected = colour_hdri.matrix_camera_space_to_XYZ(xy, 2850, 6500, cm1, cm2, cc1, eye, ab, eye, eye)
    assert method == "color-matrix"
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-12)


def test_camera_to_xyz_with_forward_matrices_matches_colour_hdri():
    d50 = np.array([D50_XY[0] / D50_XY[1], 1.0, (1 - sum(D50_XY)) / D50_XY[1]])
    fm = np.array([[0.70, 0.17, 0.09], [0.28, 0.80, -0.08], [0.02, -0.20, 1.00]])
    fm1 = np.diag(d50 / fm.sum(axis=1)) @ fm  # (1, 1, 1) -> D50, as the spec requires
    fm2 = np.diag(d50 / (fm @ [1.0, 1.02, 0.97])) @ fm @ np.diag([1.0, 1.02, 0.97])
    meta = dual_metadata(forward_matrix_1=fm1.astype(np.float32), forward_matrix_2=fm2.astype(np.float32),
                         camera_calibration_2=CC_2.astype(np.float32))  # fmt: skip
    profile = profile_from_metadata(meta)
    neutral = np.array([0.5, 1.0, 0.7])
    xy = white_xy_from_neutral(profile, neutral)
    ours, method = xyz_d50_from_camera(profile, neutral, xy)
    cm1, cm2 = meta.color_matrix_1.astype(np.float64), meta.color_matrix_2.astype(np.float64)
    f1, f2 = meta.forward_matrix_1.astype(np.float64), meta.forward_matrix_2.astype(np.float64)
    expected = colour_hdri.matrix_camera_space_to_XYZ(xy, 2850, 6500, cm1, cm2, np.eye(3), CC_2, np.ones(3), f1, f2)
    assert method == "forward-matrix"
    np.testing.assert_allclose(ours, expected, rtol=2e-6, atol=1e-7)
    # Either way the camera neutral lands on D50.
    np.testing.assert_allclose(ours @ neutral, d50, rtol=1e-6)


#: colour-hdri's DNG test profile and vectors (colour_hdri/models/tests/test_adobe_dng.py: a
#: Canon EOS 5D Mark II, A and D65 calibrations, identical CameraCalibrations and ForwardMatrices).
HDRI_CM_1 = np.array([[0.5309, -0.0229, -0.0336], [-0.6241, 1.3265, 0.3337], [-0.0817, 0.1215, 0.6664]])
HDRI_CM_2 = np.array([[0.4716, 0.0603, -0.0830], [-0.7798, 1.5474, 0.2480], [-0.1496, 0.1937, 0.6651]])
HDRI_CC = np.diag([0.9603, 1.0, 0.9664])
HDRI_FM = np.array([[0.8924, -0.1041, 0.1760], [0.4351, 0.6621, -0.0972], [0.0505, -0.1562, 0.9308]])
HDRI_XY = np.array([0.32816244, 0.34698169])


def hdri_profile(cms, ccs=(np.eye(3), np.eye(3)), fms=()) -> DngProfile:
    """A float64 profile straight from colour-hdri's matrices (Metadata would hold them as float32)."""
    n = len(cms)
    return DngProfile(tuple(cms), tuple(ccs[:n]), tuple(fms[:n]), (2850.0, 6500.0)[:n], np.ones(3), "colour-hdri")


def test_colour_hdri_test_vectors():
    both = hdri_profile((HDRI_CM_1, HDRI_CM_2))
    # camera_neutral_to_xy and xy_to_camera_neutral: one white, three profiles, three neutrals.
    cases = (
        (both, [0.41306999, 1.0, 0.64646500]),
        (hdri_profile((HDRI_CM_1,)), [0.42696744, 1.0, 0.63712786]),  # colour-hdri's ColorMatrix2 = identity
        (hdri_profile((HDRI_CM_1, HDRI_CM_2), (HDRI_CC, HDRI_CC)), [0.39667111, 1.0, 0.62474378]),
    )
    for profile, neutral in cases:
        np.testing.assert_allclose(white_xy_from_neutral(profile, np.array(neutral)), HDRI_XY, atol=1e-7)
        np.testing.assert_allclose(neutral_from_white_xy(profile, HDRI_XY), neutral, atol=1e-7)
    # matrix_XYZ_to_camera_space: the ColorMatrix interpolated at that white (8 decimals given).
    expected = [[0.47823951, 0.05098453, -0.07746894], [-0.76236708, 1.52266698, 0.25759538],
                [-0.14199759, 0.18561614, 0.66524555]]  # fmt: skip
    np.testing.assert_allclose(camera_from_xyz(both, HDRI_XY), expected, atol=1e-8)
    # matrix_camera_space_to_XYZ without ForwardMatrix (colour-hdri's identity means none).
    neutral = np.array(cases[0][1])
    ours, method = xyz_d50_from_camera(both, neutral, HDRI_XY)
    expected = [[2.08092549, -0.08875351, 0.23804475], [1.00983630, 0.63301091, -0.14108066],
                [0.13472434, -0.17097714, 1.40232276]]  # fmt: skip
    assert method == "color-matrix"
    np.testing.assert_allclose(ours, expected, atol=1e-7)
    # With the ForwardMatrix: its rows sum to D50 only to 4 decimals, and ours rescales them
    # exactly (xyz_d50_from_camera), which moves the result by up to 6e-6 relative.
    ours, method = xyz_d50_from_camera(hdri_profile((HDRI_CM_1, HDRI_CM_2), fms=(HDRI_FM, HDRI_FM)), neutral, HDRI_XY)
    expected = [[2.16040871, -0.10410000, 0.27224985], [1.05333240, 0.66210000, -0.15035617],
                [0.12225531, -0.15620000, 1.43983046]]  # fmt: skip
    assert method == "forward-matrix"
    np.testing.assert_allclose(ours, expected, rtol=7e-6)


def test_interpolated_matrices_match_colour_hdri_over_2000_to_10000_k():
    # The same CCT (Robertson's) gives the same calibration weight, so the same matrices, for any white.
    d50 = np.array([D50_XY[0] / D50_XY[1], 1.0, (1 - sum(D50_XY)) / D50_XY[1]])
    fm_2 = HDRI_FM @ np.diag([1.0, 1.02, 0.97])
    fms = [np.diag(d50 / (f @ np.ones(3))) @ f for f in (HDRI_FM, fm_2)]  # rows summing to D50 exactly
    cms, ccs, eye = (HDRI_CM_1, HDRI_CM_2), (HDRI_CC, np.diag([1.01, 1.0, 0.99])), np.eye(3)
    plain, forward = hdri_profile(cms, ccs), hdri_profile(cms, ccs, fms)
    args = (2850, 6500, *cms, *ccs, np.ones(3))
    for cct in np.geomspace(2000.0, 10000.0, 15):
        for duv in (-0.01, 0.0, 0.01):
            xy = np.asarray(colour.UCS_uv_to_xy(colour.temperature.CCT_to_uv_Ohno2013(np.array([cct, duv]))))
            neutral = neutral_from_white_xy(plain, xy)
            to_xyz = colour_hdri.matrix_camera_space_to_XYZ
            pairs = (
                (neutral, colour_hdri.xy_to_camera_neutral(xy, *args)),
                (camera_from_xyz(plain, xy), colour_hdri.matrix_XYZ_to_camera_space(xy, *args)),
                (xyz_d50_from_camera(plain, neutral, xy)[0], to_xyz(xy, *args, eye, eye)),
                (xyz_d50_from_camera(forward, neutral, xy)[0], to_xyz(xy, *args, *fms)),
            )
            for ours, theirs in pairs:
                np.testing.assert_allclose(ours, theirs, atol=1e-12, err_msg=f"{cct:.0f} K, Duv {duv}")


def test_colour_transform_maps_the_neutral_to_white_with_smallest_gain_one():
    neutral = np.array([0.55, 1.0, 0.62])
    tx = colour_transform_from_neutral(dual_metadata(), neutral)
    assert tx.wb_gains.dtype == np.float32 and tx.rec709_from_camera.dtype == np.float32
    np.testing.assert_allclose(tx.wb_gains, [1 / 0.55, 1.0, 1 / 0.62], rtol=1e-6)
    np.testing.assert_allclose(tx.rec709_from_camera @ np.ones(3), np.ones(3), atol=1e-6)
    white = tx.rec709_from_raw_camera() @ neutral.astype(np.float32)
    np.testing.assert_allclose(white, np.ones(3), atol=1e-6)
    assert tx.method == "color-matrix" and 2850 < tx.cct_k < 6500


def test_single_d65_matrix_at_d65_equals_the_camera_space_shortcut():
    # With one D65 matrix and a D65 white the DNG path and LibRaw's shortcut are the same.
    meta = Metadata(color_matrix_1=CM_D65.astype(np.float32), calibration_illuminant_1=21)
    neutral = daylight_neutral(meta)
    dng = colour_transform_from_neutral(meta, neutral)
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    cam_rgb = CM_D65 @ colour.normalised_primary_matrix(srgb.primaries, srgb.whitepoint)
    shortcut = np.linalg.inv(cam_rgb / cam_rgb.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(dng.rec709_from_camera, shortcut, atol=2e-5)
    np.testing.assert_allclose(dng.white_xy, D65_XY, atol=1e-6)


def test_daylight_neutral_of_the_sony_matrix_matches_libraw():
    # rawpy's daylight_whitebalance for the ILCE-7RM3 file: [2.55334, 0.932383, 1.276165].
    libraw = np.array([0.932383, 0.932383, 0.932383]) / np.array([2.553340, 0.932383, 1.276165])
    ours = daylight_neutral(Metadata(color_matrix_1=CM_D65.astype(np.float32), calibration_illuminant_1=21))
    np.testing.assert_allclose(ours, libraw, rtol=5e-4)


def test_rec709_from_xyz_d50_sends_d50_to_white():
    d50 = np.array([D50_XY[0] / D50_XY[1], 1.0, (1 - sum(D50_XY)) / D50_XY[1]])
    np.testing.assert_allclose(rec709_from_xyz_d50() @ d50, np.ones(3), atol=1e-12)


@pytest.mark.parametrize("neutral", [[0.5, 0.0, 0.7], [0.5, -1.0, 0.7], [np.nan, 1.0, 0.7], [1.0, 1.0]])
def test_unusable_neutral_is_a_clear_error(neutral):
    with pytest.raises(RawnerfError, match="zero or negative|finite positive"):
        colour_transform_from_neutral(dual_metadata(), np.array(neutral), source="shot.dng")


def test_singular_or_missing_matrix_is_a_clear_error():
    singular = CM_D65.copy()
    singular[2] = singular[0] + singular[1]
    with pytest.raises(RawnerfError, match=r"shot\.dng: ColorMatrix1 .* is singular"):
        meta = Metadata(color_matrix_1=singular.astype(np.float32), calibration_illuminant_1=21)
        profile_from_metadata(meta, "shot.dng")
    bad = CM_D65.copy()
    bad[0, 0] = np.inf
    with pytest.raises(RawnerfError, match="finite 3x3"):
        profile_from_metadata(Metadata(color_matrix_1=bad.astype(np.float32), calibration_illuminant_1=21))
    with pytest.raises(RawnerfError, match="no colour matrix"):
        profile_from_metadata(Metadata(), "x.arw")
    with pytest.raises(RawnerfError, match="singular"):
        colour_transform_from_matrix(np.ones((3, 3)), np.ones(3))


# --- transfer curves -------------------------------------------------------------------------------

GRID = np.concatenate([np.linspace(-0.2, 1.5, 2001), [0.0, 0.0031308, 0.04045, 1.0, 4.0]]).astype(np.float32)


def test_srgb_encoding_and_decoding_match_colour():
    grid64 = GRID.astype(np.float64)
    np.testing.assert_allclose(linear_to_srgb(GRID), colour.models.eotf_inverse_sRGB(grid64), atol=3e-7)
    np.testing.assert_allclose(srgb_to_linear(GRID), colour.models.eotf_sRGB(grid64), atol=3e-6, rtol=2e-6)
    assert linear_to_srgb(GRID).dtype == np.float32 and srgb_to_linear(GRID).dtype == np.float32
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(GRID)), GRID, atol=2e-6, rtol=2e-6)
    assert linear_to_srgb(np.float32(0.0)) == 0.0 and linear_to_srgb(np.float32(1.0)) == pytest.approx(1.0, abs=1e-7)


def test_display_encoding_by_table_matches_the_formula():
    x = np.concatenate([GRID, np.geomspace(1e-38, 1.0, 20001).astype(np.float32), np.float32([-0.0, 1e-45])])
    exact = colour.models.eotf_inverse_sRGB(np.clip(x.astype(np.float64), 0, 1))
    ours = linear_to_display_srgb(x)
    assert ours.dtype == np.float32
    np.testing.assert_allclose(ours, exact, atol=3e-7)
    assert ours[-2] == 0.0  # -0.0 must not index the table from its end


@pytest.mark.parametrize("bits", [8, 16])
def test_display_codes_round_to_nearest(bits):
    x = np.random.default_rng(1).random(200_000, dtype=np.float32) * np.float32(1.2) - np.float32(0.1)
    top = 2**bits - 1
    exact = np.floor(colour.models.eotf_inverse_sRGB(np.clip(x.astype(np.float64), 0, 1)) * top + 0.5)
    for codes in (linear_to_display_codes(x, bits), quantize(linear_to_display_srgb(x), bits)):
        assert codes.dtype == (np.uint8 if bits == 8 else np.uint16)
        diff = np.abs(codes.astype(np.int64) - exact)
        assert diff.max() <= 1 and np.mean(diff) < 5e-3  # float32 ties near a boundary
    assert linear_to_display_codes(np.float32([0.0, 1.0, 7.0, -3.0]), bits).tolist() == [0, top, top, 0]


# --- pixel stages ----------------------------------------------------------------------------------


def test_white_balance_multiplies_each_channel_in_any_layout():
    rgb = np.random.default_rng(2).random((5, 7, 3), dtype=np.float32)
    gains = np.array([2.0, 1.0, 1.5], np.float32)
    expected = rgb * gains.reshape(1, 1, 3)
    np.testing.assert_array_equal(apply_white_balance(rgb, gains), expected)
    np.testing.assert_array_equal(apply_white_balance(rgb[:, ::2], gains), expected[:, ::2])  # not contiguous
    np.testing.assert_array_equal(apply_white_balance(rgb[0, 0], gains), expected[0, 0])


def test_clip_highlights_only_touches_saturated_pixels():
    rgb = np.array([[[2.4, 1.0, 1.5], [1.3, 0.5, 0.2]]], np.float32)
    sat = np.array([[True, False]])
    out = clip_highlights(rgb, sat, 1.0)
    np.testing.assert_array_equal(out, np.float32([[[1.0, 1.0, 1.0], [1.3, 0.5, 0.2]]]))
    np.testing.assert_array_equal(rgb, np.float32([[[2.4, 1.0, 1.5], [1.3, 0.5, 0.2]]]))  # input unchanged


def test_exposure_gains_and_their_limits():
    assert exposure_gain(1.0) == 2.0 and exposure_gain(-20.0) == 2.0**-20
    assert exposure_gain(20.0, baseline_exposure=0.5) == 2.0**20.5
    for ev in (float("nan"), float("inf"), 65.0):
        with pytest.raises(RawnerfError, match="EV"):
            exposure_gain(ev)


def test_auto_exposure_maps_the_percentile_to_white():
    rgb = np.random.default_rng(3).random((40, 30, 3), dtype=np.float32) * np.float32(0.2)
    gain = auto_exposure_gain(rgb, 97.0)
    assert gain.dtype == np.float32
    assert float(gain) * float(np.percentile(rgb, 97)) == pytest.approx(1.0, rel=1e-6)
    assert float(auto_exposure_gain(np.zeros((4, 4, 3), np.float32))) == 1.0
    with pytest.raises(RawnerfError, match="percentile"):
        auto_exposure_gain(rgb, 0.0)


def test_reinhard_keeps_hue_and_maps_its_white_to_one():
    rgb = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.05], [4.0, 4.0, 4.0], [3.0, 1.0, 0.5]], np.float32)
    out = tonemap_reinhard(rgb, white=4.0)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0], 0.0)
    np.testing.assert_allclose(out[2], 1.0, rtol=1e-6)
    for k in (1, 3):
        np.testing.assert_allclose(out[k] / out[k][1], rgb[k] / rgb[k][1], rtol=1e-6)  # same ratios
    y = rgb[1] @ np.float32([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(out[1], rgb[1] * (1 + y / 16) / (1 + y), rtol=1e-6)


def test_aces_fit_values():
    out = tonemap_aces(np.float32([0.0, 1.0, 100.0, -1.0]))
    at_100 = (251.0 * 100 + 3) / (243.0 * 100 + 59 + 0.14 / 100)
    np.testing.assert_allclose(out, [0.0, 2.54 / 3.16, at_100, 0.0], rtol=1e-5)


def test_gray_world_means_skip_saturated_pixels():
    rgb = np.ones((2, 2, 3), np.float32) * np.float32([0.2, 0.4, 0.3])
    rgb[0, 0] = [1.0, 1.0, 1.0]
    sat = np.zeros((2, 2), bool)
    sat[0, 0] = True
    np.testing.assert_allclose(gray_world_means(rgb, sat), [0.2, 0.4, 0.3], rtol=1e-6)
    np.testing.assert_allclose(gray_world_means(rgb), [0.4, 0.55, 0.475], rtol=1e-6)


def test_orient_matches_exif_definitions():
    img = np.arange(2 * 3 * 1, dtype=np.float32).reshape(2, 3, 1)  # [[0 1 2] [3 4 5]]
    expected = {
        1: [[0, 1, 2], [3, 4, 5]],
        2: [[2, 1, 0], [5, 4, 3]],
        3: [[5, 4, 3], [2, 1, 0]],
        4: [[3, 4, 5], [0, 1, 2]],
        5: [[0, 3], [1, 4], [2, 5]],
        6: [[3, 0], [4, 1], [5, 2]],  # the top row becomes the right column
        7: [[5, 2], [4, 1], [3, 0]],
        8: [[2, 5], [1, 4], [0, 3]],
    }
    for code, want in expected.items():
        assert orient(img, code)[..., 0].tolist() == want, code
    with pytest.raises(RawnerfError, match="orientation"):
        orient(img, 9)


def test_stages_give_the_same_numbers_in_jax_under_jit():
    rng = np.random.default_rng(4)
    rgb = rng.random((6, 10, 3), dtype=np.float32) * np.float32(1.6) - np.float32(0.1)
    sat = np.zeros((6, 10), bool)
    sat[1, 2] = sat[4, 7] = True
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    for tonemap in ("none", "reinhard", "aces"):
        plan = DevelopPlan(colour=tx, exposure_gain=1.7, tonemap=tonemap)
        expected = develop_display(rgb, plan, sat)
        jitted = jax.jit(lambda v, s, p=plan: develop_display(v, p, s))
        got = jitted(jnp.asarray(rgb), jnp.asarray(sat))
        assert isinstance(got, jax.Array) and got.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(got), expected, atol=1e-6)
    linear = develop_linear(jnp.asarray(rgb), plan)
    np.testing.assert_allclose(np.asarray(linear), develop_linear(rgb, plan), rtol=1e-6, atol=1e-6)
    codes = develop_display_codes(jnp.asarray(rgb), plan, 16, jnp.asarray(sat))
    assert np.abs(np.asarray(codes).astype(int) - develop_display_codes(rgb, plan, 16, sat)).max() <= 1
    assert float(auto_exposure_gain(jnp.asarray(rgb))) == pytest.approx(float(auto_exposure_gain(rgb)), rel=1e-6)
    for code in range(1, 9):
        np.testing.assert_array_equal(np.asarray(orient(jnp.asarray(rgb), code)), orient(rgb, code))
    grad = jax.grad(lambda v: jnp.sum(develop_display(v, DevelopPlan(colour=tx))))(jnp.asarray(rgb))
    assert bool(jnp.all(jnp.isfinite(grad)))


# --- the develop -----------------------------------------------------------------------------------


def test_develop_linear_is_one_matrix_and_display_encodes_it():
    rgb = np.random.default_rng(5).random((3000, 9, 3), dtype=np.float32)  # several row bands
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    plan = DevelopPlan(colour=tx, exposure_gain=0.8)
    expected = camera_to_rec709(apply_white_balance(rgb, tx.wb_gains), tx.rec709_from_camera) * np.float32(0.8)
    linear = develop_linear(rgb, plan)
    assert linear.dtype == np.float32 and linear.shape == rgb.shape
    np.testing.assert_allclose(linear, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(develop_display(rgb, plan), linear_to_srgb(np.clip(expected, 0, 1)), atol=2e-6)


def test_blown_highlights_become_white_only_for_display():
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    rgb = np.array([[[1.0, 1.0, 1.0], [0.5, 0.9, 0.3]]], np.float32)
    sat = np.array([[True, False]])
    plan = DevelopPlan(colour=tx)
    display = develop_display(rgb, plan, sat)
    np.testing.assert_allclose(display[0, 0], 1.0, atol=1e-6)  # neutral white, not magenta
    np.testing.assert_allclose(display[0, 1], develop_display(rgb, plan)[0, 1], atol=0)  # unsaturated untouched
    linear = develop_linear(rgb, plan)
    assert linear[0, 0].max() > 1.2  # the EXR keeps the unclipped (tinted) values


def test_numerical_extremes():
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    rgb = np.array([[[0.0, 0.0, 0.0], [-0.01, -0.02, -0.005], [1e4, 1e4, 1e4], [0.02, 0.03, 0.01]]], np.float32)
    for ev in (-20.0, 0.0, 20.0):
        plan = plan_develop(rgb, None, DevelopParams(ev=ev, auto_exposure_percentile=None), colour=tx)
        assert plan.exposure_gain == 2.0**ev
        linear = develop_linear(rgb, plan)
        display = develop_display(rgb, plan)
        assert np.all(np.isfinite(linear)) and np.all(np.isfinite(display))
        assert display.min() >= 0.0 and display.max() <= 1.0
        np.testing.assert_array_equal(display[0, 0], 0.0)  # exact zero stays black
        np.testing.assert_array_equal(display[0, 1], 0.0)  # below black is black on screen
        assert linear[0, 1].min() < 0  # ... and kept negative in linear
    assert develop_display(rgb, plan)[0, 2].tolist() == [1.0, 1.0, 1.0]
    expected = 1e4 * 2.0**20 * (tx.rec709_from_raw_camera() @ np.ones(3))
    np.testing.assert_allclose(develop_linear(rgb, plan)[0, 2], expected, rtol=1e-5)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_and_inf_pixels_are_refused(bad):
    rgb = np.zeros((4, 4, 3), np.float32)
    rgb[1, 2, 0] = bad
    with pytest.raises(RawnerfError, match=r"frame\.dng: 1 pixel values are NaN or Inf"):
        plan_develop(rgb, dual_metadata(), DevelopParams(), source="frame.dng")


def test_wrong_pixel_types_are_refused():
    with pytest.raises(RawnerfError, match="float32"):
        plan_develop(np.zeros((4, 4, 3)), dual_metadata(), DevelopParams())
    with pytest.raises(RawnerfError, match="RGB"):
        plan_develop(np.zeros((4, 4), np.float32), dual_metadata(), DevelopParams())


def test_develop_params_are_validated():
    with pytest.raises(RawnerfError, match="three positive gains"):
        DevelopParams(white_balance="custom")
    with pytest.raises(RawnerfError, match="three positive gains"):
        DevelopParams(white_balance="custom", wb_gains=(2.0, 0.0, 1.0))
    with pytest.raises(RawnerfError, match="only used"):
        DevelopParams(wb_gains=(2.0, 1.0, 1.0))
    with pytest.raises(RawnerfError, match="percentile"):
        DevelopParams(auto_exposure_percentile=120.0)
    with pytest.raises(RawnerfError, match="tone map"):
        DevelopParams(tonemap="magic")  # type: ignore[arg-type]


def test_white_balance_choices():
    rgb = np.ones((8, 8, 3), np.float32) * np.float32([0.3, 0.6, 0.4])
    meta = dual_metadata()
    as_shot = plan_develop(rgb, meta, DevelopParams()).colour
    np.testing.assert_allclose(as_shot.wb_gains, [1 / 0.55, 1.0, 1 / 0.62], rtol=1e-6)
    auto = plan_develop(rgb, meta, DevelopParams(white_balance="auto")).colour
    np.testing.assert_allclose(auto.wb_gains, [2.0, 1.0, 1.5], rtol=1e-5)
    custom = plan_develop(rgb, meta, DevelopParams(white_balance="custom", wb_gains=(2.5, 1.25, 1.5))).colour
    np.testing.assert_allclose(custom.wb_gains, [2.0, 1.0, 1.2], rtol=1e-6)
    daylight = plan_develop(rgb, meta, DevelopParams(white_balance="daylight")).colour
    np.testing.assert_allclose(daylight.white_xy, D65_XY, atol=1e-6)
    no_white = plan_develop(rgb, dataclasses.replace(meta, as_shot_neutral=None), DevelopParams()).colour
    assert no_white.white_balance.startswith("daylight")
    from_xy = dataclasses.replace(meta, as_shot_neutral=None, as_shot_white_xy=np.float32([0.4, 0.39]))
    np.testing.assert_allclose(plan_develop(rgb, from_xy, DevelopParams()).colour.white_xy, [0.4, 0.39], atol=1e-6)
    dark = rgb.copy()
    dark[..., 2] = -0.01
    with pytest.raises(RawnerfError, match="gray-world"):
        plan_develop(dark, meta, DevelopParams(white_balance="auto"), source="dark.dng")


def test_auto_exposure_is_measured_on_the_linear_image_and_ev_adds():
    rgb = np.random.default_rng(6).random((64, 64, 3), dtype=np.float32) * np.float32(0.05)
    meta = dual_metadata(baseline_exposure=1.5)
    plan = plan_develop(rgb, meta, DevelopParams())
    linear = develop_linear(rgb, plan)
    assert float(np.percentile(linear, 97)) == pytest.approx(1.0, rel=1e-5)
    brighter = plan_develop(rgb, meta, DevelopParams(ev=1.0))
    assert brighter.exposure_gain == pytest.approx(2 * plan.exposure_gain, rel=1e-6)
    fixed = plan_develop(rgb, meta, DevelopParams(auto_exposure_percentile=None, ev=-0.5))
    assert fixed.exposure_gain == pytest.approx(2.0**1.0)  # BaselineExposure 1.5 + EV -0.5


@pytest.fixture(scope="module")
def chart() -> np.ndarray:
    return colour_chart(48, 72)


@pytest.mark.parametrize("case", ["dual-3200K", "forward-5500K", "d65-first"])
def test_synthetic_dng_round_trip_recovers_the_scene(tmp_path, chart, case):
    fm = np.array([[0.70, 0.17, 0.09], [0.28, 0.80, -0.08], [0.02, -0.20, 1.00]])
    d50 = np.array([D50_XY[0] / D50_XY[1], 1.0, (1 - sum(D50_XY)) / D50_XY[1]])
    fm = np.diag(d50 / fm.sum(axis=1)) @ fm
    metas = {
        "dual-3200K": (dual_metadata(), colour.CCT_to_xy(3200, method="Kang 2002")),
        "forward-5500K": (
            dual_metadata(forward_matrix_1=fm.astype(np.float32), forward_matrix_2=fm.astype(np.float32)),
            colour.temperature.CCT_to_xy_CIE_D(5500),
        ),
        "d65-first": (
            dual_metadata(color_matrix_1=CM_D65.astype(np.float32), calibration_illuminant_1=21,
                          color_matrix_2=CM_A.astype(np.float32), calibration_illuminant_2=17),
            colour.CCT_to_xy(4300, method="Kang 2002"),
        ),  # fmt: skip
    }
    meta, xy = metas[case]
    neutral = neutral_from_white_xy(profile_from_metadata(meta), np.asarray(xy))
    meta = dataclasses.replace(meta, as_shot_neutral=neutral.astype(np.float32))
    path = tmp_path / f"{case}.dng"
    write_dng(path, raw_from_rec709(chart, meta, cfa_pattern="GRBG"))
    raw = read_raw(path)
    rgb, sat = bin_bayer(raw)
    params = DevelopParams(auto_exposure_percentile=None)
    plan = plan_develop(rgb, raw.metadata, params, saturated=sat, source=str(path))
    assert plan.colour.method == ("forward-matrix" if case.startswith("forward") else "color-matrix")
    np.testing.assert_allclose(plan.colour.white_xy, xy, atol=2e-5)
    linear = develop_linear(rgb, plan)
    ok = ~sat
    assert ok.mean() > 0.85
    np.testing.assert_allclose(linear[ok], chart[ok], atol=2e-3)
    assert np.all(develop_display(rgb, plan, sat)[sat] > 0.999)  # the over-exposed ramp end is white


def test_camera_from_rec709_inverts_the_transform():
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    rec = np.random.default_rng(7).random((5, 6, 3), dtype=np.float32)
    back = develop_linear(camera_from_rec709(rec, tx), DevelopPlan(colour=tx))
    np.testing.assert_allclose(back, rec, atol=1e-5)


def test_real_arw_agrees_with_libraw_when_using_its_matrix(sony_arw):
    import rawpy

    with rawpy.imread(str(sony_arw)) as r:
        reference = r.postprocess(
            half_size=True, use_camera_wb=True, no_auto_bright=True, gamma=(2.4, 12.92), output_bps=16
        )
        cam_xyz = np.array(r.rgb_xyz_matrix, dtype=np.float64)[:3]
    raw = read_raw(sony_arw)
    rgb, sat = bin_bayer(raw)
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    cam_rgb = cam_xyz @ colour.normalised_primary_matrix(srgb.primaries, srgb.whitepoint)
    rgb_cam = np.linalg.inv(cam_rgb / cam_rgb.sum(axis=1, keepdims=True))
    libraw_tx = colour_transform_from_matrix(rgb_cam, raw.metadata.as_shot_neutral)
    params = DevelopParams(auto_exposure_percentile=None)

    def mean_de(codes: np.ndarray) -> float:
        a, b = (srgb_to_linear(c[::4, ::4] / np.float32(65535)).astype(np.float64) for c in (codes, reference))
        lab = [colour.XYZ_to_Lab(colour.RGB_to_XYZ(v, "sRGB"), np.array(D65_XY)) for v in (a, b)]
        return float(np.mean(colour.delta_E(lab[0], lab[1], method="CIE 2000")))

    same = develop_display_codes(rgb, plan_develop(rgb, raw.metadata, params, saturated=sat, colour=libraw_tx), 16, sat)
    assert same.shape == reference.shape
    assert mean_de(same) < 0.2  # target <= 1.0
    dng = develop_display_codes(rgb, plan_develop(rgb, raw.metadata, params, saturated=sat), 16, sat)
    assert 0.3 < mean_de(dng) < 1.5  # the deliberate difference: Bradford at 5340 K vs camera-space white balance


# --- writers ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(("dtype", "shape"), [(np.uint8, (5, 7, 3)), (np.uint16, (33, 20, 3)), (np.uint16, (1, 1, 3))])
def test_png_encoder_round_trips(tmp_path, dtype, shape):
    import OpenImageIO as oiio
    from PIL import Image

    rng = np.random.default_rng(8)
    codes = rng.integers(0, np.iinfo(dtype).max + 1, size=shape, dtype=np.int64).astype(dtype)
    path = tmp_path / "x.png"
    path.write_bytes(encode_png(codes, threads=2))
    inp = oiio.ImageInput.open(str(path))
    back = inp.read_image(0, 0, 0, 3, "uint16" if dtype == np.uint16 else "uint8")
    inp.close()
    np.testing.assert_array_equal(np.asarray(back).reshape(shape), codes)
    with Image.open(path) as im:
        assert im.size == (shape[1], shape[0])
        if dtype == np.uint8:
            np.testing.assert_array_equal(np.asarray(im), codes)


def test_write_display_formats(tmp_path):
    import tifffile

    codes16 = (np.arange(4 * 6 * 3).reshape(4, 6, 3) * 900).astype(np.uint16)
    write_display_image(tmp_path / "a.tif", codes16)
    np.testing.assert_array_equal(tifffile.imread(tmp_path / "a.tif"), codes16)
    codes8 = np.full((16, 16, 3), 128, np.uint8)
    write_display_image(tmp_path / "a.jpg", codes8, options=OutputOptions(jpeg_quality=90))
    from PIL import Image

    with Image.open(tmp_path / "a.jpg") as im:
        assert im.format == "JPEG" and np.abs(np.asarray(im).astype(int) - 128).max() <= 2
    assert oct(os.stat(tmp_path / "a.tif").st_mode & 0o777) != "0o600"
    with pytest.raises(RawnerfError, match="8 bits"):
        write_display_image(tmp_path / "b.jpg", codes16)
    with pytest.raises(RawnerfError, match="unknown output format"):
        output_format(tmp_path / "a.bmp")
    assert not list(tmp_path.glob(".*tmp*"))


def test_write_developed_exr_is_linear_rec709_with_metadata(tmp_path):
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    plan = DevelopPlan(colour=tx, exposure_gain=2.0)
    rgb = np.random.default_rng(9).random((6, 8, 3), dtype=np.float32)
    meta = dual_metadata(exposure_time_s=0.01, f_number=4.0, iso=800.0)
    options = OutputOptions(exr_pixel="float")
    write_developed(tmp_path / "a.exr", rgb, plan, options=options, metadata=meta, orientation=6)
    back, attrs = read_exr(tmp_path / "a.exr")
    np.testing.assert_allclose(back, orient(develop_linear(rgb, plan), 6), rtol=1e-7)
    np.testing.assert_allclose(attrs["chromaticities"], (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), atol=1e-6)
    assert attrs["rawnerf:exposure_gain"] == 2.0 and attrs["rawnerf:iso"] == 800.0
    assert '"method": "color-matrix"' in attrs["rawnerf:develop"]


def test_half_exr_overflow_is_written_as_float_with_a_warning(tmp_path):
    plan = identity_plan(exposure_gain=1.0)
    rgb = np.full((4, 4, 3), 1e5, np.float32)
    rgb[0, 0] = 0.25
    with pytest.warns(UserWarning, match="exceed the half-float range"):
        write_developed(tmp_path / "hot.exr", rgb, plan, options=OutputOptions(exr_pixel="half"))
    back, _ = read_exr(tmp_path / "hot.exr")
    assert np.all(np.isfinite(back)) and back.max() == 1e5 and back[0, 0, 0] == 0.25


def test_write_developed_png_bits_and_orientation(tmp_path):
    from PIL import Image

    rgb = np.random.default_rng(10).random((6, 8, 3), dtype=np.float32)
    plan = identity_plan()
    write_developed(tmp_path / "a.png", rgb, plan, orientation=8, options=OutputOptions(png_bits=16))
    with Image.open(tmp_path / "a.png") as im:
        assert im.size == (6, 8)  # rotated: width 6, height 8
    write_developed(tmp_path / "b.png", rgb, plan)
    with Image.open(tmp_path / "b.png") as im:
        np.testing.assert_array_equal(np.asarray(im), develop_display_codes(rgb, plan, 8))


# --- inputs ----------------------------------------------------------------------------------------


def test_inputs_are_classified_and_folders_expanded(tmp_path):
    (tmp_path / "b.DNG").write_bytes(b"x")
    (tmp_path / "a.arw").write_bytes(b"x")
    (tmp_path / "c.exr").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / ".hidden.dng").write_bytes(b"x")
    assert classify_input(tmp_path) == "directory"
    assert classify_input(tmp_path / "b.DNG") == "raw" and classify_input(tmp_path / "c.exr") == "exr"
    found = expand_inputs([tmp_path])
    assert [(p.name, k) for p, k in found] == [("a.arw", "raw"), ("b.DNG", "raw"), ("c.exr", "exr")]
    with pytest.raises(RawnerfError, match="not a camera raw file or EXR"):
        classify_input(tmp_path / "notes.txt")
    with pytest.raises(RawnerfError, match="no such file"):
        classify_input(tmp_path / "missing.dng")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RawnerfError, match="no camera raw or EXR"):
        expand_inputs([empty])
    with pytest.raises(RawnerfError, match=r"a\.arw"):
        load_input(tmp_path / "a.arw")  # garbage bytes: the reader's clear error


def test_exr_input_develops_with_identity(tmp_path):
    from rawnerf.rawio import write_exr

    linear = np.random.default_rng(11).random((5, 6, 3), dtype=np.float32)
    write_exr(tmp_path / "r.exr", linear, pixel_type="float")
    loaded = load_input(tmp_path / "r.exr")
    assert loaded.kind == "exr" and loaded.metadata is None
    plan = plan_develop(loaded.rgb, None, DevelopParams(auto_exposure_percentile=None), colour=loaded.colour)
    np.testing.assert_allclose(develop_display(loaded.rgb, plan), linear_to_srgb(linear), atol=1e-6)


def test_colour_loads_only_for_a_cct_and_the_develop_never_loads_jax():
    import subprocess
    import sys

    # colour (about 2 s to import) waits for the first CCT: not at import of the isp or the
    # CLIs (their --help), not for an already-linear input, not for a profile with one
    # calibration; a DNG-path develop between two calibrations loads it.
    code = (
        "import sys, numpy as np; from rawnerf.isp import *; from rawnerf.isp.colour_dng import *;"
        "import rawnerf.cli.develop, rawnerf.cli.ingest, rawnerf.cli.train;"
        "from rawnerf.rawio import Metadata; rgb = np.ones((4, 4, 3), np.float32);"
        "loaded = ['colour' in sys.modules];"
        "plan_develop(rgb, None, DevelopParams(), colour=ColourTransform.identity());"
        "loaded.append('colour' in sys.modules);"
        "m = Metadata(color_matrix_1=np.eye(3, dtype=np.float32) * 0.9, calibration_illuminant_1=21);"
        "plan_develop(rgb, m, DevelopParams(white_balance='daylight'));"
        "loaded.append('colour' in sys.modules);"
        "m = Metadata(color_matrix_1=np.eye(3, dtype=np.float32) * 0.9, calibration_illuminant_1=17,"
        "             color_matrix_2=np.eye(3, dtype=np.float32) * 0.8, calibration_illuminant_2=21);"
        "plan_develop(rgb, m, DevelopParams(white_balance='daylight'));"
        "print(*loaded, 'colour' in sys.modules, 'jax' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.split() == ["False", "False", "False", "True", "False"]
    assert "Warning" not in done.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_colour()


def test_records_are_immutable_and_inputs_untouched():
    tx = colour_transform_from_neutral(dual_metadata(), np.array([0.55, 1.0, 0.62]))
    with pytest.raises(ValueError):
        tx.wb_gains[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        tx.method = "x"  # type: ignore[misc]
    rgb = np.random.default_rng(12).random((4000, 5, 3), dtype=np.float32) * np.float32(1.5)
    sat = rgb.max(axis=-1) > 1.2
    before, sat_before = rgb.copy(), sat.copy()
    plan = plan_develop(rgb, dual_metadata(), DevelopParams(white_balance="auto"), saturated=sat)
    develop_display(rgb, plan, sat)
    develop_display_codes(rgb, plan, 8, sat)
    develop_linear(rgb, plan)
    np.testing.assert_array_equal(rgb, before)
    np.testing.assert_array_equal(sat, sat_before)


def test_exr_in_another_rgb_space_is_converted_by_its_chromaticities(tmp_path):
    from rawnerf.rawio import write_exr

    aces = colour.RGB_COLOURSPACES["ACES2065-1"]
    chroma = tuple(float(v) for v in np.concatenate([np.ravel(aces.primaries), aces.whitepoint]))
    linear = np.random.default_rng(13).random((4, 5, 3), dtype=np.float32)
    write_exr(tmp_path / "aces.exr", linear, pixel_type="float", chromaticities=chroma)
    loaded = load_input(tmp_path / "aces.exr")
    assert loaded.colour.method == "exr-chromaticities"
    plan = plan_develop(loaded.rgb, None, DevelopParams(auto_exposure_percentile=None), colour=loaded.colour)
    c = np.asarray(chroma, dtype=np.float32).astype(np.float64)  # as the header stores them
    # Matrices derived from primaries and white on both sides (colour's sRGB table has 4 decimals).
    source = colour.RGB_Colourspace("aces", c[:6].reshape(3, 2), c[6:], use_derived_matrix_RGB_to_XYZ=True,
                                    use_derived_matrix_XYZ_to_RGB=True)  # fmt: skip
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    target = colour.RGB_Colourspace("srgb", srgb.primaries, srgb.whitepoint, use_derived_matrix_RGB_to_XYZ=True,
                                    use_derived_matrix_XYZ_to_RGB=True)  # fmt: skip
    expected = colour.RGB_to_RGB(linear.astype(np.float64), source, target, "Bradford")
    np.testing.assert_allclose(develop_linear(loaded.rgb, plan), expected, atol=2e-6, rtol=2e-6)
