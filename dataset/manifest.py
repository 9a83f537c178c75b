"""``manifest.json`` as typed records: what a dataset says about its scene and each of its frames.

:class:`Manifest` is the whole file; its parts are :class:`Frame` (one image),
:class:`SceneDescription` (the space the field is trained in), :class:`ExposureGroups`,
:class:`AsShotColour` (a raw frame's develop), :class:`MaskEntry` and
:class:`DroppedImage`. The meaning of every field is documented once, in
:mod:`rawnerf.dataset.format`; the records keep the JSON's names.

Each record's ``to_json()`` gives the JSON object ingest writes (same keys, same
order, same values) and ``from_json()`` reads one back, so
``Manifest.from_json(d).to_json() == d`` for every manifest ingest writes.
``from_json`` checks each key it reads and refuses a missing or ill-typed one
with a :class:`~rawnerf.rawio.RawnerfError` naming the file and the key path
(``images[3].relative_exposure``). Keys that older readers treated as optional
keep the defaults those readers used; keys that older ingests did not write
(``scene.start``, ``scene.inner``, the mask entries) are None when absent and
stay absent when written back.

Arrays (poses, colour matrices) are read-only float64 numpy arrays, so the records
hold them exactly as JSON wrote them; records that hold arrays compare by
identity (``eq=False``). ``Frame.metadata`` is the frame's metadata record as
decoded (:meth:`rawnerf.rawio.Metadata.to_json` for raws, four keys for EXRs),
kept as JSON so that it round-trips (a ``Metadata`` would write back every field
an EXR's record lacks); :attr:`Frame.camera_metadata` is its typed
:class:`~rawnerf.rawio.Metadata`.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

import numpy as np

from ..poses.cameras import Intrinsics, Similarity
from ..rawio import Metadata, RawnerfError
from .exposure import ExposureSettings

if TYPE_CHECKING:
    from ..isp.colour_dng import ColourTransform

FORMAT_NAME = "rawnerf-dataset"
FORMAT_VERSION = 1
IMAGES = "images.npy"
SATURATED = "saturated.npy"
MASKS = "masks.npy"

Split = Literal["train", "test", "unposed"]
SPLITS: tuple[Split, ...] = ("train", "test", "unposed")


def _kind(value: Any) -> str:
    """What a JSON value is, for messages."""
    names = {bool: "a boolean", int: "a number", float: "a number", str: "a string", list: "a list", dict: "an object"}
    return "null" if value is None else names.get(type(value), type(value).__name__)


@dataclasses.dataclass(frozen=True)
class _Json:
    """One JSON object of a manifest, read key by key with type checks.

    ``at`` is the object's key path in the manifest ("" at the top level), so an
    error names the key as a reader would look for it: ``scene.near``. A getter
    given a ``default`` returns it when the key is absent; without one the key is
    required. ``optional`` getters also take null (as None).
    """

    obj: Mapping[str, Any]
    source: Path | None
    at: str = ""

    @classmethod
    def wrap(cls, value: Any, source: Path | None, at: str) -> _Json:
        if not isinstance(value, Mapping):
            what = f"manifest key {at!r}" if at else "the manifest"
            raise RawnerfError(source, f"{what} must be a JSON object, not {_kind(value)}")
        return cls(value, source, at)

    def path(self, key: str) -> str:
        return f"{self.at}.{key}" if self.at else key

    def fail(self, key: str, what: str) -> NoReturn:
        raise RawnerfError(self.source, f"manifest key {self.path(key)!r} {what}")

    def _get(self, key: str, default: Any) -> tuple[bool, Any]:
        """(found, value): the value, or (False, default) for an absent key that has one."""
        if key in self.obj:
            return True, self.obj[key]
        if default is dataclasses.MISSING:
            self.fail(key, "is missing (re-run rawnerf-ingest to rewrite the dataset)")
        return False, default

    def text(self, key: str, default: Any = dataclasses.MISSING, *, optional: bool = False) -> Any:
        found, v = self._get(key, default)
        if not found or isinstance(v, str) or (optional and v is None):
            return v
        self.fail(key, f"must be a string, not {_kind(v)}")

    def file_name(self, key: str, default: str | None) -> Any:
        """A file of the dataset: a non-empty string (checked against escapes on load by :func:`.format.safe_child`)."""
        found, v = self._get(key, default)
        if not found or (isinstance(v, str) and v) or (default is None and v is None):
            return v
        raise RawnerfError(self.source, f"path {v!r} in the manifest is not a file name")

    def number(self, key: str, default: Any = dataclasses.MISSING, *, optional: bool = False) -> Any:
        found, v = self._get(key, default)
        if not found or (optional and v is None):
            return v
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
        self.fail(key, f"must be a number, not {_kind(v)}")

    def integer(self, key: str) -> int:
        _, v = self._get(key, dataclasses.MISSING)
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        self.fail(key, f"must be a whole number, not {_kind(v)}")

    def items(self, key: str) -> list[Any]:
        _, v = self._get(key, dataclasses.MISSING)
        if isinstance(v, list):
            return v
        self.fail(key, f"must be a list, not {_kind(v)}")

    def child(self, key: str, *, optional: bool = False) -> _Json | None:
        """The object at ``key``; with ``optional``, None when it is absent or null."""
        _, v = self._get(key, None if optional else dataclasses.MISSING)
        return None if optional and v is None else _Json.wrap(v, self.source, self.path(key))

    def required(self, key: str) -> _Json:
        child = self.child(key)
        assert child is not None
        return child

    def each(self, key: str) -> list[_Json]:
        """The objects of a list of objects, each with its index in the key path."""
        return [_Json.wrap(v, self.source, f"{self.path(key)}[{k}]") for k, v in enumerate(self.items(key))]

    def array(self, key: str, shape: tuple[int, ...], *, optional: bool = False) -> np.ndarray | None:
        """A read-only float64 array of ``shape``; with ``optional``, None when absent or null."""
        _, v = self._get(key, None if optional else dataclasses.MISSING)
        if optional and v is None:
            return None
        try:
            numbers = np.asarray(v)
        except ValueError:  # ragged
            numbers = np.asarray(None)
        if numbers.shape != shape or numbers.dtype.kind not in "iuf":
            self.fail(key, f"must be a {'x'.join(map(str, shape))} array of numbers")
        out = numbers.astype(np.float64)
        out.setflags(write=False)
        return out

    def pair(self, key: str) -> tuple[float, float] | None:
        """Two numbers; None when absent or null."""
        v = self.array(key, (2,), optional=True)
        return None if v is None else (float(v[0]), float(v[1]))


@dataclasses.dataclass(frozen=True)
class MaskEntry:
    """The object mask ingested for one posed frame (``mask`` in :mod:`.format`)."""

    file: str
    sha256: str
    fraction: float

    def to_json(self) -> dict[str, Any]:
        return {"file": self.file, "sha256": self.sha256, "fraction": self.fraction}

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> MaskEntry:
        return cls._read(_Json.wrap(d, source, "mask"))

    @classmethod
    def _read(cls, r: _Json) -> MaskEntry:
        return cls(file=r.text("file"), sha256=r.text("sha256"), fraction=r.number("fraction"))


@dataclasses.dataclass(frozen=True, eq=False)
class AsShotColour:
    """A raw frame's as-shot DNG colour transform (``develop`` in :mod:`.format`).

    Arrays are read-only float64: ``wb_gains`` (3,) camera R, G, B multipliers,
    ``rec709_from_camera`` (3, 3) white-balanced camera RGB -> linear Rec.709,
    ``rec709_from_raw`` (3, 3) binned camera RGB -> linear Rec.709 (gains folded in).
    """

    method: str
    white_balance: str
    wb_gains: np.ndarray
    white_xy: tuple[float, float] | None
    cct_k: float | None
    rec709_from_camera: np.ndarray
    rec709_from_raw: np.ndarray

    @classmethod
    def of(cls, transform: ColourTransform) -> AsShotColour:
        """The record of a frame's colour transform, rounded as :meth:`ColourTransform.describe` rounds."""
        d = transform.describe()
        d["rec709_from_raw"] = np.round(transform.rec709_from_raw_camera().astype(np.float64), 7).tolist()
        return cls.from_json(d)

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "white_balance": self.white_balance,
            "wb_gains": self.wb_gains.tolist(),
            "white_xy": None if self.white_xy is None else list(self.white_xy),
            "cct_k": self.cct_k,
            "rec709_from_camera": self.rec709_from_camera.tolist(),
            "rec709_from_raw": self.rec709_from_raw.tolist(),
        }

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> AsShotColour:
        return cls._read(_Json.wrap(d, source, "develop"))

    @classmethod
    def _read(cls, r: _Json) -> AsShotColour:
        return cls(
            method=r.text("method", "given"),  # the defaults older readers used
            white_balance=r.text("white_balance", ""),
            wb_gains=r.array("wb_gains", (3,)),
            white_xy=r.pair("white_xy"),
            cct_k=r.number("cct_k", None, optional=True),
            rec709_from_camera=r.array("rec709_from_camera", (3, 3)),
            rec709_from_raw=r.array("rec709_from_raw", (3, 3)),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One image of the dataset: its source, exposure, sensor layout, colour and pose.

    ``world_from_cam``: (4, 4) float64 read-only camera-to-world, OpenGL axes, in
    the normalised scene; None for an unposed frame. ``near_far``: (near, far)
    depths along the optical axis in scene units; None when unknown. ``black_level``:
    (2, 2) DN per site of the 2x2 tile, () for an EXR. ``mask``: None without masks
    and for unposed frames.
    """

    name: str
    source: str
    sha256: str
    split: Split
    exposure_time_s: float | None
    iso: float | None
    f_number: float | None
    relative_exposure: float
    exposure_group: int
    cfa_pattern: str
    black_level: tuple[tuple[float, ...], ...]
    white_level: float
    mean_signal: float
    saturated_fraction: float
    problems: tuple[str, ...]
    develop: AsShotColour | None
    metadata: Mapping[str, Any]
    world_from_cam: np.ndarray | None
    near_far: tuple[float, float] | None
    mask: MaskEntry | None = None

    @property
    def posed(self) -> bool:
        return self.world_from_cam is not None

    @functools.cached_property
    def camera_metadata(self) -> Metadata | None:
        """``metadata`` as a :class:`~rawnerf.rawio.Metadata`; None when the frame has none."""
        return Metadata.from_json(dict(self.metadata)) if self.metadata else None

    def to_json(self, *, masked: bool = False) -> dict[str, Any]:
        """The frame's JSON object; ``masked``: the dataset has masks, so the frame has a ``mask`` entry."""
        out = {
            "name": self.name,
            "source": self.source,
            "sha256": self.sha256,
            "split": self.split,
            "exposure_time_s": self.exposure_time_s,
            "iso": self.iso,
            "f_number": self.f_number,
            "relative_exposure": self.relative_exposure,
            "exposure_group": self.exposure_group,
            "cfa_pattern": self.cfa_pattern,
            "black_level": [list(row) for row in self.black_level],
            "white_level": self.white_level,
            "mean_signal": self.mean_signal,
            "saturated_fraction": self.saturated_fraction,
            "problems": list(self.problems),
            "develop": None if self.develop is None else self.develop.to_json(),
            "metadata": copy.deepcopy(dict(self.metadata)),
            "world_from_cam": None if self.world_from_cam is None else self.world_from_cam.tolist(),
            "near_far": None if self.near_far is None else list(self.near_far),
        }
        if masked:
            out["mask"] = None if self.mask is None else self.mask.to_json()
        return out

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> Frame:
        return cls._read(_Json.wrap(d, source, "frame"))

    @classmethod
    def _read(cls, r: _Json) -> Frame:
        split = r.text("split")
        if split not in SPLITS:
            r.fail("split", f"must be one of {', '.join(SPLITS)}, not {split!r}")
        black = r.items("black_level")
        if not all(isinstance(row, list) and all(isinstance(v, int | float) for v in row) for row in black):
            r.fail("black_level", "must be a list of rows of numbers")
        problems = r.items("problems")
        if not all(isinstance(p, str) for p in problems):
            r.fail("problems", "must be a list of strings")
        develop, metadata, mask = (r.child(key, optional=True) for key in ("develop", "metadata", "mask"))
        return cls(
            name=r.text("name"),
            source=r.text("source"),
            sha256=r.text("sha256"),
            split=split,
            exposure_time_s=r.number("exposure_time_s", optional=True),
            iso=r.number("iso", optional=True),
            f_number=r.number("f_number", optional=True),
            relative_exposure=r.number("relative_exposure"),
            exposure_group=r.integer("exposure_group"),
            # Older readers took a missing or null pattern as "" and a missing or null metadata as {}.
            cfa_pattern=r.text("cfa_pattern", "", optional=True) or "",
            black_level=tuple(tuple(float(v) for v in row) for row in black),
            white_level=r.number("white_level"),
            mean_signal=r.number("mean_signal"),
            saturated_fraction=r.number("saturated_fraction"),
            problems=tuple(problems),
            develop=None if develop is None else AsShotColour._read(develop),
            metadata={} if metadata is None else copy.deepcopy(dict(metadata.obj)),
            world_from_cam=r.array("world_from_cam", (4, 4), optional=True),
            near_far=r.pair("near_far"),
            mask=None if mask is None else MaskEntry._read(mask),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class SceneDescription:
    """The space the field is trained in (``scene`` in :mod:`.format`).

    Depths are in normalised scene units. ``start`` and ``inner`` are None where
    the dataset does not record them (contract scenes have no ``start``, ndc
    scenes no ``inner``, older ingests wrote neither): the reader chooses the
    default. ``normalisation``: the similarity scene_from_source the ingest
    applied to the poses; None if unrecorded.
    """

    parameterisation: str
    near: float
    far: float
    start: float | None = None
    inner: float | None = None
    normalisation: Similarity | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"parameterisation": self.parameterisation, "near": self.near}
        if self.start is not None:
            out["start"] = self.start
        if self.inner is not None:
            out["inner"] = self.inner
        out["far"] = self.far
        if self.normalisation is not None:
            n = self.normalisation
            out["normalisation"] = {"scale": n.scale, "rotation": n.rotation.tolist(), "translation": n.translation.tolist()}
        return out

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> SceneDescription:
        return cls._read(_Json.wrap(d, source, "scene"))

    @classmethod
    def _read(cls, r: _Json) -> SceneDescription:
        n = r.child("normalisation", optional=True)
        return cls(
            parameterisation=r.text("parameterisation"),
            near=r.number("near"),
            far=r.number("far"),
            start=r.number("start", None, optional=True),
            inner=r.number("inner", None, optional=True),
            normalisation=None if n is None else Similarity(n.number("scale"), n.array("rotation", (3, 3)), n.array("translation", (3,))),
        )


@dataclasses.dataclass(frozen=True)
class ExposureGroups:
    """The capture's exposure groups (``exposure`` in :mod:`.format`); each frame names its group by index."""

    reference_group: int
    groups: tuple[ExposureSettings, ...]
    stops_spanned: float

    def to_json(self) -> dict[str, Any]:
        return {
            "reference_group": self.reference_group,
            "groups": [dataclasses.asdict(s) for s in self.groups],
            "stops_spanned": self.stops_spanned,
        }

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> ExposureGroups:
        return cls._read(_Json.wrap(d, source, "exposure"))

    @classmethod
    def _read(cls, r: _Json) -> ExposureGroups:
        groups = tuple(
            ExposureSettings(g.number("shutter_s"), g.number("iso", optional=True), g.number("f_number", optional=True))
            for g in r.each("groups")
        )
        reference = r.integer("reference_group")
        if not 0 <= reference < len(groups):
            r.fail("reference_group", f"is {reference}, not the index of one of the {len(groups)} groups")
        return cls(reference_group=reference, groups=groups, stops_spanned=r.number("stops_spanned"))


@dataclasses.dataclass(frozen=True)
class DroppedImage:
    """An input left out of the dataset, and why (``dropped`` in :mod:`.format`)."""

    name: str
    reason: str

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "reason": self.reason}

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> DroppedImage:
        return cls._read(_Json.wrap(d, source, "dropped"))

    @classmethod
    def _read(cls, r: _Json) -> DroppedImage:
        return cls(name=r.text("name"), reason=r.text("reason"))


