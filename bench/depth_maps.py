"""Depth maps: scoring them against ground truth, and a classical stereo baseline.

Names, shapes and units for the whole module:

- A *depth map* is (H, W) float32 **z depth**: distance along the camera's optical
  axis (OpenGL -z), positive in front of the camera, NaN where a method has no
  estimate. The renderer's three depths (:mod:`rawnerf.nerf.model.render`) are such maps:
  ``depth`` (expected depth, the weight-averaged sample depth), ``median_depth``
  (where the accumulated weight passes one half) and ``first_depth`` (the first
  sample whose density passes a threshold, as Dex-NeRF does).
- Units: the poses, the renderer and :func:`stereo_depth_sgm` work in *scene
  units*, the dataset's normalised world (ingest moves and scales the scene by
  the similarity ``x_scene = scale R x_source + t`` recorded in the manifest's
  ``scene.normalisation``). Depth scales like any distance, so metres =
  scene units / ``scale`` (:func:`scene_scale`) where the source world is in
  metres (a synthetic capture ingested with its true poses). Everything
  :func:`depth_errors` reports is in the units of its inputs: give it metres.
- Stereo images are (H, W, 3) (or (H, W)) uint8 developed sRGB
  (:func:`developed_8bit`), the same size as the camera's intrinsics.
- Poses are (4, 4) ``world_from_cam`` with OpenGL camera axes (x right, y up,
  looking down -z); intrinsics are :class:`rawnerf.poses.cameras.Intrinsics`
  with pixel (row i, column j) centred at (j + 0.5, i + 0.5).

OpenCV's conventions differ in both: camera axes x right, y down, looking down
+z (:func:`opencv_cam_from_world` flips y and z), and pixel (i, j) is centred at
the integer point (j, i), so its principal point is half a pixel smaller
(:func:`opencv_camera_matrix`). An OpenCV camera's z is the OpenGL depth, so
depths carry over unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from rawnerf.dataset.format import Manifest
from rawnerf.isp.stages import auto_exposure_gain, camera_to_rec709, linear_to_display_codes
from rawnerf.poses.cameras import Intrinsics
from rawnerf.poses.conventions import invert_rigid, opengl_to_opencv
from rawnerf.rawio import RawnerfError

#: The renderer's depth outputs (keys of :func:`rawnerf.nerf.model.images.make_image_renderer`'s result).
NERF_DEPTHS = ("depth", "median_depth", "first_depth")
#: skimage's default SSIM window (pixels a side); maps must be at least this large.
SSIM_WINDOW = 7


# --- units -----------------------------------------------------------------------------------


def scene_scale(manifest: Manifest) -> float:
    """Scene units per source-world unit (metres for true synthetic poses), from a dataset manifest.

    Raises:
        RawnerfError: the manifest records no usable normalisation.
    """
    if manifest.scene.normalisation is None:
        raise RawnerfError(None, "the dataset manifest records no scene normalisation scale; re-run rawnerf-ingest")
    scale = manifest.scene.normalisation.scale
    if not np.isfinite(scale) or scale <= 0:
        raise RawnerfError(None, f"the dataset's normalisation scale {scale} is not a positive number")
    return scale


# --- scoring ---------------------------------------------------------------------------------


def _fill_nearest(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` with every unknown pixel replaced by its nearest known one (Euclidean)."""
    from scipy.ndimage import distance_transform_edt

    if known.all():
        return values
    _, (rows, cols) = distance_transform_edt(~known, return_indices=True)
    return values[rows, cols]


