"""The load stage's output: one :class:`Scene` of numpy arrays in meters.

Loaders (``texvis_bake.io``) fill a :class:`SceneBuilder` mesh by mesh and light by light; its
:meth:`SceneBuilder.build` checks every array (finite, indices in range), removes zero-area
triangles (and counts them) and returns the frozen-shape :class:`Scene`.

Radiometric convention: RGB values are radiometric per channel. A surface's ``exitance`` is its
emitted radiant exitance M in W/m^2 (M = pi * L for a Lambertian emitter of radiance L); see
:mod:`texvis_bake.radiometry` for every conversion from file units.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ReadError

# Z-up file axes -> Y-up (glTF, the preview, Mitsuba): -90 degrees about X.
Y_UP_FROM_Z_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def y_up_rotation(up_axis: str) -> np.ndarray:
    """(3,3) rotation taking a file's axes to Y up."""
    return Y_UP_FROM_Z_UP if up_axis == "Z" else np.eye(3)


MAX_COORDINATE_M = 1e9          # beyond the solar system's scale: a corrupt or misscaled file
MAX_EXITANCE_W_M2 = 1e15        # far above any physical emitter (the sun: 6.3e7 W/m^2)


@dataclass
class DirectionalLights:
    """Directional sources (UsdLux DistantLight, glTF directional).

    ``direction`` (k,3) float64: unit vector the light *travels* along (world).
    ``irradiance_w_m2`` (k,3) float64: irradiance on a surface facing the light, W/m^2.
    ``half_angle_rad`` (k,) float64: half the angular diameter of the source (0 = parallel).
    """

    names: list[str] = field(default_factory=list)
    direction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    irradiance_w_m2: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half_angle_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.names)


@dataclass
class Sky:
    """Light from a very distant environment (UsdLux DomeLight).

    ``radiance_w_m2_sr`` (h,w,3) float32: a lat-long map of the radiance arriving from each
    direction, in the OpenEXR layout UsdLux specifies: pixel (0, 0) has latitude +pi/2 and
    longitude +pi, pixel (w-1, h-1) latitude -pi/2 and longitude -pi (the first and last rows are
    the poles, the first and last columns the same meridian); latitude +pi/2 is the sky frame's
    +Y, longitude 0 its +Z and pi/2 its +X. Between pixels the radiance is read bilinearly. A
    constant sky is a 1 x 1 map. ``world_from_sky`` (3,3) float64: rotates sky-frame directions
    into the scene's (the file's) axes. ``texture``: the map's file, or None for a constant colour.
    """

    name: str
    radiance_w_m2_sr: np.ndarray
    world_from_sky: np.ndarray
    texture: str | None = None

    def radiance_toward(self, directions: np.ndarray) -> np.ndarray:
        """(k,3) radiance arriving from world ``directions`` (k,3) unit vectors toward the sky
        (the map read bilinearly between its pixels)."""
        local = np.asarray(directions, dtype=np.float64) @ self.world_from_sky   # inverse rotation
        m = self.radiance_w_m2_sr
        h, w = m.shape[:2]
        lat, lon = _lat_lon(local)
        (y0, y1, fy), (x0, x1, fx) = _taps((np.pi / 2 - lat) / np.pi, h), _taps((np.pi - lon) / (2 * np.pi), w)
        fy, fx = fy[:, None], fx[:, None]
        top = m[y0, x0] * (1 - fx) + m[y0, x1] * fx
        bottom = m[y1, x0] * (1 - fx) + m[y1, x1] * fx
        return (top * (1 - fy) + bottom * fy).astype(np.float64)

    def grid(self, rows: int) -> np.ndarray:
        """(rows, 2 rows, 3) float64: the radiance at the cell centres of a uniform lat-long grid
        (:func:`latlong_directions`, sky frame), read as :meth:`radiance_toward` does."""
        return read_latlong(self.radiance_w_m2_sr, (np.arange(rows) + 0.5) / rows,
                            (np.arange(2 * rows) + 0.5) / (2 * rows))


