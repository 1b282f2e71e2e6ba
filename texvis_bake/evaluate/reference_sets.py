"""Converged reference radiosity at surface points, cached by scene content.

Points are spread by area over the surfaces that reflect light (emitters excluded) and can be
seen: a point sealed off by the geometry around it (the floor under a box, a ceiling behind a
light mounted flush) is dropped — nothing renders it, and its value would only measure how a
method treats hidden surface (so is a point on the cut-away texels of an alpha cut-out).
Sealed: at least 95 % of 64 cosine-distributed rays hit, within 0.5 % of the scene diagonal or
on the back of a single-sided surface (the inside of a closed object). Each point also gets the
fraction of its direct light that is blocked (256 rays towards random points of the emitters,
cosine-weighted); points with 5-95 % blocked are the *penumbra*: where the reference's gradient
is high and where methods of visibility differ. Cached under
``$XDG_CACHE_HOME/texvis-bake/references/`` by a hash of the scene's geometry, materials, cut-outs
and lights and of the sampling parameters.
"""
from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass

import numpy as np

from ..cache import cache_root
from ..reference import ReferenceEstimator, sample_surface_points

REFERENCE_VERSION = 3


@dataclass
class ReferenceSet:
    """``tri`` (k,) int64 and ``bary`` (k,3) the points; ``radiosity_w_m2`` (k,3) and
    ``stderr_w_m2`` (k,3) the Monte Carlo estimate; ``blocked_fraction`` (k,) of direct light;
    ``penumbra`` (k,) bool; ``samples`` paths per point; ``seconds`` it took (when computed);
    ``cached`` whether it came from the cache."""
    tri: np.ndarray
    bary: np.ndarray
    radiosity_w_m2: np.ndarray
    stderr_w_m2: np.ndarray
    blocked_fraction: np.ndarray
    penumbra: np.ndarray
    samples: int
    seconds: float
    cached: bool


def scene_hash(scene) -> str:
    """sha256 of everything that determines the light: geometry, sidedness, materials, lights,
    skies."""
    h = hashlib.sha256(f"ref-v{REFERENCE_VERSION}".encode())
    for a in (scene.positions, scene.triangles, scene.tri_material, scene.tri_double_sided,
              scene.material_reflectance, scene.material_exitance, scene.directional.direction,
              scene.directional.irradiance_w_m2, scene.directional.half_angle_rad):
        h.update(np.ascontiguousarray(a).tobytes())
    for sky in scene.skies:        # (scenes without a sky keep their hash, and their cached sets)
        h.update(np.ascontiguousarray(sky.radiance_w_m2_sr).tobytes())
        h.update(np.ascontiguousarray(sky.world_from_sky).tobytes())
    for m, cut in enumerate(getattr(scene, "material_cutout", None) or []):    # (likewise cut-outs)
        if cut is not None:
            h.update(f"cutout{m}:{cut.present.shape}".encode())
            h.update(np.packbits(cut.present).tobytes())
    if scene.corner_uv0 is not None and any(c is not None for c in getattr(scene, "material_cutout", None) or []):
        h.update(np.ascontiguousarray(scene.corner_uv0[scene.tri_cutout()]).tobytes())
    return h.hexdigest()[:32]


def blocked_fraction(scene, rays, tri: np.ndarray, bary: np.ndarray, k: int = 256, seed: int = 3) -> np.ndarray:
    """(n,) fraction of each point's direct light from emitting triangles that is blocked
    (form-factor weighted; 0 where no emitter faces the point)."""
    emit = scene.tri_exitance().max(axis=1) > 0
    lt = np.nonzero(emit)[0]
    out = np.zeros(len(tri))
    if len(lt) == 0 or len(tri) == 0:
        return out
    rng = np.random.default_rng(seed)
    area = scene.triangle_areas()[lt] * scene.tri_exitance()[lt].max(axis=1)
    nrm = scene.triangle_normals()[tri]
    p = np.einsum("ij,ijk->ik", bary, scene.positions[scene.triangles[tri]])
    for s in range(0, len(tri), 2048):                    # bounded memory: 2048 x k rays at a time
        sl = slice(s, s + 2048)
        m = len(p[sl])
        pick = lt[np.searchsorted(np.cumsum(area) / area.sum(), rng.random((m, k)))]
        u = rng.random((m, k, 2))
        su = np.sqrt(u[..., 0])
        b = np.stack([1 - su, su * (1 - u[..., 1]), su * u[..., 1]], axis=-1)
        x = np.einsum("ijk,ijkl->ijl", b, scene.positions[scene.triangles[pick]])
        d = x - p[sl, None, :]
        r2 = np.maximum((d * d).sum(-1), 1e-300)
        ln = scene.triangle_normals()[pick]
        w = np.maximum((d * nrm[sl, None]).sum(-1), 0) * np.maximum(-(d * ln).sum(-1), 0) / r2 ** 2
        origin = np.repeat(p[sl] + 1e-5 * max(scene.diagonal(), 1e-9) * nrm[sl], k, axis=0)
        blocked = rays.occluded(origin, x.reshape(-1, 3)).reshape(m, k)
        tot = w.sum(axis=1)
        out[sl] = np.where(tot > 0, (w * blocked).sum(axis=1) / np.maximum(tot, 1e-300), 0.0)
    return out


