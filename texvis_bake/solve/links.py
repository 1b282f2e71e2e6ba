"""The link oracle: for arrays of (receiver, emitter) pairs, the transfer estimate, its bounds
and a visibility estimate (DESIGN.md §4).

``F`` is irradiance at the receiver per unit radiosity of the emitter (W/m^2 per W/m^2), so a
link gathers ``F * V * B_emitter``, spread over the receiver's four samples by its ``shape``.
``F_hi`` bounds the form factor anywhere on the receiver and ``F_dev`` bounds how far the
interpolated field can be from it:

* element <- element: the exact point-to-polygon form factor at the receiver's sample points
  (estimate and shape; a 4x4 rule where the field is curved) and corners (F_hi; F_dev = the
  corners' deviation from the field extrapolated from the samples);
* anything involving a cluster: an element emitter is its exact polygon (or its four children
  as points); a cluster emitter is four point sources at its *power* samples (where its light
  comes from, with their normals); an element receiver takes them at its samples with its
  normal, a cluster receiver at four member surface points with the members' normals. F_hi is
  the rigorous A_S/(pi d_min^2) for separated boxes; touching boxes must split unless both ends
  lie in one connected object (then twice the sampled estimates); F_dev = F_hi;
* directional light: the receiver cosine averaged over the light's cone (exact on a planar
  element, also where its horizon cuts the cone: :func:`kernels.cone_cosine`; a cluster
  receiver: the fraction of its area facing the light).

Visibility: one ray per receiver sample to an emitter sample (or along a directional light's
cone); samples of clusters lie on member surfaces. States: 0 all blocked, 1 partial, 2 proven
clear (shaft culling), -1 not evaluated (deferred while the emitter is dark).

The per-link loops are numba kernels (:mod:`texvis_bake.solve.kernels`).
"""
from __future__ import annotations

import numpy as np

from ..prepare.hierarchy import Hierarchy
from ..prepare.lights import Directional
from ..prepare.raytrace import RayScene
from . import kernels
from .gather import corner_extrapolation, tri_residual
from .shaft import blocker_candidates

VIS_DEFERRED, VIS_NONE, VIS_PARTIAL, VIS_FULL = -1, 0, 1, 2
CORNERS = corner_extrapolation()
TRI_RESIDUAL = tri_residual()


def geometric_terms(h: Hierarchy, recv: np.ndarray, emit: np.ndarray, dirl: Directional,
                    emission):
    """(F, F_dev, F_hi, shape (L,4), curved (L,)) for pairs; F_hi == 0 means no transfer is
    possible; ``curved`` element pairs deserve the finer mean of :func:`fine_means`."""
    nd = h.nodes
    n = nd.n
    dirs = dirl.direction if len(dirl) else np.zeros((1, 3))
    return kernels.geometric_terms(
        np.ascontiguousarray(recv, dtype=np.int64), np.ascontiguousarray(emit, dtype=np.int64),
        nd.kind[:n], nd.verts[:n], nd.nverts[:n], nd.normal[:n], nd.centre[:n], nd.lo[:n],
        nd.hi[:n], nd.area[:n], nd.samples[:n], nd.sample_n[:n], nd.sample_w[:n],
        nd.sample_cover[:n], nd.patch_lo[:n], nd.patch_hi[:n], h.patches.normal, h.patches.area,
        emission[0][:n], emission[1][:n], emission[2][:n],
        h.node_object(), dirs, dirl.half_angle if len(dirl) else np.zeros(1),
        1e-9 * h.diagonal_m, CORNERS, TRI_RESIDUAL)


def visibility(h: Hierarchy, rays: RayScene, recv: np.ndarray, emit: np.ndarray,
               dirl: Directional, n_rays: int, emission):
    """(V fraction (L,), state (L,) int8, emitter sample weights (L,4)) for pairs.

    One ray per receiver sample k (k < n_rays, cycling over the 4 samples) to emitter sample
    (k + k//4 + offset) % 4, offset varying with the link so that pairings decorrelate. A ray
    counts when it leaves the front of its receiver sample's surface and arrives at the front of
    its emitter sample's surface (cluster samples lie on member surfaces; a cluster emits from its
    power samples, see the refiner). Rays are weighted by the point-to-point
    kernel cos_r cos_e / r^2 (directional: cos_r), as in the form factor. The weights sum to 1 and
    say how much each child quarter of an element emitter contributes (sample k of an element is
    the centroid of its child k); the gather reads a split emitter through them.
    """
    nd = h.nodes
    n = nd.n
    L = len(recv)
    if L == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int8), np.zeros((0, 4), np.float32)
    dirs = dirl.direction if len(dirl) else np.zeros((1, 3))
    half = dirl.half_angle if len(dirl) else np.zeros(1)
    o, t, app, kern, es = kernels.build_rays(
        np.ascontiguousarray(recv, dtype=np.int64), np.ascontiguousarray(emit, dtype=np.int64),
        nd.samples[:n], nd.sample_n[:n], emission[0][:n], emission[1][:n], dirs, half,
        n_rays, rays.epsilon_m, 4.0 * h.diagonal_m)
    blocked = rays.occluded_where(o, t, app, stop_at_portals(dirl, emit, n_rays))
    return kernels.reduce_visibility(blocked, app, kern, es, n_rays)