def read_latlong(m: np.ndarray, t_rows: np.ndarray, t_columns: np.ndarray) -> np.ndarray:
    """(len(t_rows), len(t_columns), 3) float64: the lat-long map ``m`` (h,w,3) read bilinearly
    at the grid of positions t in [0, 1] (0 the first pixel, 1 the last; latitude +pi/2 - t pi,
    longitude pi - 2 t pi)."""
    m = np.asarray(m, dtype=np.float64)
    ry, rx = _interpolation_matrix(t_rows, m.shape[0]), _interpolation_matrix(t_columns, m.shape[1])
    return np.stack([ry @ (rx @ m[..., c].T).T for c in range(3)], axis=-1)


def _taps(t: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation between n pixels at t in [0, 1] (pixel 0 at t = 0, pixel n-1 at 1):
    the two pixel indices (int64) and the weight of the second."""
    p = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0) * (n - 1)
    i0 = np.minimum(p.astype(np.int64), max(n - 2, 0))
    f = p - i0 if n > 1 else np.zeros_like(p)
    return i0, np.minimum(i0 + 1, n - 1), f


def _interpolation_matrix(t: np.ndarray, n: int):
    """(len(t), n) sparse weights reading n pixels linearly at positions t in [0, 1] (_taps)."""
    from scipy.sparse import csr_matrix

    i0, i1, f = _taps(t, n)
    rows = np.repeat(np.arange(len(t)), 2)
    return csr_matrix((np.stack([1 - f, f], axis=1).ravel(), (rows, np.stack([i0, i1], axis=1).ravel())),
                      shape=(len(t), n))


def latlong_pixel_directions(h: int, w: int) -> np.ndarray:
    """(h,w,3) unit vectors of the pixels of an h x w lat-long map in its own frame (the
    OpenEXR layout of :class:`Sky`: rows from latitude +pi/2 to -pi/2, columns from longitude
    +pi to -pi, both ends included)."""
    lat = np.pi / 2 - np.pi * (np.arange(h) / (h - 1) if h > 1 else np.full(1, 0.5))
    lon = np.pi - 2 * np.pi * (np.arange(w) / (w - 1) if w > 1 else np.full(1, 0.5))
    return _directions(lat, lon)


def latlong_solid_angles(h: int, w: int) -> np.ndarray:
    """(h,w) sr: solid angle of each cell of a uniform h x w lat-long grid (they sum to 4 pi)."""
    edges = np.cos(np.linspace(0.0, np.pi, h + 1))
    return np.repeat(((edges[:-1] - edges[1:]) * 2 * np.pi / w)[:, None], w, axis=1)


def latlong_directions(h: int, w: int) -> np.ndarray:
    """(h,w,3) unit vectors at the cell centres of a uniform h x w lat-long grid in the sky
    frame (the quadrature the solver and the estimator integrate a sky on; not a map's pixel
    positions, see :func:`latlong_pixel_directions`): latitude +pi/2 (+Y) at the top, longitude
    +pi at the left, longitude 0 toward +Z and pi/2 toward +X."""
    lat = np.pi / 2 - np.pi * (np.arange(h) + 0.5) / h
    lon = np.pi - 2 * np.pi * (np.arange(w) + 0.5) / w
    return _directions(lat, lon)


def latlong_cell_of(local: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(row (k,), column (k,)) int64 of the cell of a uniform h x w lat-long grid holding each
    sky-frame unit direction of ``local`` (k,3)."""
    lat, lon = _lat_lon(local)
    row = np.clip(((np.pi / 2 - lat) / np.pi * h).astype(np.int64), 0, h - 1)
    col = np.clip(((np.pi - lon) / (2 * np.pi) * w).astype(np.int64), 0, w - 1)
    return row, col


def _lat_lon(local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (rad, (k,) each) of sky-frame unit directions (k,3)."""
    return np.arcsin(np.clip(local[:, 1], -1.0, 1.0)), np.arctan2(local[:, 0], local[:, 2])


def _directions(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    cl = np.cos(lat)[:, None]
    return np.stack([cl * np.sin(lon)[None, :], np.repeat(np.sin(lat)[:, None], len(lon), axis=1),
                     cl * np.cos(lon)[None, :]], axis=-1)


@dataclass
class Camera:
    """A perspective camera from the file.

    ``world_from_camera`` (4,4) float64, column vectors (p_world = M @ [p,1]), translation in
    meters, the file's axes; the camera looks down its -Z with +Y up (USD and glTF alike).
    ``yfov_rad`` vertical field of view; ``aspect`` width / height; clipping in meters.
    """

    name: str
    world_from_camera: np.ndarray
    yfov_rad: float
    aspect: float
    near_m: float = 0.01
    far_m: float = 1e4


@dataclass
class Texture:
    """An albedo texture as its encoded file bytes (kept for the output asset and the preview).

    ``name`` a file name to write it under; ``colorspace`` 'sRGB', 'raw' or 'auto' (8-bit images
    are sRGB)."""

    name: str
    data: bytes
    colorspace: str = "auto"


@dataclass
class Cutout:
    """Where a material's surface is present: an alpha cut-out (UsdPreviewSurface ``opacity`` with
    ``opacityThreshold`` > 0, glTF ``alphaMode: MASK``, OBJ ``map_d``).

    ``present`` (h,w) bool: texels where opacity >= threshold, row 0 the image's top (v = 1 in the
    ``st`` convention), column 0 u = 0, repeated outside [0,1] and read at the nearest texel; a
    constant opacity is a 1 x 1 map. ``threshold`` the cut-off; ``source`` the alpha's file name
    or ``'constant'``; ``opacity_mean`` the mean opacity before the threshold.
    """

    present: np.ndarray
    threshold: float
    source: str
    opacity_mean: float = 1.0

    @property
    def coverage(self) -> float:
        """Fraction of the texture's area present."""
        return float(np.mean(self.present)) if self.present.size else 0.0


