"""Converged reference radiosity at surface points, cached by scene content.

Points are spread by area over the surfaces that reflect light (emitters excluded). Each point
also gets the fraction of its direct light that is blocked (256 rays towards random points of
the emitters, cosine-weighted); points with 5-95 % blocked are the *penumbra*: where the
reference's gradient is high and where methods of visibility differ. Cached under
``$XDG_CACHE_HOME/texvis-bake/references/`` by a hash of the scene's geometry, materials and
lights and of the sampling parameters.
"""
from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass

import numpy as np

from ..cache import cache_root
from ..reference import ReferenceEstimator, sample_surface_points

REFERENCE_VERSION = 1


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
    """sha256 of everything that determines the light: geometry, sidedness, materials, lights."""
    h = hashlib.sha256(f"ref-v{REFERENCE_VERSION}".encode())
    for a in (scene.positions, scene.triangles, scene.tri_material, scene.tri_double_sided,
              scene.material_reflectance, scene.material_exitance, scene.directional.direction,
              scene.directional.irradiance_w_m2, scene.directional.half_angle_rad):
        h.update(np.ascontiguousarray(a).tobytes())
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
    tri, bary = sample_surface_points(scene, points, seed=seed, tri_mask=receivers)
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
