"""Synthetic raw captures with exact ground truth: the demo, test and benchmark data.

No public RawNeRF dataset is reachable from here, and users want to try the tool
before they shoot, so this package simulates captures end to end:

- :mod:`~rawnerf.synth.geometry`: pinhole cameras (OpenGL convention), rays,
  analytic intersection with spheres, quads and oriented boxes.
- :mod:`~rawnerf.synth.textures`: procedural, mip-mapped textures rich in features.
- :mod:`~rawnerf.synth.scenes`: named scenes (``room``, ``room-night``,
  ``tabletop``) of textured primitives, small HDR lamps and a window.
- :mod:`~rawnerf.synth.render`: ray casting: radiance, depth, object ids.
- :mod:`~rawnerf.synth.rigs`: forward-facing and 360 degree orbit rigs.
- :mod:`~rawnerf.synth.camera`: the sensor: exposure, colour matrix, Bayer
  mosaic in any phase, Poisson + Gaussian noise consistent with the DNG
  NoiseProfile, black levels, clipping, quantisation, metadata.
- :mod:`~rawnerf.synth.preview`: camera-processed 8-bit JPEG previews.
- :mod:`~rawnerf.synth.presets` and :mod:`~rawnerf.synth.capture`: named
  presets (``dark-room``, ``hdr-bracket``, ``orbit``, ``transients``) written
  as DNGs plus ground truth by :func:`make_capture` (``rawnerf-synth`` on the
  command line); :mod:`~rawnerf.synth.files` names every file of a capture, for
  the writer and its readers (:func:`capture_files`).
"""

from .camera import Exposure, Sensor
from .capture import (
    CapturePlan,
    CaptureSummary,
    FramePlan,
    TrueCameras,
    TrueView,
    make_capture,
    plan_capture,
    read_true_cameras,
    simulate_frame,
)
from .files import CaptureFiles, ViewTruth, capture_files
from .geometry import PinholeCamera, binned_camera, camera_from_fov, look_at
from .presets import PRESET_NAMES, PRESETS, Preset, preset_by_name
from .scenes import SCENE_NAMES, Scene, make_scene

__all__ = [
    "PRESETS",
    "PRESET_NAMES",
    "SCENE_NAMES",
    "CaptureFiles",
    "CapturePlan",
    "CaptureSummary",
    "Exposure",
    "FramePlan",
    "PinholeCamera",
    "Preset",
    "Scene",
    "Sensor",
    "TrueCameras",
    "TrueView",
    "ViewTruth",
    "binned_camera",
    "camera_from_fov",
    "capture_files",
    "look_at",
    "make_capture",
    "make_scene",
    "plan_capture",
    "preset_by_name",
    "read_true_cameras",
    "simulate_frame",
]