@dataclass
class Portal:
    """An opening through which the skies light an interior (UsdLux PortalLight).

    ``corners`` (4,3) float64: the rectangle's corners, m, counter-clockwise seen from the side
    the light goes to (so their normal, ``normal``, points into the interior: the light
    transmits along it, the PortalLight's local -Z).
    """

    name: str
    corners: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        c = self.corners
        n = np.cross(c[2] - c[0], c[3] - c[1])
        return n / np.linalg.norm(n)

    @property
    def area(self) -> float:
        c = self.corners
        return 0.5 * float(np.linalg.norm(np.cross(c[2] - c[0], c[3] - c[1])))


@dataclass
class Scene:
    """Triangles in world space, meters, with per-triangle object/material ids.

    positions        (n,3) float64  vertex positions, m (the file's own axes; ``up_axis`` says which is up)
    triangles        (t,3) int64    vertex indices, counter-clockwise seen from the front side
    tri_object       (t,)  int32    index into ``object_names``
    tri_material     (t,)  int32    index into ``material_names``
    tri_source_face  (t,)  int64    face index within the source mesh (for writing results back)
    tri_double_sided (t,)  bool     receives and reflects light on both sides
    material_reflectance (m,3) float64  diffuse reflectance rho in [0,1]
    material_exitance    (m,3) float64  emitted exitance, W/m^2
    material_albedo_texture  list[Texture | None]  per material: the diffuse colour texture
    material_albedo_factor   (m,3) float64  linear factor times the texture's colour = albedo
                             (with no texture: equal to the reflectance)
    corner_uv0       (t,3,2) float64 or None  texture coordinates per triangle corner, USD ``st``
                     convention (origin bottom-left); NaN where a mesh has none
    corner_uv1       (t,3,2) float64 or None  the file's second UV set (USD ``st1``, glTF
                     TEXCOORD_1), same convention; reused for the lightmap on request
    material_cutout  list[Cutout | None]  per material: its alpha cut-out (read through
                     ``corner_uv0``); None for an opaque surface
    translucent_materials list[str]  materials with opacity < 1 and no cut-off: treated opaque
    cameras          list[Camera]
    skies            list[Sky]      distant environments (DomeLight)
    portals          list[Portal]   openings the skies light the interior through (PortalLight)
    """

    source: str
    positions: np.ndarray
    triangles: np.ndarray
    tri_object: np.ndarray
    tri_material: np.ndarray
    tri_source_face: np.ndarray
    tri_double_sided: np.ndarray
    object_names: list[str]
    object_is_light: np.ndarray
    material_names: list[str]
    material_reflectance: np.ndarray
    material_exitance: np.ndarray
    directional: DirectionalLights
    up_axis: str = "Y"
    meters_per_unit: float = 1.0
    notes: list[str] = field(default_factory=list)
    removed_zero_area: int = 0
    material_albedo_texture: list = field(default_factory=list)
    material_albedo_factor: np.ndarray | None = None
    corner_uv0: np.ndarray | None = None
    corner_uv1: np.ndarray | None = None
    cameras: list = field(default_factory=list)
    skies: list = field(default_factory=list)
    material_cutout: list = field(default_factory=list)
    translucent_materials: list = field(default_factory=list)
    portals: list = field(default_factory=list)

    def __post_init__(self):
        m = len(self.material_names)
        if len(self.material_albedo_texture) != m:
            self.material_albedo_texture = [None] * m
        if len(self.material_cutout) != m:
            self.material_cutout = [None] * m
        if self.material_albedo_factor is None or len(self.material_albedo_factor) != m:
            self.material_albedo_factor = np.asarray(self.material_reflectance, dtype=np.float64).reshape(-1, 3).copy()

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def triangle_vertices(self) -> np.ndarray:
        """(t,3,3) float64 corner positions of every triangle."""
        return self.positions[self.triangles]

    def triangle_areas(self) -> np.ndarray:
        v = self.triangle_vertices()
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    def triangle_normals(self) -> np.ndarray:
        v = self.triangle_vertices()
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def tri_cutout(self) -> np.ndarray:
        """(t,) bool: triangles whose material is an alpha cut-out."""
        cut = [m for m, c in enumerate(self.material_cutout) if c is not None]
        if not cut:
            return np.zeros(self.n_triangles, dtype=bool)
        return np.isin(self.tri_material, cut)

    def tri_reflectance(self) -> np.ndarray:
        return self.material_reflectance[self.tri_material]

    def tri_exitance(self) -> np.ndarray:
        return self.material_exitance[self.tri_material]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if len(self.positions) == 0:
            return np.zeros(3), np.zeros(3)
        return self.positions.min(axis=0), self.positions.max(axis=0)

    def diagonal(self) -> float:
        lo, hi = self.bounds()
        return float(np.linalg.norm(hi - lo))

    def has_light(self) -> bool:
        emitting = np.any(self.material_exitance[self.tri_material] > 0) if self.n_triangles else False
        return bool(emitting or (len(self.directional) and np.any(self.directional.irradiance_w_m2 > 0))
                    or any(np.any(s.radiance_w_m2_sr > 0) for s in self.skies))