@dataclasses.dataclass(frozen=True, eq=False)
class Manifest:
    """A whole ``manifest.json`` (every field: :mod:`.format`).

    ``image_shape`` is the binned (H, W); ``intrinsics`` are pinhole (no
    distortion is stored), at that resolution; ``frames`` are the JSON's
    ``images``, in the order of the arrays. ``masks_file`` is None without masks
    (and then ``masks_source`` and ``mask_mean_fraction`` are too).
    """

    format: str
    version: int
    created_by: str
    capture: str
    kind: str
    images_file: str
    saturated_file: str
    image_shape: tuple[int, int]
    intrinsics: Intrinsics
    rig: str
    scene: SceneDescription
    pose_source: str | None
    pose_report: str
    holdout_every: int
    exposure: ExposureGroups
    dropped: tuple[DroppedImage, ...]
    frames: tuple[Frame, ...]
    masks_file: str | None = None
    masks_source: str | None = None
    mask_mean_fraction: float | None = None
    timings: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        masked = self.masks_file is not None
        k = self.intrinsics
        out: dict[str, Any] = {
            "format": self.format,
            "version": self.version,
            "created_by": self.created_by,
            "capture": self.capture,
            "kind": self.kind,
            "images_file": self.images_file,
            "saturated_file": self.saturated_file,
            "image_shape": list(self.image_shape),
            "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
            "rig": self.rig,
            "scene": self.scene.to_json(),
            "pose_source": self.pose_source,
            "pose_report": self.pose_report,
            "holdout_every": self.holdout_every,
            "exposure": self.exposure.to_json(),
            "dropped": [d.to_json() for d in self.dropped],
            "images": [f.to_json(masked=masked) for f in self.frames],
        }
        if masked:
            out["masks_file"] = self.masks_file
            out["masks_source"] = self.masks_source
            out["mask_mean_fraction"] = self.mask_mean_fraction
        out["timings"] = dict(self.timings)
        return out

    @classmethod
    def from_json(cls, d: Any, source: Path | None = None) -> Manifest:
        """Reads a manifest (``source``: its file, for messages).

        Raises:
            RawnerfError: not a rawnerf dataset manifest, another format version, or
                a missing or ill-typed key (the message names it).
        """
        r = _Json.wrap(d, source, "")
        if r.obj.get("format") != FORMAT_NAME:
            raise RawnerfError(source, "not a rawnerf dataset manifest")
        if r.obj.get("version") != FORMAT_VERSION:
            raise RawnerfError(
                source, f"dataset format version {r.obj.get('version')} is not {FORMAT_VERSION}; re-run rawnerf-ingest"
            )
        shape = r.items("image_shape")
        if len(shape) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in shape):
            r.fail("image_shape", f"must be two positive whole numbers (H, W), not {shape!r}")
        k = r.required("intrinsics")
        exposure = ExposureGroups._read(r.required("exposure"))
        frames = tuple(Frame._read(f) for f in r.each("images"))
        for n, f in enumerate(frames):
            if not 0 <= f.exposure_group < len(exposure.groups):
                r.fail(f"images[{n}].exposure_group", f"is {f.exposure_group}, not one of the {len(exposure.groups)} exposure groups")
        timings = r.child("timings", optional=True)
        return cls(
            format=FORMAT_NAME,
            version=FORMAT_VERSION,
            created_by=r.text("created_by"),
            capture=r.text("capture", ""),  # older readers' default: no capture, so no synthetic truth
            kind=r.text("kind"),
            images_file=r.file_name("images_file", IMAGES),
            saturated_file=r.file_name("saturated_file", SATURATED),
            image_shape=(shape[0], shape[1]),
            intrinsics=Intrinsics(
                fx=k.number("fx"), fy=k.number("fy"), cx=k.number("cx"), cy=k.number("cy"), width=k.integer("width"), height=k.integer("height")
            ),
            rig=r.text("rig", "unknown"),
            scene=SceneDescription._read(r.required("scene")),
            pose_source=r.text("pose_source", None, optional=True),
            pose_report=r.text("pose_report"),
            holdout_every=r.integer("holdout_every"),
            exposure=exposure,
            dropped=tuple(DroppedImage._read(x) for x in r.each("dropped")),
            frames=frames,
            masks_file=r.file_name("masks_file", None),
            masks_source=r.text("masks_source", None, optional=True),
            mask_mean_fraction=r.number("mask_mean_fraction", None, optional=True),
            timings={} if timings is None else {key: timings.number(key) for key in timings.obj},
        )