def depth_errors(estimate: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> dict[str, float]:
    """Scores an (H, W) depth map against the (H, W) truth (same units, e.g. metres).

    Pixels scored: where the truth is finite and positive (a synthetic truth is 0
    where its ray hits nothing) and, if given, ``valid`` (H, W) bool is True. Of
    those, the ones where ``estimate`` is finite have an estimate.

    Returns:
        ``mae`` and ``rmse``: mean absolute and root-mean-square error over the
        scored pixels with an estimate (NaN when there are none);
        ``ssim``: skimage's SSIM (7 x 7 uniform window, data range = the truth's
        max - min over all its valid pixels, mask or not, so a masked score uses
        the same constants; its max when it is constant). SSIM
        needs whole windows, so holes are filled first, each map from its own
        nearest valued pixel (never from the other map, which would reward a
        method for its holes), and the SSIM map is then averaged over the scored
        pixels with an estimate, leaving out skimage's 3-pixel border: with
        nothing to leave out it is exactly skimage's mean SSIM;
        ``coverage``: the fraction of scored pixels with an estimate;
        ``pixels``: how many pixels were scored.

    Raises:
        RawnerfError: the maps (or the mask) differ in shape, are not 2-D, are
            smaller than the SSIM window, or no pixel can be scored.
    """
    from skimage.metrics import structural_similarity

    est = np.asarray(estimate, np.float64)
    tru = np.asarray(truth, np.float64)
    if est.ndim != 2 or est.shape != tru.shape:
        raise RawnerfError(None, f"depth estimate {est.shape} and truth {tru.shape} must be (H, W) maps of the same shape")
    if min(est.shape) < SSIM_WINDOW:
        raise RawnerfError(None, f"depth maps {est.shape} are smaller than the {SSIM_WINDOW}-pixel SSIM window")
    known = np.isfinite(tru) & (tru > 0)
    scored = known.copy()
    if valid is not None:
        mask = np.asarray(valid)
        if mask.shape != est.shape or mask.dtype != np.bool_:
            raise RawnerfError(None, f"valid mask {mask.shape} {mask.dtype} must be a bool map of shape {est.shape}")
        scored &= mask
    if not scored.any():
        raise RawnerfError(None, "no pixel to score: the truth has no positive, finite depth inside the mask")
    has = scored & np.isfinite(est)
    out = {"coverage": float(has.sum() / scored.sum()), "pixels": int(scored.sum())}
    if not has.any():
        return {"mae": float("nan"), "rmse": float("nan"), "ssim": float("nan"), **out}
    err = est[has] - tru[has]
    lo, hi = float(tru[known].min()), float(tru[known].max())
    data_range = hi - lo if hi > lo else hi
    _, ssim_map = structural_similarity(
        _fill_nearest(est, np.isfinite(est)),
        _fill_nearest(tru, known),
        data_range=data_range,
        win_size=SSIM_WINDOW,
        full=True,
    )
    pad = (SSIM_WINDOW - 1) // 2
    inner = np.zeros_like(has)
    inner[pad:-pad, pad:-pad] = True
    inside = has & inner
    ssim = float(ssim_map[inside].mean()) if inside.any() else float("nan")
    return {"mae": float(np.mean(np.abs(err))), "rmse": float(np.sqrt(np.mean(np.square(err)))), "ssim": ssim, **out}


# --- conventions -----------------------------------------------------------------------------


def opencv_camera_matrix(intrinsics: Intrinsics) -> np.ndarray:
    """(3, 3) float64 K in OpenCV's pixel convention (pixel centres at integers: cx, cy less 0.5)."""
    k = intrinsics
    return np.array([[k.fx, 0.0, k.cx - 0.5], [0.0, k.fy, k.cy - 0.5], [0.0, 0.0, 1.0]])


def opencv_cam_from_world(world_from_cam: np.ndarray) -> np.ndarray:
    """(4, 4) OpenGL ``world_from_cam`` -> (4, 4) float64 world-to-camera with OpenCV axes (y down, +z forward)."""
    return invert_rigid(opengl_to_opencv(np.asarray(world_from_cam, np.float64)))


# --- developing frames for stereo ------------------------------------------------------------


def exposure_for(
    raw_rgb: np.ndarray, rec709_from_raw: np.ndarray, relative_exposure: float = 1.0, percentile: float = 97.0
) -> float:
    """The gain that puts the ``percentile`` of a frame's developed linear values at white.

    ``raw_rgb`` (H, W, 3) binned camera RGB (0 black, 1 white) of exposure
    ``relative_exposure``; the gain applies to radiance (raw / relative exposure),
    so :func:`developed_8bit` with one gain develops frames of different exposures
    alike.
    """
    lin = camera_to_rec709(np.asarray(raw_rgb, np.float32) / np.float32(relative_exposure), rec709_from_raw)
    return float(auto_exposure_gain(lin, percentile))


def developed_8bit(raw_rgb: np.ndarray, rec709_from_raw: np.ndarray, gain: float, relative_exposure: float = 1.0) -> np.ndarray:
    """(H, W, 3) binned camera RGB -> (H, W, 3) uint8 sRGB: colour matrix, gain, clip, sRGB OETF, 8 bits."""
    lin = camera_to_rec709(np.asarray(raw_rgb, np.float32) / np.float32(relative_exposure), rec709_from_raw)
    return linear_to_display_codes(lin * np.float32(gain), 8)


# --- semi-global matching --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SgmConfig:
    """OpenCV semi-global block matching (``cv2.StereoSGBM``) settings, and why.

    - ``block_size`` (odd, pixels): the matching window. Small windows keep depth
      edges sharp but match noise; 5 px suits these few-hundred-pixel binned
      frames, larger (7-9) suits very noisy ones.
    - The smoothness penalties follow OpenCV's recommendation, P1 = 8 and P2 = 32
      times channels x block_size^2: P1 for a one-pixel disparity step (slanted
      surfaces), P2 (larger) for bigger jumps (depth edges). Both scale with the
      window's cost sum, hence with its area and channel count.
    - The disparity range starts at 0 (points at infinity) and reaches the
      disparity of the nearest content (the scene's near depth times
      ``near_margin``), rounded up to a multiple of 16 (OpenCV requires it). It is
      kept as tight as that on purpose: SGBM leaves a band as wide as the range
      without estimates at the image side, and a needlessly wide range also
      offers more false matches.
    - ``uniqueness`` (%): the best cost must beat the second best by this margin,
      else no estimate (10 is in OpenCV's suggested 5-15).
    - ``max_lr_diff`` (px): left-right consistency check, the largest
      disagreement allowed between the left and right disparity maps.
    - ``speckle_window`` (px) and ``speckle_range`` (px): connected disparity
      blobs smaller than the window whose disparities vary by at most the range
      are discarded as speckle (mismatches come in small islands).
    - ``full_dp``: eight path directions (``MODE_HH``) instead of five; the frames
      are small, so the extra memory is no concern and the result is smoother.
    - ``pre_filter_cap``: clip of the x-derivative pre-filter (63, the maximum).
    """

    block_size: int = 5
    near_margin: float = 0.8
    uniqueness: int = 10
    max_lr_diff: int = 1
    speckle_window: int = 100
    speckle_range: int = 2
    full_dp: bool = True
    pre_filter_cap: int = 63


@dataclasses.dataclass(frozen=True, eq=False)
class RectifiedPair:
    """A stereo pair rectified so that matches lie on one row, the partner to the right.

    Fields:
        left, right: (H', W', C) uint8 rectified images in *matching orientation*:
            a point at column x of ``left`` is at column x - d of ``right``, d >= 0
            (rectified images, transposed for a vertical baseline and mirrored
            left-right when the partner is on the other side).
        rect_from_cam: (3, 3) float64 rotation, original left OpenCV camera ->
            rectified left camera (``R1`` of ``cv2.stereoRectify``).
        projection: (3, 4) float64 rectified left camera matrix (``P1``), for the
            rectified image before the orientation change.
        baseline: distance between the camera centres (scene units).
        vertical: the baseline runs along the image columns (images transposed).
        mirrored: the images were mirrored left-right.
        num_disparities: the disparity range searched (a multiple of 16).
    """

    left: np.ndarray
    right: np.ndarray
    rect_from_cam: np.ndarray
    projection: np.ndarray
    baseline: float
    vertical: bool
    mirrored: bool
    num_disparities: int

    def to_matching(self, image: np.ndarray) -> np.ndarray:
        """A rectified-left-sized (H, W, ...) array -> matching orientation."""
        out = np.swapaxes(image, 0, 1) if self.vertical else image
        return np.ascontiguousarray(out[:, ::-1] if self.mirrored else out)

    def from_matching(self, image: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`to_matching`."""
        out = image[:, ::-1] if self.mirrored else image
        return np.ascontiguousarray(np.swapaxes(out, 0, 1) if self.vertical else out)


def _check_pair(left: np.ndarray, right: np.ndarray, intrinsics: Intrinsics, poses: Sequence[np.ndarray], near: float) -> None:
    for name, img in (("left", left), ("right", right)):
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (1, 3)):
            raise RawnerfError(None, f"stereo {name} image must be (H, W) or (H, W, 3) uint8, got {img.shape} {img.dtype}")
    if left.shape != right.shape:
        raise RawnerfError(None, f"stereo images differ in shape: left {left.shape}, right {right.shape}")
    if left.shape[:2] != (intrinsics.height, intrinsics.width):
        raise RawnerfError(
            None, f"stereo images {left.shape[:2]} do not match the intrinsics' {intrinsics.height} x {intrinsics.width} pixels"
        )
    if not intrinsics.is_pinhole:
        raise RawnerfError(None, "stereo needs pinhole intrinsics (undistort the frames first)")
    for name, pose in zip(("left", "right"), poses):
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise RawnerfError(None, f"the {name} camera's world_from_cam must be a finite 4 x 4 matrix, got {pose.shape}")
    if not (np.isfinite(near) and near > 0):
        raise RawnerfError(None, f"the near depth must be a positive number, got {near}")


def rectify_pair(
    left: np.ndarray,
    right: np.ndarray,
    intrinsics: Intrinsics,
    left_world_from_cam: np.ndarray,
    right_world_from_cam: np.ndarray,
    *,
    near: float,
    config: SgmConfig = SgmConfig(),
) -> RectifiedPair:
    """Rectifies two posed frames of one pinhole camera (``cv2.stereoRectify``, no distortion).

    ``near``: the nearest depth (scene units) the pair must resolve; it sizes the
    disparity range. Images and poses as in the module docstring.

    Raises:
        RawnerfError: bad shapes or poses, or a baseline too short (under one pixel
            of disparity at ``near``) or too long (a disparity range over half the
            image) for stereo.
    """
    import cv2

    left, right = np.asarray(left), np.asarray(right)
    l_pose = np.asarray(left_world_from_cam, np.float64)
    r_pose = np.asarray(right_world_from_cam, np.float64)
    _check_pair(left, right, intrinsics, (l_pose, r_pose), near)
    k = opencv_camera_matrix(intrinsics)
    right_from_left = opencv_cam_from_world(r_pose) @ invert_rigid(opencv_cam_from_world(l_pose))
    size = (intrinsics.width, intrinsics.height)
    rot, trans = right_from_left[:3, :3], right_from_left[:3, 3].reshape(3, 1)
    baseline = float(np.linalg.norm(trans))
    if baseline * intrinsics.fx / near < 1.0:
        raise RawnerfError(
            None,
            f"the cameras are {baseline:.3g} apart: under one pixel of disparity at depth {near:.3g}, "
            "too short a baseline for stereo",
        )
    no_distortion = np.zeros(5)
    # alpha=1 keeps every original pixel inside the rectified image (black corners
    # are never looked up: only original pixels are mapped back).
    r1, r2, p1, p2, _q, _roi1, _roi2 = cv2.stereoRectify(
        k, no_distortion, k, no_distortion, size, rot, trans, flags=cv2.CALIB_ZERO_DISPARITY, alpha=1.0
    )
    vertical = abs(p2[1, 3]) > abs(p2[0, 3])
    # P2's last column is f times the partner's offset in rectified coordinates; a
    # partner at +x (+y) sees a point at a smaller column (row): disparity >= 0 as SGBM wants.
    offset = p2[1 if vertical else 0, 3] / p1[0, 0]
    mirrored = offset > 0
    maps = [cv2.initUndistortRectifyMap(k, no_distortion, r, p, size, cv2.CV_32FC1) for r, p in ((r1, p1), (r2, p2))]
    rect = [
        cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        for img, (mx, my) in zip((left, right), maps)
    ]
    max_disp = p1[0, 0] * abs(offset) / (near * config.near_margin)
    num = 16 * int(np.ceil(max_disp / 16.0))
    width = intrinsics.height if vertical else intrinsics.width
    if num > width // 2:
        raise RawnerfError(
            None,
            f"content at depth {near:.3g} has {max_disp:.0f} px of disparity over this {baseline:.3g} baseline, "
            f"more than half the {width}-pixel image: choose a closer stereo partner",
        )
    pair = RectifiedPair(
        left=rect[0], right=rect[1], rect_from_cam=r1, projection=p1, baseline=baseline,
        vertical=vertical, mirrored=mirrored, num_disparities=num,
    )  # fmt: skip
    return dataclasses.replace(pair, left=pair.to_matching(rect[0]), right=pair.to_matching(rect[1]))


def sgm_disparity(pair: RectifiedPair, config: SgmConfig = SgmConfig()) -> np.ndarray:
    """(H', W') float32 disparity (pixels) of the rectified left image, NaN where SGBM found no match."""
    import cv2

    channels = 1 if pair.left.ndim == 2 else pair.left.shape[2]
    b = config.block_size
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=pair.num_disparities,
        blockSize=b,
        P1=8 * channels * b * b,
        P2=32 * channels * b * b,
        disp12MaxDiff=config.max_lr_diff,
        preFilterCap=config.pre_filter_cap,
        uniquenessRatio=config.uniqueness,
        speckleWindowSize=config.speckle_window,
        speckleRange=config.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_HH if config.full_dp else cv2.STEREO_SGBM_MODE_SGBM,
    )
    fixed = sgbm.compute(pair.left, pair.right)  # int16, 4 fractional bits; no match = -16
    disp = fixed.astype(np.float32) / np.float32(16.0)
    # Zero disparity is a point at infinity: no usable depth either.
    return pair.from_matching(np.where(disp > 0, disp, np.float32(np.nan)))


def depth_from_disparity(pair: RectifiedPair, disparity: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Rectified-left disparity -> (H, W) float32 z depth in the *original* left camera (scene units).

    Rectification only rotates the camera about its centre, so every original
    pixel's ray is a ray of the rectified camera too: each original pixel looks up
    the disparity where its ray lands in the rectified image (nearest pixel, so no
    depth is blended across an edge). The rectified depth there is
    Z' = f B / d, and the point on the ray at rectified depth Z' has original depth
    z = Z' / q_z, q = R1 K^-1 (u, v, 1) the ray in rectified axes (q_z its z). This
    is the z-buffered forward splat of the rectified points back into the left
    camera, done exactly: one rotation maps rays to rays, so nothing occludes
    anything and no pixel is left as a splatting hole.
    """
    h, w = intrinsics.height, intrinsics.width
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([jj, ii, np.ones_like(jj)], axis=-1) @ np.linalg.inv(opencv_camera_matrix(intrinsics)).T
    q = rays @ pair.rect_from_cam.T
    p = pair.projection
    qz = q[..., 2]
    front = qz > 0
    safe_z = np.where(front, qz, 1.0)
    col = np.floor(p[0, 0] * q[..., 0] / safe_z + p[0, 2] + 0.5).astype(np.int64)
    row = np.floor(p[1, 1] * q[..., 1] / safe_z + p[1, 2] + 0.5).astype(np.int64)
    rh, rw = disparity.shape
    inside = front & (col >= 0) & (col < rw) & (row >= 0) & (row < rh)
    d = np.full((h, w), np.nan)
    d[inside] = disparity[row[inside], col[inside]]
    z_rect = p[0, 0] * pair.baseline / d
    return (z_rect / safe_z).astype(np.float32)


def stereo_depth_sgm(
    left: np.ndarray,
    right: np.ndarray,
    intrinsics: Intrinsics,
    left_world_from_cam: np.ndarray,
    right_world_from_cam: np.ndarray,
    *,
    near: float,
    config: SgmConfig = SgmConfig(),
) -> np.ndarray:
    """Semi-global matching depth of the left frame: (H, W) float32 z depth (scene units), NaN where unmatched.

    Rectifies the pair from its relative pose (:func:`rectify_pair`), matches it
    with OpenCV's SGBM (:class:`SgmConfig`) and maps the disparity back to the
    original left camera (:func:`depth_from_disparity`). ``near`` (scene units)
    is the nearest depth to resolve, e.g. the frame's near bound.

    Raises:
        RawnerfError: see :func:`rectify_pair`.
    """
    pair = rectify_pair(left, right, intrinsics, left_world_from_cam, right_world_from_cam, near=near, config=config)
    return depth_from_disparity(pair, sgm_disparity(pair, config), intrinsics)


def stereo_partner(
    world_from_cam: np.ndarray, reference: int, candidates: Sequence[int], *, min_baseline: float, max_angle_deg: float = 30.0
) -> int:
    """The stereo partner of view ``reference``: the nearest of ``candidates`` at least ``min_baseline`` away.

    Only candidates whose optical axis is within ``max_angle_deg`` of the
    reference's count (views that overlap); ties go to the lower index.
    ``world_from_cam``: (N, 4, 4) OpenGL poses indexed like ``reference``.

    Raises:
        RawnerfError: no candidate qualifies.
    """
    poses = np.asarray(world_from_cam, np.float64)
    centre, axis = poses[reference, :3, 3], -poses[reference, :3, 2]
    best, best_dist = -1, np.inf
    for c in candidates:
        if c == reference:
            continue
        dist = float(np.linalg.norm(poses[c, :3, 3] - centre))
        cos = float(np.dot(-poses[c, :3, 2], axis) / (np.linalg.norm(poses[c, :3, 2]) * np.linalg.norm(axis)))
        if dist >= min_baseline and np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= max_angle_deg and dist < best_dist:
            best, best_dist = c, dist
    if best < 0:
        raise RawnerfError(
            None, f"no camera within {max_angle_deg:g} degrees of view {reference}'s is at least {min_baseline:.3g} away from it"
        )
    return best