def _coincident_duplicates(v: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t,) bool triangles whose three corners (in any order) repeat an earlier kept triangle's,
    to 1e-9 of the scene's size, and (t,) int64 that first triangle for each (else -1)."""
    if len(v) < 2:
        return np.zeros(len(v), bool), np.full(len(v), -1, dtype=np.int64)
    scale = max(float(np.abs(v).max()), 1e-30) * 1e-9
    q = np.ascontiguousarray(np.round(v / scale).astype(np.int64))        # (t,3,3)
    # Sort each triangle's corners (as xyz records) so windings and rotations compare equal.
    corners = np.sort(q.view([("x", np.int64), ("y", np.int64), ("z", np.int64)]).reshape(len(v), 3), axis=1)
    key = corners.view(np.int64).reshape(len(v), 9)
    # (Triangles of one group have the same area, so all of them are kept or none.)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    of = first[inv.reshape(-1)].astype(np.int64)
    dup = keep & (of != np.arange(len(v)))
    return dup, np.where(dup, of, -1)


class SceneBuilder:
    """Accumulates meshes, materials and lights from a loader, then validates them."""

    def __init__(self, source: str):
        self.source = str(source)
        self._positions: list[np.ndarray] = []
        self._triangles: list[np.ndarray] = []
        self._tri_object: list[np.ndarray] = []
        self._tri_material: list[np.ndarray] = []
        self._tri_face: list[np.ndarray] = []
        self._tri_double: list[np.ndarray] = []
        self._n_vertices = 0
        self.object_names: list[str] = []
        self.object_is_light: list[bool] = []
        self.material_names: list[str] = []
        self._material_rho: list[np.ndarray] = []
        self._material_exitance: list[np.ndarray] = []
        self._material_index: dict[str, int] = {}
        self._albedo_texture: list = []
        self._albedo_factor: list[np.ndarray] = []
        self._cutout: list = []
        self.translucent: list[str] = []
        self._uv0: list[np.ndarray | None] = []
        self._uv1: list[np.ndarray | None] = []
        self.cameras: list[Camera] = []
        self.directional = DirectionalLights()
        self.skies: list[Sky] = []
        self.portals: list[Portal] = []
        self.notes: list[str] = []
        self.up_axis = "Y"
        self.meters_per_unit = 1.0

    def note(self, element: str, message: str) -> None:
        """Record something the bake does not honour exactly (goes into the report)."""
        self.notes.append(f"{element}: {message}")

    def material(self, name: str, reflectance, exitance=(0.0, 0.0, 0.0), *,
                 albedo_texture: Texture | None = None, albedo_factor=None,
                 cutout: Cutout | None = None) -> int:
        """Index of material ``name`` (created on first use). ``albedo_texture`` and
        ``albedo_factor`` (3,) describe a textured diffuse colour whose mean is ``reflectance``;
        ``cutout`` its alpha cut-out."""
        if name in self._material_index:
            return self._material_index[name]
        rho = np.asarray(reflectance, dtype=np.float64).reshape(3)
        m = np.asarray(exitance, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(rho)) and np.all(np.isfinite(m))):
            raise ReadError(self.source, "material has non-finite colour values", name)
        if np.any(m < 0):
            raise ReadError(self.source, f"negative emission {tuple(m)}", name)
        if np.any(m > MAX_EXITANCE_W_M2):
            raise ReadError(self.source, f"emission {float(m.max()):.3g} W/m^2 beyond {MAX_EXITANCE_W_M2:g} "
                            "(the sun's surface emits 6.3e7)", name)
        self._material_index[name] = len(self.material_names)
        self.material_names.append(name)
        self._material_rho.append(np.clip(rho, 0.0, 1.0))
        self._material_exitance.append(m)
        self._albedo_texture.append(albedo_texture)
        f = rho if albedo_factor is None or albedo_texture is None else np.asarray(albedo_factor, dtype=np.float64).reshape(3)
        self._albedo_factor.append(np.clip(f, 0.0, None))
        self._cutout.append(cutout)
        return self._material_index[name]

    def translucent_material(self, name: str, opacity: float) -> None:
        """Record a material whose opacity < 1 has no cut-off: it is baked as opaque."""
        if name not in self.translucent:
            self.translucent.append(name)
            self.note(name, f"opacity {opacity:.3g} without a cut-off is not simulated (treated as opaque)")

    def all_positions(self) -> np.ndarray:
        """(n,3) every vertex added so far (meters)."""
        return np.concatenate(self._positions) if self._positions else np.zeros((0, 3))

    def material_reflectance(self, index: int) -> np.ndarray:
        return self._material_rho[index]

    def material_exitance_of(self, indices) -> np.ndarray:
        return np.asarray(self._material_exitance).reshape(-1, 3)[np.asarray(indices, dtype=np.int64)]

    def add_mesh(self, name: str, positions: np.ndarray, triangles: np.ndarray,
                 materials: np.ndarray | int, *, source_faces: np.ndarray | None = None,
                 double_sided: bool | np.ndarray = False, is_light: bool = False,
                 uv0: np.ndarray | None = None, uv1: np.ndarray | None = None) -> int:
        """Add one object: positions (n,3) in meters, world space; triangles (t,3) indices;
        ``uv0``/``uv1`` (t,3,2) per-corner texture coordinates (``st`` convention) or None."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if not np.all(np.isfinite(positions)):
            raise ReadError(self.source, "non-finite (NaN or infinite) vertex coordinates", name)
        if len(positions) and np.abs(positions).max() > MAX_COORDINATE_M:
            raise ReadError(self.source, f"vertex coordinates beyond {MAX_COORDINATE_M:g} m "
                            f"(largest {np.abs(positions).max():.3g} m): not a plausible scene scale", name)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(positions)):
            raise ReadError(self.source, f"face vertex index out of range (mesh has "
                            f"{len(positions)} points, index {int(triangles.max())})", name)
        t = len(triangles)
        obj = len(self.object_names)
        self.object_names.append(name)
        self.object_is_light.append(is_light)
        self._positions.append(positions)
        self._triangles.append(triangles + self._n_vertices)
        self._n_vertices += len(positions)
        self._tri_object.append(np.full(t, obj, dtype=np.int32))
        self._tri_material.append(np.broadcast_to(np.asarray(materials, dtype=np.int32), (t,)).copy())
        self._tri_face.append(np.arange(t, dtype=np.int64) if source_faces is None
                              else np.asarray(source_faces, dtype=np.int64))
        self._tri_double.append(np.broadcast_to(np.asarray(double_sided, dtype=bool), (t,)).copy())
        for store, uv in ((self._uv0, uv0), (self._uv1, uv1)):
            if uv is not None:
                uv = np.asarray(uv, dtype=np.float64).reshape(t, 3, 2)
                if np.any(np.isinf(uv)):       # NaN marks corners without coordinates
                    raise ReadError(self.source, "infinite texture coordinates", name)
            store.append(uv)
        return obj

    def add_camera(self, camera: Camera) -> None:
        if np.all(np.isfinite(camera.world_from_camera)) and 0 < camera.yfov_rad < np.pi and camera.aspect > 0:
            self.cameras.append(camera)
        else:
            self.note(camera.name, "camera with an invalid transform or field of view ignored")

    def add_directional(self, name: str, direction, irradiance_w_m2, half_angle_rad: float) -> None:
        d = np.asarray(direction, dtype=np.float64).reshape(3)
        e = np.asarray(irradiance_w_m2, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(d)) and np.linalg.norm(d) > 0):
            raise ReadError(self.source, "directional light has no valid direction", name)
        if not np.all(np.isfinite(e)) or np.any(e < 0):
            raise ReadError(self.source, f"invalid directional light intensity {tuple(e)}", name)
        dl = self.directional
        dl.names.append(name)
        dl.direction = np.vstack([dl.direction, d / np.linalg.norm(d)])
        dl.irradiance_w_m2 = np.vstack([dl.irradiance_w_m2, e])
        dl.half_angle_rad = np.append(dl.half_angle_rad, float(half_angle_rad))

    def add_sky(self, name: str, radiance_w_m2_sr: np.ndarray, world_from_sky: np.ndarray,
                texture: str | None = None) -> None:
        """A distant environment (see :class:`Sky`); validated here."""
        rad = np.asarray(radiance_w_m2_sr, dtype=np.float32)
        if rad.ndim != 3 or rad.shape[2] != 3 or rad.shape[0] < 1 or rad.shape[1] < 1:
            raise ReadError(self.source, f"sky map must be (h,w,3), got {rad.shape}", name)
        if not np.all(np.isfinite(rad)) or np.any(rad < 0):
            raise ReadError(self.source, "sky radiance must be finite and non-negative"
                            + (f" (texture {texture})" if texture else ""), name)
        rot = np.asarray(world_from_sky, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(rot)):
            raise ReadError(self.source, "sky has a non-finite transform", name)
        u, _, vt = np.linalg.svd(rot)
        self.skies.append(Sky(name, rad, u @ vt, texture))      # the rotation part only

    def add_portal(self, name: str, corners) -> None:
        """A sky portal (see :class:`Portal`): a planar, non-degenerate rectangle; validated here."""
        c = np.asarray(corners, dtype=np.float64).reshape(4, 3)
        if not np.all(np.isfinite(c)) or np.abs(c).max() > MAX_COORDINATE_M:
            raise ReadError(self.source, "portal corners must be finite", name)
        portal = Portal(name, c)
        if not portal.area > 0:
            raise ReadError(self.source, "portal has no area (width or height 0)", name)
        self.portals.append(portal)

    def build(self, coincident: str = "merge") -> Scene:
        """The validated scene; ``coincident`` ("merge" or "keep"): see ``LoadOptions``."""
        cat = lambda parts, shape, dtype: (np.concatenate(parts).astype(dtype, copy=False)  # noqa: E731
                                           if parts else np.zeros(shape, dtype=dtype))
        positions = cat(self._positions, (0, 3), np.float64)
        triangles = cat(self._triangles, (0, 3), np.int64)
        tri_object = cat(self._tri_object, (0,), np.int32)
        tri_material = cat(self._tri_material, (0,), np.int32)
        tri_face = cat(self._tri_face, (0,), np.int64)
        tri_double = cat(self._tri_double, (0,), bool)
        uv0, uv1 = self._corner_uvs(self._uv0), self._corner_uvs(self._uv1)
        removed = 0
        if len(triangles):
            v = positions[triangles]
            cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            area2 = np.linalg.norm(cross, axis=1)
            # A triangle is degenerate when its area is negligible against its longest edge squared
            # (relative, so tiny but well-shaped triangles at 1e-3 m survive).
            edge2 = np.max(np.stack([np.sum((v[:, i] - v[:, (i + 1) % 3]) ** 2, axis=1)
                                     for i in range(3)]), axis=0)
            keep = area2 > 1e-12 * edge2
            keep &= area2 > 0
            removed = int((~keep).sum())
            dup, of = _coincident_duplicates(v, keep) if coincident == "merge" else (np.zeros(len(v), bool), None)
            if dup.any():
                # Coincident faces (the same triangle twice) would both absorb the light that
                # reaches one surface: the first is kept. A single-sided triangle with a reversed
                # copy is a two-sided sheet: the first becomes double-sided (one material).
                first = of[dup]
                reversed_ = np.einsum("ij,ij->i", cross[dup], cross[first]) < 0
                sheet = reversed_ & ~tri_double[dup] & ~tri_double[first]
                if sheet.any():
                    tri_double = tri_double.copy()
                    tri_double[first[sheet]] = True
                    self.notes.append(f"<scene>: {int(sheet.sum())} reversed pair(s) of coincident single-sided "
                                      "triangles merged into double-sided triangles")
                keep &= ~dup
                if (~sheet).any():
                    self.notes.append(f"<scene>: {int((~sheet).sum())} coincident duplicate triangle(s) removed "
                                      "(the first of each set is kept)")
            if not keep.all():
                triangles, tri_object, tri_material = triangles[keep], tri_object[keep], tri_material[keep]
                tri_face, tri_double = tri_face[keep], tri_double[keep]
                uv0 = None if uv0 is None else uv0[keep]
                uv1 = None if uv1 is None else uv1[keep]
        return Scene(
            source=self.source, positions=positions, triangles=triangles, tri_object=tri_object,
            tri_material=tri_material, tri_source_face=tri_face, tri_double_sided=tri_double,
            object_names=list(self.object_names),
            object_is_light=np.asarray(self.object_is_light, dtype=bool),
            material_names=list(self.material_names),
            material_reflectance=(np.asarray(self._material_rho).reshape(-1, 3)),
            material_exitance=(np.asarray(self._material_exitance).reshape(-1, 3)),
            directional=self.directional, up_axis=self.up_axis,
            meters_per_unit=self.meters_per_unit, notes=list(self.notes), removed_zero_area=removed,
            material_albedo_texture=list(self._albedo_texture),
            material_albedo_factor=np.asarray(self._albedo_factor).reshape(-1, 3),
            corner_uv0=uv0, corner_uv1=uv1, cameras=list(self.cameras), skies=list(self.skies),
            material_cutout=list(self._cutout), translucent_materials=list(self.translucent),
            portals=list(self.portals))

    def _corner_uvs(self, parts: list) -> np.ndarray | None:
        """(t,3,2) of all meshes (NaN for meshes without), or None when no mesh has any."""
        if all(p is None for p in parts):
            return None
        return np.concatenate([p if p is not None else np.full((len(tr), 3, 2), np.nan)
                               for p, tr in zip(parts, self._triangles)]) if parts else None