def sealed(scene, rays, tri: np.ndarray, bary: np.ndarray, rays_per_point: int = 64, seed: int = 5) -> np.ndarray:
    """(n,) bool: points closed off by the geometry around them (see the module docstring)."""
    rng = np.random.default_rng(seed)
    n = scene.triangle_normals()[tri]
    p = np.einsum("ij,ijk->ik", bary, scene.positions[scene.triangles[tri]])
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    u = rng.random((len(tri), rays_per_point, 2))
    r, phi = np.sqrt(u[..., 0]), 2 * np.pi * u[..., 1]
    z = np.sqrt(np.maximum(1 - r * r, 0))
    d = ((r * np.cos(phi))[..., None] * t1[:, None] + (r * np.sin(phi))[..., None] * t2[:, None]
         + z[..., None] * n[:, None]).reshape(-1, 3)
    diag = max(scene.diagonal(), 1e-12)
    origin = np.repeat(p + 1e-6 * diag * n, rays_per_point, axis=0)
    hit, dist, _, _ = rays.intersect(origin, d)
    ok = hit >= 0
    h = np.maximum(hit, 0)
    back = ok & ((d * scene.triangle_normals()[h]).sum(axis=1) > 0) & ~scene.tri_double_sided[h]
    closed = ok & ((dist < 5e-3 * diag) | back)
    return closed.reshape(len(tri), rays_per_point).mean(axis=1) >= 0.95


def reference_set(scene, rays, points: int = 4000, samples: int = 1024, seed: int = 7,
                  use_cache: bool = True) -> ReferenceSet:
    """The reference at ``points`` random points with ``samples`` paths each (see module doc)."""
    key = f"{scene_hash(scene)}_{points}_{samples}_{seed}"
    f = cache_root() / "references" / f"{key}.npz"
    if use_cache and f.is_file():
        try:
            z = np.load(f)
            return ReferenceSet(z["tri"], z["bary"], z["radiosity"], z["stderr"], z["blocked"],
                                z["penumbra"], int(z["samples"]), float(z["seconds"]), True)
        except (OSError, ValueError, KeyError):
            pass
    t0 = time.perf_counter()
    receivers = (scene.tri_reflectance().max(axis=1) > 0) & ~(scene.tri_exitance().max(axis=1) > 0)
    # Draw extra points, drop the sealed ones, keep ``points`` of the rest.
    tri, bary = sample_surface_points(scene, int(points * 1.5) + 16, seed=seed, tri_mask=receivers)
    keep = ~sealed(scene, rays, tri, bary)
    if getattr(rays, "alpha", None) is not None:      # no surface there: a cut-out's cut-away texels
        keep &= rays.alpha.present(tri, bary[:, 1], bary[:, 2])
    tri, bary = tri[keep][:points], bary[keep][:points]
    est = ReferenceEstimator(scene, rays).radiosity(tri, bary, samples=samples, seed=seed + 1)
    frac = blocked_fraction(scene, rays, tri, bary, seed=seed + 2)
    pen = (frac > 0.05) & (frac < 0.95)
    seconds = time.perf_counter() - t0
    ref = ReferenceSet(tri, bary, est.radiosity, est.stderr, frac, pen, samples, seconds, False)
    if use_cache:
        try:
            f.parent.mkdir(parents=True, exist_ok=True)
            tmp = f.with_name(f".{f.stem}.{os.getpid()}.npz")
            np.savez_compressed(tmp, tri=tri, bary=bary, radiosity=est.radiosity, stderr=est.stderr,
                                blocked=frac, penumbra=pen, samples=samples, seconds=seconds)
            os.replace(tmp, f)
        except OSError:
            pass
    return ref
