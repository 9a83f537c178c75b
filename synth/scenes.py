"""Procedural scenes: analytic primitives with textured materials, lamps and a window.

A :class:`Scene` is a tuple of :class:`SceneObject` (a primitive of
:mod:`rawnerf.synth.geometry`, a :class:`Material` and an id for the object masks),
a tuple of :class:`PointLight` that light the diffuse surfaces, a constant ambient
term and the camera rig it is meant to be seen from. Radiance is linear
*scene RGB* with Rec.709 primaries and D65 white, in arbitrary but fixed units
(a white diffuse surface under typical light is about 0.1-1; it is unbounded).

Shading (see :mod:`rawnerf.synth.render`) is Lambertian:

    L = albedo * (ambient + sum_lights I * cos_surface * cos_emitter / (pi d^2) * visible) + emission

An emitter is both an object (what the camera sees: ``Material.emission``) and
lights (what the surfaces receive): a small lamp of radiance L_e and radius r is a
point light of intensity L_e * pi r^2 at its centre, a window of radiance L_e and
area A is a few one-sided point samples of L_e * A / n each. Lamps cast hard
shadows; the window's samples do not (a cheap soft fill).

Named scenes (:func:`make_scene`), all closed so every ray hits something:

- ``room``: a furnished room seen from its front, for forward-facing rigs: boxes
  and spheres at several depths occluding each other and the walls, three small
  lamps (~100-1000x the diffuse surfaces) and a bright daylight window with mullions.
- ``room-night``: the same room at night: a dim window, dim ambient, the lamps on.
- ``tabletop``: a bounded cluster of objects on a tiled floor inside a textured
  dome, with two small lamps, for the 360 degree orbit rig.

A scene's geometry and textures are fixed by its name (textures come from a
generator seeded by the scene), so every capture of a scene shows the same world;
a capture's seed varies only the rig jitter, the noise and the perturbations.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from .geometry import Primitive, make_box, make_quad, make_sphere
from .rigs import ForwardFacingRig, OrbitRig, Rig
from .textures import Texture, constant_texture, procedural_albedo, sky_pattern, texture_from_image

_F32 = np.float32

#: Object ids at and above this are transient occluders (see :mod:`rawnerf.synth.capture`).
FIRST_TRANSIENT_ID = 200


@dataclasses.dataclass(frozen=True, eq=False)
class Material:
    """Diffuse albedo (linear Rec.709 reflectance texture) plus emitted radiance."""

    albedo: Texture | None  # None: no reflection (a pure emitter)
    emission: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3, dtype=_F32))  # (3,) radiance
    emission_pattern: Texture | None = None  # multiplies ``emission`` where given


@dataclasses.dataclass(frozen=True, eq=False)
class SceneObject:
    """One primitive with its material; ``object_id`` (1..255) labels it in the masks."""

    name: str
    object_id: int
    primitive: Primitive
    material: Material
    casts_shadow: bool = True


@dataclasses.dataclass(frozen=True, eq=False)
class PointLight:
    """A point of radiant intensity ``intensity`` (3,) (radiance x m^2), optionally one-sided.

    With ``facing`` set (a unit (3,) vector) it is a sample of an area light and its
    intensity falls with the cosine to ``facing`` (zero behind).
    """

    name: str
    position: np.ndarray  # (3,) float64 m
    intensity: np.ndarray  # (3,) float32
    facing: np.ndarray | None = None
    casts_shadows: bool = True


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    name: str
    description: str
    objects: tuple[SceneObject, ...]
    lights: tuple[PointLight, ...]
    ambient: np.ndarray  # (3,) float32: radiance reflected per unit albedo from ambient light
    rig: Rig

    def object_names(self) -> dict[int, str]:
        return {o.object_id: o.name for o in self.objects}


def with_objects(scene: Scene, objects: Sequence[SceneObject]) -> Scene:
    """``scene`` with extra objects (e.g. a transient occluder of one frame)."""
    if not objects:
        return scene
    return dataclasses.replace(scene, objects=scene.objects + tuple(objects))


def _rgb(*v: float) -> np.ndarray:
    return np.asarray(v, dtype=_F32)


def _part(name: str, primitive: Primitive, material: Material, casts_shadow: bool = True) -> SceneObject:
    """An object whose id :func:`_assemble` assigns."""
    return SceneObject(name, 0, primitive, material, casts_shadow)


def _textured(
    rng: np.random.Generator, tile_m: float, palette: Sequence[Sequence[float]], side: int = 512, **layers
) -> Material:
    return Material(albedo=texture_from_image(procedural_albedo(rng, palette, side=side, **layers), tile_m))


def _lamp(name: str, center: Sequence[float], radius: float, radiance: np.ndarray) -> tuple[SceneObject, PointLight]:
    """A small emissive sphere (not a shadow caster: it is the light) and its point light."""
    sphere = _part(name, make_sphere(center, radius), Material(albedo=None, emission=radiance), casts_shadow=False)
    intensity = (radiance * np.pi * radius**2).astype(_F32)
    return sphere, PointLight(name, np.asarray(center, dtype=np.float64), intensity)


def _window(
    rng: np.random.Generator,
    name: str,
    center: Sequence[float],
    half_w: float,
    half_h: float,
    radiance: float,
    samples: int = 2,
) -> tuple[SceneObject, list[PointLight]]:
    """An emissive quad facing +z showing sky, and the samples x samples points that let its light in."""
    pattern = texture_from_image(sky_pattern(rng, 256), tile_m=2 * half_h)
    quad = make_quad(center, (1, 0, 0), (0, 1, 0), half_w, half_h)
    obj = _part(
        name, quad, Material(albedo=None, emission=_rgb(radiance, radiance, radiance), emission_pattern=pattern)
    )
    mean_sky = pattern.level_image(pattern.levels - 1).reshape(-1, 3).mean(axis=0)
    per_sample = (radiance * mean_sky * 4 * half_w * half_h / samples**2).astype(_F32)
    facing = np.array([0.0, 0.0, 1.0])
    lights = []
    for i in range(samples):
        for j in range(samples):
            # Just inside the room, in front of the mullions.
            offset = np.array([(2 * (i + 0.5) / samples - 1) * half_w, (2 * (j + 0.5) / samples - 1) * half_h, 0.1])
            lights.append(
                PointLight(f"{name}-{i}{j}", np.asarray(center) + offset, per_sample, facing, casts_shadows=False)
            )
    return obj, lights


def _assemble(
    name: str,
    description: str,
    parts: Sequence[SceneObject],
    lights: Sequence[PointLight],
    ambient: np.ndarray,
    rig: Rig,
) -> Scene:
    """The scene with object ids 1, 2, ... in the order of ``parts``."""
    if len(parts) >= FIRST_TRANSIENT_ID:
        raise ValueError(f"a scene holds at most {FIRST_TRANSIENT_ID - 1} objects, got {len(parts)}")
    objects = tuple(dataclasses.replace(o, object_id=i + 1) for i, o in enumerate(parts))
    return Scene(name, description, objects, tuple(lights), ambient, rig)


# Palettes: linear Rec.709 reflectances.
_WOOD = [(0.30, 0.16, 0.07), (0.55, 0.34, 0.16), (0.20, 0.10, 0.05), (0.65, 0.45, 0.25)]
_PLASTER = [(0.62, 0.60, 0.55), (0.78, 0.76, 0.70), (0.25, 0.35, 0.55), (0.60, 0.20, 0.15), (0.20, 0.45, 0.25)]
_WALLPAPER = [(0.45, 0.50, 0.40), (0.65, 0.68, 0.55), (0.70, 0.55, 0.20), (0.15, 0.25, 0.40), (0.55, 0.15, 0.20)]
_FABRIC = [(0.10, 0.20, 0.45), (0.25, 0.45, 0.75), (0.80, 0.75, 0.60), (0.70, 0.20, 0.10)]
_STONE = [(0.35, 0.34, 0.32), (0.55, 0.53, 0.50), (0.20, 0.22, 0.25), (0.60, 0.50, 0.35), (0.15, 0.30, 0.20)]
_POSTER = [(0.85, 0.82, 0.75), (0.90, 0.88, 0.80), (0.75, 0.10, 0.10), (0.10, 0.30, 0.70), (0.95, 0.75, 0.10)]
_ORANGE = [(0.70, 0.30, 0.05), (0.85, 0.55, 0.15), (0.15, 0.10, 0.30), (0.90, 0.85, 0.70)]
_GREEN = [(0.10, 0.35, 0.15), (0.30, 0.60, 0.25), (0.80, 0.80, 0.30), (0.05, 0.10, 0.05)]


def _room(name: str, description: str, window_radiance: float, lamp_radiance: float, ambient: float) -> Scene:
    rng = np.random.default_rng(20240611)
    x0, x1, y0, y1, z0, z1 = -2.5, 2.5, -1.2, 1.8, -6.0, 1.5
    cx, cy, cz = (x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2
    hx, hy, hz = (x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2
    # The room is convex and every light is inside it: walls never shadow, so they
    # are left out of the shadow rays.
    walls = [
        (
            "floor",
            make_quad((cx, y0, cz), (1, 0, 0), (0, 0, 1), hx, hz),
            _textured(
                rng, 2 * hz, _WOOD, side=1024, stripe_cycles=24, stripe_contrast=0.25, blobs=120, blob_radius_px=(2, 14)
            ),
        ),
        (
            "back-wall",
            make_quad((cx, cy, z0), (1, 0, 0), (0, 1, 0), hx, hy),
            _textured(rng, 2 * hx, _PLASTER, side=1024, blobs=90, mark_lines=40, mark_px=9),
        ),
        (
            "left-wall",
            make_quad((x0, cy, cz), (0, 0, 1), (0, 1, 0), hz, hy),
            _textured(rng, 2 * hz, _WALLPAPER, side=1024, checker_cells=36, blobs=150, blob_radius_px=(3, 20)),
        ),
        (
            "right-wall",
            make_quad((x1, cy, cz), (0, 0, 1), (0, 1, 0), hz, hy),
            _textured(rng, 2 * hz, _WALLPAPER, side=1024, stripe_cycles=40, blobs=150, mark_lines=20, mark_px=12),
        ),
        (
            "ceiling",
            make_quad((cx, y1, cz), (1, 0, 0), (0, 0, 1), hx, hz),
            _textured(rng, 2 * hz, _PLASTER, side=512, blobs=60),
        ),
        (
            "front-wall",
            make_quad((cx, cy, z1), (1, 0, 0), (0, 1, 0), hx, hy),
            _textured(rng, 2 * hx, _PLASTER, side=256, blobs=20),
        ),
        (
            "poster",
            make_quad((x0 + 0.005, 0.4, -3.6), (0, 0, 1), (0, 1, 0), 0.6, 0.45),
            _textured(rng, 1.2, _POSTER, side=512, blobs=25, mark_lines=18, mark_px=14),
        ),
    ]
    parts = [_part(n, prim, mat, casts_shadow=False) for n, prim, mat in walls]
    window, window_lights = _window(rng, "window", (-1.0, 0.6, z0 + 0.005), 0.65, 0.45, window_radiance)
    frame = _textured(rng, 1.0, _WOOD[2:] + _WOOD[:2], side=128, blobs=10)
    parts += [
        window,
        _part("mullion-v", make_box((-1.0, 0.6, z0 + 0.03), (0.05, 0.95, 0.05)), frame),
        _part("mullion-h", make_box((-1.0, 0.65, z0 + 0.03), (1.35, 0.05, 0.05)), frame),
        _part(
            "crate",
            make_box((-0.9, y0 + 0.35, -2.6), (0.7, 0.7, 0.7), yaw_deg=25),
            _textured(
                rng, 1.0, _WOOD, side=512, checker_cells=8, checker_contrast=0.15, blobs=40, mark_lines=6, mark_px=16
            ),
        ),
        _part(
            "ball",
            make_sphere((0.75, y0 + 0.5, -2.1), 0.5),
            _textured(rng, np.pi, _FABRIC, side=512, checker_cells=12, blobs=50),
        ),
        _part(
            "pillar",
            make_box((0.15, -0.1, -3.9), (0.4, 2.2, 0.4), yaw_deg=10),
            _textured(rng, 1.0, _STONE, side=512, blobs=80, stripe_cycles=10, stripe_contrast=0.2),
        ),
        _part(
            "marble",
            make_sphere((-0.25, y0 + 0.2, -1.5), 0.2),
            _textured(rng, 2 * np.pi * 0.2, _ORANGE, side=256, stripe_cycles=6, blobs=30, blob_radius_px=(2, 10)),
        ),
        _part(
            "table",
            make_box((1.5, y0 + 0.35, -4.6), (1.2, 0.7, 0.8), yaw_deg=-15),
            _textured(rng, 1.5, _WOOD, side=512, stripe_cycles=16, blobs=60, mark_lines=4),
        ),
        _part(
            "globe",
            make_sphere((1.4, y0 + 1.0, -4.6), 0.3),
            _textured(rng, 2 * np.pi * 0.3, _GREEN, side=512, blobs=70, blob_radius_px=(3, 25)),
        ),
        _part(
            "far-ball",
            make_sphere((-1.7, 0.1, -5.0), 0.45),
            _textured(rng, 2 * np.pi * 0.45, _POSTER, side=512, checker_cells=16, blobs=40),
        ),
        _part(
            "book",
            make_box((-0.95, y0 + 0.76, -2.6), (0.35, 0.12, 0.25), yaw_deg=-10),
            _textured(rng, 0.5, _FABRIC[1:] + _FABRIC[:1], side=256, blobs=20, mark_lines=8, mark_px=8),
        ),
    ]
    warm = _rgb(1.0, 0.78, 0.52) * _F32(lamp_radiance)
    cool = _rgb(0.85, 0.9, 1.0) * _F32(lamp_radiance)
    lamps = [
        _lamp("lamp-1", (1.1, 0.75, -3.0), 0.05, warm),
        _lamp("lamp-2", (-0.6, 1.05, -3.4), 0.04, warm),
        _lamp("lamp-3", (1.05, 0.1, -5.6), 0.05, cool),
    ]
    parts += [sphere for sphere, _ in lamps]
    lights = [light for _, light in lamps] + window_lights
    rig = ForwardFacingRig(
        centre=(0.0, 0.0, 0.0), target=(0.0, -0.35, -3.5), radius_m=0.3, jitter_m=0.02, hfov_deg=62.0
    )
    return _assemble(name, description, parts, lights, _rgb(ambient, ambient, ambient * 1.05), rig)


def _tabletop() -> Scene:
    rng = np.random.default_rng(20240612)
    dome_pattern = texture_from_image(
        procedural_albedo(rng, _PLASTER, side=1024, blobs=200, blob_radius_px=(3, 25), checker_cells=24),
        tile_m=2 * np.pi * 12.0,
    )
    parts = [
        # A self-lit textured dome: the sky and distant surroundings.
        _part(
            "dome",
            make_sphere((0.0, 0.0, 0.0), 12.0),
            Material(albedo=None, emission=_rgb(0.35, 0.38, 0.45), emission_pattern=dome_pattern),
            casts_shadow=False,
        ),
        _part(
            "floor",
            make_quad((0.0, 0.0, 0.0), (1, 0, 0), (0, 0, -1), 8.0, 8.0),
            _textured(
                rng, 16.0, _STONE, side=1024, checker_cells=32, checker_contrast=0.2, blobs=300, blob_radius_px=(2, 12)
            ),
            casts_shadow=False,
        ),
        _part(
            "plinth",
            make_box((0.0, 0.1, 0.0), (1.8, 0.2, 1.8), yaw_deg=15),
            _textured(rng, 2.0, _WOOD, side=512, stripe_cycles=20, blobs=60, mark_lines=6),
        ),
        _part(
            "cube",
            make_box((0.45, 0.5, 0.3), (0.55, 0.6, 0.55), yaw_deg=30),
            _textured(rng, 1.0, _ORANGE, side=512, checker_cells=10, blobs=40, mark_lines=8, mark_px=14),
        ),
        _part(
            "ball",
            make_sphere((-0.45, 0.55, 0.35), 0.35),
            _textured(rng, 2 * np.pi * 0.35, _FABRIC, side=512, checker_cells=14, blobs=50),
        ),
        _part(
            "tower",
            make_box((-0.15, 0.8, -0.5), (0.3, 1.2, 0.3), yaw_deg=-20),
            _textured(rng, 1.0, _STONE, side=512, stripe_cycles=12, blobs=60),
        ),
        _part(
            "pebble",
            make_sphere((0.45, 0.42, -0.45), 0.22),
            _textured(rng, 2 * np.pi * 0.22, _GREEN, side=256, blobs=40, blob_radius_px=(2, 12)),
        ),
        _part(
            "slab",
            make_box((-0.5, 0.3, -0.05), (0.4, 0.2, 0.25), yaw_deg=60),
            _textured(rng, 0.6, _POSTER, side=256, blobs=20, mark_lines=10, mark_px=8),
        ),
    ]
    lamps = [
        _lamp("lamp-1", (0.95, 1.35, -0.35), 0.04, _rgb(1.0, 0.8, 0.55) * _F32(150.0)),
        _lamp("lamp-2", (-0.85, 1.0, 0.95), 0.04, _rgb(0.85, 0.9, 1.0) * _F32(150.0)),
    ]
    parts += [sphere for sphere, _ in lamps]
    rig = OrbitRig(centre=(0.0, 0.45, 0.0), radius_m=3.2, height_m=1.1, height_wave_m=0.25, hfov_deg=50.0)
    return _assemble(
        "tabletop",
        "objects on a plinth inside a textured dome, two small lamps (orbit rig)",
        parts,
        [light for _, light in lamps],
        _rgb(0.12, 0.12, 0.13),
        rig,
    )


SCENE_NAMES = ("room", "room-night", "tabletop")


def make_scene(name: str) -> Scene:
    """The named scene (one of :data:`SCENE_NAMES`); built afresh, deterministically."""
    match name:
        case "room":
            return _room(name, "a furnished room by day: bright window, three small lamps", 60.0, 150.0, 0.12)
        case "room-night":
            return _room(name, "the room at night: dim window, dim ambient, three small lamps", 0.4, 150.0, 0.004)
        case "tabletop":
            return _tabletop()
    raise ValueError(f"unknown scene {name!r}; choose from {', '.join(SCENE_NAMES)}")


def transient_bar(
    rng: np.random.Generator,
    world_from_cam: np.ndarray,
    hfov_deg: float,
    aspect: float,
    object_id: int,
    glow: float,
) -> SceneObject:
    """A coloured bar floating 0.5-1.0 m in front of one camera, 10-30 % of its view wide.

    Like the coloured-bar perturbations used to test NeRF-W: a flat, saturated,
    self-lit occluder that exists for one frame only. ``aspect`` is height / width;
    ``glow`` is its emitted radiance per unit colour (pick it near the scene's
    diffuse level so the bar is neither invisible nor an HDR light).
    """
    depth, half_w_view, half_h_view = _occluder_plane(rng, hfov_deg, aspect)
    vertical = bool(rng.random() < 0.5)
    thickness = rng.uniform(0.10, 0.30) * 2 * half_w_view
    if vertical:
        size_cam = (thickness, 2.4 * half_h_view, 0.02)
        centre_cam = (rng.uniform(-0.7, 0.7) * half_w_view, 0.0, -depth)
    else:
        size_cam = (2.4 * half_w_view, thickness, 0.02)
        centre_cam = (0.0, rng.uniform(-0.7, 0.7) * half_h_view, -depth)
    return _occluder(rng, world_from_cam, centre_cam, size_cam, object_id, glow)


def transient_patch(
    rng: np.random.Generator,
    world_from_cam: np.ndarray,
    hfov_deg: float,
    aspect: float,
    object_id: int,
    glow: float,
    share: float,
) -> SceneObject:
    """A coloured square 0.5-1.0 m in front of one camera, covering ``share`` of its view,
    wholly inside it at a random place (otherwise as :func:`transient_bar`)."""
    depth, half_w_view, half_h_view = _occluder_plane(rng, hfov_deg, aspect)
    side = float(np.sqrt(share * 4 * half_w_view * half_h_view))
    x = rng.uniform(-1, 1) * max(half_w_view - side / 2, 0.0)
    y = rng.uniform(-1, 1) * max(half_h_view - side / 2, 0.0)
    return _occluder(rng, world_from_cam, (x, y, -depth), (side, side, 0.02), object_id, glow)


def _occluder_plane(rng: np.random.Generator, hfov_deg: float, aspect: float) -> tuple[float, float, float]:
    """An occluder's distance in front of the camera, 0.5-1.0 m, and the view's half width and
    half height there (m)."""
    depth = rng.uniform(0.5, 1.0)
    half_w_view = depth * np.tan(np.radians(hfov_deg) / 2)
    return depth, half_w_view, half_w_view * aspect


def _occluder(
    rng: np.random.Generator,
    world_from_cam: np.ndarray,
    centre_cam: tuple[float, float, float],
    size_cam: tuple[float, float, float],
    object_id: int,
    glow: float,
) -> SceneObject:
    """A flat self-lit box of a random saturated colour, facing the camera, at ``centre_cam`` (m, camera frame)."""
    centre = world_from_cam[:3, :3] @ np.asarray(centre_cam) + world_from_cam[:3, 3]
    colours = ((0.9, 0.1, 0.1), (0.1, 0.8, 0.1), (0.1, 0.2, 0.9), (0.9, 0.8, 0.1), (0.8, 0.1, 0.8), (0.1, 0.8, 0.8))
    colour = _rgb(*colours[int(rng.integers(0, len(colours)))])
    box = make_box(centre, size_cam)
    box = dataclasses.replace(box, rotation=np.asarray(world_from_cam[:3, :3], dtype=np.float64))
    material = Material(albedo=constant_texture(colour), emission=colour * _F32(glow))
    return SceneObject(f"transient-{object_id}", object_id, box, material)
