"""Which way each patch faces the scene: a few cosine rays per patch, sorted by what they meet.

Real scenes model walls facing out as often as in, and make them double-sided; a lightmap texel
holds one value for both sides, so the bake must know which side is the one people see. Each
patch's rays either meet another connected piece of geometry ("other": the side looks into the
scene), meet its own piece (the inside of a closed shell, a hollow tub's cavity) or leave the
scene (the outside of a room).
"""
from __future__ import annotations

import numpy as np

from .patches import Patches
from .raytrace import RayScene, hemisphere_rays

PROBE_SIDE = 3          # 3 x 3 stratified rays per patch
# A side is sealed when fewer of its rays than this meet other geometry (a box standing on a
# floor: its inside's rays meet the floor through the coincident bottom, about 13 %; a bowl's
# inside sees the room with half of them) and almost none leave the scene.
SEALED_OTHER = 0.25
SEALED_ESCAPE = 0.01


def probe_sides(patches: Patches, rays: RayScene, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(escape (p,), other (p,)) float64: fractions of PROBE_SIDE^2 cosine-distributed rays from
    each patch's front that hit nothing, and that hit a connected piece other than the patch's
    own (seeded: the same scene gives the same answer)."""
    p = len(patches)
    if p == 0:
        return np.zeros(0), np.zeros(0)
    m = PROBE_SIDE * PROBE_SIDE
    jitter = np.random.default_rng(seed + 104729).random((p, m, 4))
    origins, dirs = hemisphere_rays(patches.verts, patches.nverts, patches.normal, np.arange(p, dtype=np.int64),
                                    PROBE_SIDE, jitter, rays.epsilon_m)
    prim, _, _, _ = rays.intersect(origins, dirs)
    hit = prim >= 0
    own = np.repeat(patches.component, m)
    other = np.zeros(len(prim), dtype=bool)
    other[hit] = patches.component[patches.tri_front[prim[hit]]] != own[hit]
    return (~hit).reshape(p, m).mean(axis=1), other.reshape(p, m).mean(axis=1)


def drop_enclosed(patches: Patches, seed: int = 0) -> tuple[Patches, int]:
    """(patches without the enclosed sides, how many were dropped).

    A side of a connected piece (its front patches, or its back-facing twins) is *enclosed* when
    its probe rays (all of its patches' together) meet the piece itself, with fewer than
    SEALED_OTHER meeting other geometry and fewer than SEALED_ESCAPE leaving the scene: the
    inside of a closed double-sided shell (a bottle, a crate on the floor, the cavity of a hollow
    tub). No light can reach it unless a
    light sits inside, so a side is only dropped when no emitting patch lies within the piece's
    bounds and the other side of the piece is not enclosed too. Kept, such sides took light
    through cluster links (a cluster pushes what it receives to every member facing the way it
    came), reflected it and re-emitted it from inside closed shells.
    A triangle whose front side is dropped keeps its back (``tri_front`` = -1)."""
    if patches.escape is None or patches.other is None or len(patches) == 0:
        return patches, 0
    n = len(patches)
    comp = patches.component.astype(np.int64)
    side_key = comp * 2 + patches.is_back
    n_keys = int(side_key.max()) + 1
    count = np.maximum(np.bincount(side_key, minlength=n_keys), 1)
    other = np.bincount(side_key, patches.other, n_keys) / count
    escape = np.bincount(side_key, patches.escape, n_keys) / count
    sealed = (other < SEALED_OTHER) & (escape < SEALED_ESCAPE)
    emits = patches.exitance.max(axis=1) > 0
    # Pieces with an emitter within their bounds (a room shell around its lamp) stay whole.
    n_comp = int(comp.max()) + 1
    lo = np.full((n_comp, 3), np.inf)
    hi = np.full((n_comp, 3), -np.inf)
    v = patches.verts
    np.minimum.at(lo, comp, v.min(axis=1))
    np.maximum.at(hi, comp, v.max(axis=1))
    pair = np.zeros(n_comp * 2, dtype=bool)
    pair[: n_keys] = sealed
    pair = pair.reshape(n_comp, 2)
    lit_inside = np.zeros(n_comp, dtype=bool)
    cand = np.nonzero(pair.any(axis=1))[0]
    pts = patches.centroid()[emits]
    for i in range(0, len(pts), 64):                 # (64, candidates, 3) booleans at a time
        q = pts[i:i + 64, None, :]
        lit_inside[cand] |= np.all((q >= lo[cand]) & (q <= hi[cand]), axis=2).any(axis=0)
    both = pair[:, 0] & pair[:, 1]
    drop_key = pair & ~both[:, None] & ~lit_inside[:, None]
    drop = drop_key.reshape(-1)[side_key] & ~emits
    # Only sides that have a twin (double-sided triangles): a single-sided shell is its one side.
    has_twin = np.zeros(n, dtype=bool)
    has_twin[patches.tri_front[patches.tri_back >= 0]] = True
    has_twin[patches.tri_back[patches.tri_back >= 0]] = True
    drop &= has_twin
    k = int(drop.sum())
    if k == 0:
        return patches, 0
    return patches.permuted(np.nonzero(~drop)[0]), k