def portal_blocked(dirl: Directional, emit: np.ndarray) -> np.ndarray | None:
    """(L,) bool: links whose emitter is a source stopped by sky portals (a sky cell); None when
    there is none."""
    pb = dirl.portal_blocked
    if pb is None or not pb.any():
        return None
    emit = np.asarray(emit, dtype=np.int64)
    return (emit < 0) & pb[np.where(emit < 0, -emit - 1, 0)]


def stop_at_portals(dirl: Directional, emit: np.ndarray, n_rays: int) -> np.ndarray | None:
    """(L * n_rays,) bool: the rays (``n_rays`` per link, in link order) that stop at portals."""
    cell = portal_blocked(dirl, emit)
    return None if cell is None else np.repeat(cell, n_rays)


def blocker_candidates_for(h: Hierarchy, recv: np.ndarray, emit: np.ndarray, dirl: Directional) -> np.ndarray:
    """(L,) bool: shaft culling finds a possible blocker (False = proven fully visible). Links
    from sources that sky portals stop are never proven: the shafts do not see portals."""
    nd = h.nodes
    n = nd.n
    dirs = dirl.direction if len(dirl) else np.zeros((1, 3))
    cand = _blocker_candidates(h, recv, emit, dirl, nd, n, dirs)
    cell = portal_blocked(dirl, emit)
    return cand if cell is None else cand | cell


def _blocker_candidates(h, recv, emit, dirl, nd, n, dirs):
    return blocker_candidates(
        np.ascontiguousarray(recv, dtype=np.int64), np.ascontiguousarray(emit, dtype=np.int64),
        nd.kind[:n], nd.lo[:n], nd.hi[:n], nd.normal[:n], nd.centre[:n], nd.first_child[:n],
        nd.n_children[:n], nd.patch_lo[:n],
        nd.patch_hi[:n], h.root, dirs, dirl.half_angle if len(dirl) else np.zeros(1),
        2.0 * h.diagonal_m, 1e-7 * h.diagonal_m)


def fine_means(h: Hierarchy, recv: np.ndarray, emit: np.ndarray) -> np.ndarray:
    """Mean form factor of element<-element links by a 4x4 rule over the receiver."""
    nd = h.nodes
    n = nd.n
    return kernels.refine_means(np.ascontiguousarray(recv, dtype=np.int64),
                                np.ascontiguousarray(emit, dtype=np.int64),
                                nd.verts[:n], nd.nverts[:n], nd.normal[:n], nd.centre[:n])


#: Rays per link from a directional light to a cluster (see :func:`cluster_distant_visibility`).
CLUSTER_DISTANT_RAYS = 64


def cluster_distant_visibility(h: Hierarchy, rays: RayScene, recv: np.ndarray, light: np.ndarray,
                               dirl: Directional, n_rays: int = CLUSTER_DISTANT_RAYS) -> np.ndarray:
    """(L,) visible share of directional lights ``light`` at clusters ``recv``, from points of
    their member patches drawn by area x cos toward the light (-1: no member faces it).

    A cluster's four fixed samples stand for all of its members: under a sky seen through a
    window one sample in the sunlit patch of a floor made the whole room's upward faces take a
    quarter of the window's light. The members' own area-weighted visibility is what the push
    to them by their normals spends, so the cluster's link carries the power that reaches it."""
    nd = h.nodes
    pt = h.patches
    o, t, app = kernels.build_cluster_distant_rays(
        np.ascontiguousarray(recv, dtype=np.int64), np.ascontiguousarray(light, dtype=np.int64),
        nd.patch_lo, nd.patch_hi, pt.verts, pt.nverts, pt.normal, pt.area,
        np.ascontiguousarray(dirl.direction, dtype=np.float64), np.ascontiguousarray(dirl.half_angle, dtype=np.float64),
        n_rays, rays.epsilon_m, 4.0 * h.diagonal_m)
    blocked = rays.occluded_where(o, t, app, stop_at_portals(dirl, -1 - np.asarray(light, dtype=np.int64), n_rays))
    app = app.reshape(-1, n_rays)
    seen = (app & ~blocked.reshape(-1, n_rays)).sum(axis=1)
    cast = app.sum(axis=1)
    return np.where(cast > 0, seen / np.maximum(cast, 1), -1.0)
