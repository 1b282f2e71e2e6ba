"""Solve stage: refine -> gather -> push/pull, iterated (DESIGN.md §5).

Pass 1 refines the links from the root self-link (and root <- each directional light) with the
emitters' radiosity, then iterates gather/push-pull to ``tolerance`` (all bounces). Each later
pass re-checks every link with the new radiosities (indirect light now exists), refines those
whose error bound grew beyond ``eps_max`` and solves again from the previous answer. Before the
final solve the links are scaled so that each patch sends out what ray-traced openness says it
can (:mod:`.energy`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..config import SolverConfig, quality_factor, quality_level
from ..errors import ConfigError
from ..limits import Budget
from ..prepare import Prepared
from ..prepare.directions import DIRS
from ..radiometry import LUMINANCE
from ..prepare.hierarchy import CLUSTER, ELEMENT
from .energy import normalise, trace_targets
from .exposure import estimate_display_white
from .gather import PUSH, gather, push_pull, receiver_balance
from ..prepare.lights import Directional
from .links import VIS_DEFERRED, VIS_PARTIAL
from .refine import Links, Refiner, Thresholds
from .convolution.decide import ConvParams, CutoutBlockers, Decider
from .convolution.textures import ConvTextures
from .solution import Solution
from .krylov import gmres_cycle
from .transport import (NOISY_RAYS, build_transport, cut_by_contact, merge_transports, rays_for_noise, rays_per_leaf,
                        split_for_indirect, sum_bounces)


@dataclass
class ResolvedParameters:
    """The solver's parameters after automatic defaults were filled in (all SI units)."""

    display_white_w_m2: float
    eps_max_w_m2: float
    eps_w_m2: float
    area_min_m2: float
    e_max_m: float
    a_min_m2: float
    t_max_s: float
    convolution: bool
    tolerance: float
    display_white_source: str
    quality: float = 2.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def resolve_parameters(prepared: Prepared, cfg: SolverConfig) -> ResolvedParameters:
    diag = prepared.hierarchy.diagonal_m
    if cfg.display_white is not None:
        white, src = float(cfg.display_white), "config"
    else:
        white, src = estimate_display_white(prepared, seed=cfg.seed), "estimated (2 x mean luminance, Monte Carlo, before refinement)"
    white = max(white, 1e-30)
    f = quality_factor(cfg.quality)          # the one knob (config.QUALITY_PRESETS); medium: f = 1
    return ResolvedParameters(
        display_white_w_m2=white,
        eps_max_w_m2=float(cfg.eps_max) if cfg.eps_max is not None else 0.05 * white / f,
        eps_w_m2=float(cfg.eps) if cfg.eps is not None else 5e-4 * white / f,
        area_min_m2=float(cfg.area_min) if cfg.area_min is not None else (diag / 256.0) ** 2 / f,
        e_max_m=float(cfg.e_max) if cfg.e_max is not None else diag / 50.0 / math.sqrt(f),
        # A lower quality never shrinks the set of convolution receivers (they are the cheap way
        # to a shadow); a higher one admits smaller receivers.
        a_min_m2=float(cfg.a_min) if cfg.a_min is not None else (diag / 10.0) ** 2 / max(f, 1.0),
        t_max_s=float(cfg.t_max) if cfg.t_max is not None else 0.05 * f, convolution=not cfg.no_convolution,
        tolerance=cfg.tolerance, display_white_source=src, quality=quality_level(cfg.quality))


@dataclass
class SolveStats:
    passes: int = 0
    iterations: list[int] = field(default_factory=list)
    residual_rel: float = 0.0
    seconds_refine: float = 0.0
    seconds_iterate: float = 0.0
    seconds_convolution: float = 0.0
    seconds_normalisation: float = 0.0
    normalisation: dict = field(default_factory=dict)
    receiver_balance: dict = field(default_factory=dict)
    rays: int = 0
    seconds_total: float = 0.0
    indirect: dict = field(default_factory=lambda: {"method": "links"})


class _State:
    """Radiosities during the solve: node means ``b`` (n,3), leaf sample fields ``b_samples``
    (n,4,3) and the leaf range below each node."""

    def __init__(self, prepared: Prepared):
        h = prepared.hierarchy
        self.h = h
        n = h.nodes.n
        self.b = np.zeros((n, 3))
        self.b_samples = np.zeros((n, 4, 3))
        self.b_max = np.zeros(n)
        self.b_min = np.zeros(n)

    def grow(self) -> None:
        """Extend the arrays to new nodes; children start from their parent's answer."""
        nd = self.h.nodes
        n = nd.n
        old = len(self.b)
        if n <= old:
            return
        pad = lambda a: np.concatenate([a, np.zeros((n - old,) + a.shape[1:])])  # noqa: E731
        self.b, self.b_samples = pad(self.b), pad(self.b_samples)
        self.b_max, self.b_min = pad(self.b_max), pad(self.b_min)
        new = np.arange(old, n)
        depth = nd.depth[old:n]
        for d in np.unique(depth):  # parents precede children: copy level by level
            ids = new[depth == d]
            par = nd.parent[ids]
            for a in (self.b, self.b_max, self.b_min):
                a[ids] = a[par]
            self.b_samples[ids] = self.b[par][:, None, :]


def _leaf_form_factors(h, links: Links, dirl: Directional, textures: ConvTextures | None):
    """(f_elem, f_clus, f_tex), each (n,): at every leaf the mean form factor of the standard
    links reaching it (its own and its ancestors', through push/pull) from element emitters, of
    those through clusters, and of the convolution links: one sweep with every node's radiosity
    1 and no directional light."""
    nd = h.nodes
    n = nd.n
    order, par, child_index, is_leaf, split_elem = _tables(h)
    ones = np.ones((n, 3))
    cl_row, n_cl = h.cluster_rows()
    irr, irr_a, irr_dir = gather(links.recv, links.emit, links.transfer(), links.shape, links.ew, ones, split_elem,
                                 nd.first_child[:n], np.zeros((1, 3)), nd.kind[:n], links.bins, links.bin_w,
                                 len(DIRS), n, cl_row, n_cl, np.ones((len(links), 3), np.float32))
    out = []
    zero = np.zeros_like(irr)
    for part, part_a, part_dir, g, ga in ((irr, zero, np.zeros_like(irr_dir), 1.0, 0.0), (zero, irr_a, irr_dir, 0.0, 1.0)):
        f = np.zeros((n, 3))
        push_pull(order, par, nd.kind[:n], nd.nverts[:n], nd.normal[:n], child_index, is_leaf, nd.area[:n],
                  nd.sample_w[:n], ones, np.zeros((n, 3)), part, part_a, part_dir, np.zeros((n, 3)), DIRS, PUSH, f,
                  np.zeros((n, 4, 3)), np.zeros(n), np.zeros(n), np.zeros((n, 4, 3)), np.zeros((n, 4, 3)),
                  np.zeros((n_cl, len(DIRS), 3)), np.full(n, g), np.full(n, ga), cl_row)
        out.append(f[:, 0])
    f_tex = np.zeros(n)
    if textures is not None and len(textures):
        dark = replace(dirl, irradiance=np.zeros_like(dirl.irradiance))
        f_tex = textures.leaf_irradiance(ones, dark, n)[:, 0]
    leaf = is_leaf & (nd.kind[:n] != CLUSTER)
    return np.where(leaf, out[0], 0.0), np.where(leaf, out[1], 0.0), np.where(leaf, f_tex, 0.0)


def _tables(h):
    nd = h.nodes
    n = nd.n
    order = np.argsort(nd.depth[:n], kind="stable").astype(np.int64)
    par = nd.parent[:n]
    child_index = np.where(par >= 0, np.arange(n) - nd.first_child[np.maximum(par, 0)], 0)
    is_leaf = nd.n_children[:n] == 0
    split_elem = (nd.n_children[:n] == 4) & (nd.kind[:n] != CLUSTER)
    return order, par, child_index, is_leaf, split_elem


def _balance(h, links: Links, dirl: Directional, textures: ConvTextures | None, stats: "SolveStats") -> None:
    """Set ``links.leaf_gain`` (gather.receiver_balance) and report it."""
    nd = h.nodes
    n = nd.n
    f_elem, f_clus, f_tex = _leaf_form_factors(h, links, dirl, textures)
    gain, gain_a = receiver_balance(f_elem, f_clus, f_tex, nd.rho_max[:n])
    links.leaf_gain, links.leaf_gain_a = gain, gain_a
    leaf = (nd.n_children[:n] == 0) & (nd.kind[:n] != CLUSTER) & (nd.rho_max[:n] > 0)
    a = nd.area[:n][leaf]
    tot = float(a.sum()) or 1.0
    f = f_elem[leaf] + f_clus[leaf] + f_tex[leaf]
    stats.receiver_balance = {
        "leaves": int(leaf.sum()),
        "form_factor_sum_mean": float((a * f).sum() / tot),
        "form_factor_sum_p01_p50_p99": [float(x) for x in np.percentile(f, [1, 50, 99])] if len(f) else [0.0] * 3,
        "form_factor_sum_max": float(f.max()) if len(f) else 0.0,
        "form_factor_sum_through_clusters_mean": float((a * f_clus[leaf]).sum() / tot),
        "area_scaled_down": float(a[(gain[leaf] < 1.0) | (gain_a[leaf] < 1.0)].sum() / tot),
        "area_element_links_scaled": float(a[gain[leaf] < 1.0].sum() / tot),
        "gain_through_clusters_min": float(gain_a[leaf].min()) if len(f) else 1.0,
    }


# Krylov subspace size of the restarted GMRES (each basis vector: one (n,3) float32 array).
GMRES_RESTART = 24
# Sweeps are plain (Jacobi) below this many; a longer solve goes to GMRES.
JACOBI_SWEEPS = 3
GMRES_AREA_WEIGHTED = True


def _iterate(state: _State, links: Links, dirl: Directional, tol_abs: float, max_iter: int,
             textures: ConvTextures | None = None, budget: Budget | None = None) -> tuple[int, float]:
    """Solve for the radiosities with ``links``: at most ``max_iter`` sweeps (gather + push/pull),
    until no leaf's radiosity changes by more than ``tol_abs`` in a sweep. Returns (sweeps, the
    last change).

    A sweep is affine, b' = T b + c, so the answer solves (I - T) b = c. Plain repetition shrinks
    the error by about the mean reflectance per sweep: in a closed white room (0.8-0.9) hundreds
    of sweeps. After JACOBI_SWEEPS the solve goes to restarted GMRES on that system (each Krylov
    step is one sweep; residuals measured with an area-weighted inner product), which needs a
    few tens of sweeps; a cycle ends early once its residual estimate has shrunk enough for the
    tolerance, every restart measures the true change of one sweep for the stopping rule, and
    the last sweep leaves ``state`` exactly as plain sweeps would."""
    nd = state.h.nodes
    n = nd.n
    order, par, child_index, is_leaf, split_elem = _tables(state.h)
    transfer = links.transfer()
    tint = links.tints()
    irr_total = np.zeros((n, 4, 3))
    irr_total_a = np.zeros((n, 4, 3))
    cl_row, n_cl = state.h.cluster_rows()
    dir_total = np.zeros((n_cl, len(DIRS), 3))
    e_dir = dirl.irradiance if len(dirl) else np.zeros((1, 3))
    gain = links.leaf_gain if links.leaf_gain is not None and len(links.leaf_gain) == n else np.ones(n)
    gain_a = links.leaf_gain_a if links.leaf_gain_a is not None and len(links.leaf_gain_a) == n else np.ones(n)
    sweeps = 0

    def sweep(b_in: np.ndarray) -> float:
        """state.b <- T b_in + c; returns the largest leaf change."""
        nonlocal sweeps
        if b_in is not state.b:
            state.b[:] = b_in
        irr, irr_a, irr_dir = gather(links.recv, links.emit, transfer, links.shape, links.ew, state.b,
                                     split_elem, nd.first_child[:n], e_dir, nd.kind[:n], links.bins,
                                     links.bin_w, len(DIRS), n, cl_row, n_cl, tint)
        tex = textures.leaf_irradiance(state.b, dirl, n) if textures else np.zeros((n, 3))
        sweeps += 1
        return float(push_pull(order, par, nd.kind[:n], nd.nverts[:n], nd.normal[:n], child_index, is_leaf,
                               nd.area[:n], nd.sample_w[:n], nd.rho[:n], nd.exitance[:n], irr, irr_a, irr_dir,
                               tex, DIRS, PUSH, state.b, state.b_samples, state.b_max, state.b_min,
                               irr_total, irr_total_a, dir_total, gain, gain_a, cl_row))

    change = np.inf
    while sweeps < min(max_iter, JACOBI_SWEEPS):
        change = sweep(state.b)
        if change <= tol_abs:
            return sweeps, change
        if budget is not None:
            budget.check("solving", len(links), n)
    if sweeps >= max_iter:
        return sweeps, change
    # GMRES on (I - T) b = c, c = T 0 + c.
    if GMRES_AREA_WEIGHTED:
        area = nd.area[:n]
        w = np.sqrt(np.maximum(area, 1e-12 * max(float(area.mean()), 1e-300)))[:, None]   # inner product: area
    else:
        w = np.ones((n, 1))
    x = state.b.copy()
    sweep(np.zeros_like(x))
    c = state.b.copy()

    def apply(v: np.ndarray) -> np.ndarray:             # (I - T) v
        sweep(v)
        return v - (state.b - c)

    while sweeps < max_iter:
        change = sweep(x)                               # r = T x + c - x
        fresh = state.b.copy()
        if change <= tol_abs or sweeps >= max_iter:
            return sweeps, change
        if budget is not None:
            budget.check("solving", len(links), n)
        r = (fresh - x) * w
        beta = float(np.linalg.norm(r))
        if not np.isfinite(beta) or beta == 0.0:
            state.b[:] = fresh
            return sweeps, change
        m = min(GMRES_RESTART, max_iter - sweeps - 1)
        if m < 1:
            state.b[:] = fresh
            return sweeps, change
        # Enough reduction of the (weighted) residual to bring the largest leaf change below
        # the tolerance, if it shrinks in proportion; checked by the true sweep at the restart.
        goal = 0.5 * tol_abs / change
        step, _ = gmres_cycle(lambda v: apply(v / w) * w, r, beta, m, goal, np.float32)
        x = x + step / w
    return sweeps, change


NORMALISATION_ROUNDS = 2


def _normalise(prepared: Prepared, links: Links, textures: ConvTextures, radiosity: np.ndarray,
               seed: int, stats: SolveStats) -> None:
    """Energy normalisation (senders, solve.energy.normalise) and receiver balance, together.

    The receiver balance cuts a leaf's intake where its links' form factors sum past 1; the
    senders whose light lands there must then send more elsewhere, which the normalisation does
    when it knows the cut (the response it reads includes the gains). Two rounds: gains of the
    raw links, normalisation with them, gains of the scaled links, normalisation again; the
    final gains are those of the final scales, so the stability bound holds exactly."""
    h = prepared.hierarchy
    nd = h.nodes
    n = nd.n
    dirl = prepared.directional
    leaf = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] != CLUSTER))[0]
    target, rays = np.ones(n), np.zeros(n)
    target[leaf], rays[leaf], _ = trace_targets(prepared, leaf, seed=seed)
    links.scale, textures.scale, links.leaf_gain, links.leaf_gain_a = None, None, None, None
    for _ in range(NORMALISATION_ROUNDS):
        _balance(h, links, dirl, textures, stats)
        gain = (links.leaf_gain, links.leaf_gain_a)
        links.scale, textures.scale = None, None
        scale, t_scale, info = normalise(h, links, target, textures, radiosity, n_rays=rays, gain=gain)
        links.scale, textures.scale = scale.astype(np.float32), t_scale
    _balance(h, links, dirl, textures, stats)
    stats.normalisation = info | {"openness_rays": int(rays.sum())}


def solve(prepared: Prepared, cfg: SolverConfig, progress=None, budget: Budget | None = None) -> Solution:
    """Run the solver; ``progress(message)`` is called now and then for long bakes; ``budget``
    (default: from ``cfg.time_limit`` / ``cfg.max_memory``, starting now) is checked throughout
    and raises LimitError when crossed.

    The solve subdivides ``prepared.hierarchy`` in place: a second solve on the same
    ``Prepared`` starts from the first one's elements and gives a (slightly) different answer.
    For reproducible results solve each configuration on a fresh ``prepare(scene)`` (as the
    pipeline, the sweep and the benchmarks do)."""
    t_start = time.perf_counter()
    if cfg.indirect == "links" and prepared.sky is not None and len(prepared.sky):
        # Measured on the window room: sky light through links loses 30-75 % of the room's light.
        raise ConfigError("indirect = 'links' does not carry DomeLight (sky) light yet; use the "
                          "default indirect = 'rays'")
    if cfg.indirect == "links" and prepared.rays.alpha is not None:
        # Links send an element's light from its whole area; a cut-out card reflects from its
        # solid texels only (ray transport gets that from rays passing the cut-away ones).
        raise ConfigError("indirect = 'links' does not honour alpha cut-outs as reflectors yet; use "
                          "the default indirect = 'rays'")
    budget = budget or Budget(cfg.time_limit, cfg.max_memory)
    h = prepared.hierarchy
    params = resolve_parameters(prepared, cfg)
    dirl = prepared.directional
    thr = Thresholds(params.eps_max_w_m2, params.eps_w_m2, params.area_min_m2, cfg.shadow_rays)
    decider = None
    if params.convolution:
        decider = Decider(h, dirl, ConvParams(params.e_max_m, params.a_min_m2, params.t_max_s,
                                              cfg.max_sub_blockers, params.display_white_w_m2,
                                              min(1.0, 4.0 * params.eps_max_w_m2 / params.display_white_w_m2),
                                              params.area_min_m2),
                          CutoutBlockers.of(prepared.scene, h.patches, prepared.rays.alpha))
        decider.portals = prepared.portals
    textures = ConvTextures()
    refiner = Refiner(h, prepared.rays, dirl, thr, decider)
    refiner.budget = budget
    stats = SolveStats()
    state = _State(prepared)
    links = Links()
    tol_abs = cfg.tolerance * params.display_white_w_m2
    # Emitters only: one sweep with no links gives B = exitance, pulled up.
    _iterate(state, links, dirl, np.inf, 1)
    root = h.root
    # The tree's self-link, each directional light, and each sky portal (a root of its own).
    portals = prepared.portals.nodes if prepared.portals is not None else np.zeros(0, np.int64)
    fr = np.array([root] + [root] * (len(dirl) + len(portals)), dtype=np.int64)
    fe = np.array([root] + [-1 - j for j in range(len(dirl))] + [int(p) for p in portals], dtype=np.int64)
    fh = np.full(len(fr), VIS_PARTIAL, dtype=np.int8)
    rays_before = prepared.rays.rays_cast

    def normalise_now():
        """Energy normalisation (senders) with the receiver balance."""
        t0 = time.perf_counter()
        if cfg.no_energy_normalisation:
            _balance(h, links, dirl, textures, stats)
        else:
            _normalise(prepared, links, textures, state.b, cfg.seed, stats)
        stats.seconds_normalisation += time.perf_counter() - t0

    if cfg.indirect == "rays":
        # Leaves fine enough for the indirect light before the links are refined, so that the
        # direct light's links are refined onto them too.
        t0 = time.perf_counter()
        split = split_for_indirect(prepared, INDIRECT_SPLIT_ALPHA / math.sqrt(quality_factor(cfg.quality)),
                                   params.area_min_m2, cfg.seed, budget)
        state.grow()
        stats.indirect = {"method": "rays", "split": split, "seconds_split": time.perf_counter() - t0}
    for p in range(cfg.refine_passes):
        t0 = time.perf_counter()
        refiner.set_radiosity(state.b, state.b_max, state.b_min)
        refiner.links_before = len(links)
        if progress:
            refiner.progress = lambda ev, acc, p=p: progress(
                f"pass {p + 1}: refining, {ev:,} pairs evaluated, {len(links) + acc:,} links")
        links = Links.concat([links, *refiner.refine(fr, fe, fh)])
        state.grow()
        stats.seconds_refine += time.perf_counter() - t0
        t0 = time.perf_counter()
        # Existing textures first follow this pass's subdivision (a new link's source may carry
        # them: it is drawn with them), then the new links get their tables.
        textures.rebuild_leaves(h, dirl)
        if refiner.plans:
            if progress:
                progress(f"pass {p + 1}: {len(refiner.plans)} convolution links")
            textures.add(refiner.plans, h, decider.source_of, state.b, dirl)
            refiner.plans = []
            textures.rebuild_leaves(h, dirl)
        stats.seconds_convolution += time.perf_counter() - t0
        if cfg.indirect == "rays":
            # The direct light's links are used as refined: scaling the emitters' links to their
            # ray-traced openness made both interiors 0.5-2 % darker against Mitsuba (white
            # room 12.8 % -> 14.7 % mean error), and one gather needs no contraction bound.
            stats.passes = 1
            break
        # The energy normalisation is done once, for the final links (earlier passes' radiosities
        # only steer refinement: normalising every pass gave the same errors at twice the cost).
        last = p + 1 == cfg.refine_passes
        if last:
            normalise_now()
        else:
            _balance(h, links, dirl, textures, stats)      # stability while refining
        t0 = time.perf_counter()
        budget.check(f"solving (pass {p + 1})", len(links), h.nodes.n)
        if progress:
            progress(f"pass {p + 1}: solving {len(links):,} links on {h.nodes.n:,} nodes")
        # Intermediate passes only steer the next refinement, which a 10x looser tolerance does
        # as well; the last pass (or the one after which nothing needs refining) converges fully.
        its, change = _iterate(state, links, dirl, tol_abs if last else 10 * tol_abs, cfg.max_iterations,
                              textures, budget)
        stats.iterations.append(its)
        stats.seconds_iterate += time.perf_counter() - t0
        stats.passes = p + 1
        if p + 1 == cfg.refine_passes:
            break
        # Re-check links with the new radiosities.
        refiner.set_radiosity(state.b, state.b_max, state.b_min)
        src_b = refiner._source(links.emit)[0]
        relit = (links.vis == VIS_DEFERRED) & (src_b > 0)
        err = refiner.error(links)
        can = refiner.splittable(links.recv) | refiner.splittable(links.emit)
        grown = (links.vis != VIS_DEFERRED) & (err > thr.eps_max) & can
        redo = relit | grown
        if not np.any(redo):
            normalise_now()
            its, change = _iterate(state, links, dirl, tol_abs, cfg.max_iterations, textures, budget)
            stats.iterations.append(its)
            break
        fr, fe = links.recv[redo], links.emit[redo]
        fh = np.where(links.vis[redo] == 2, 2, VIS_PARTIAL).astype(np.int8)
        links = links.take(~redo)
    state.grow()
    texture_source_b = None
    contact_cut = None
    if cfg.indirect == "rays":
        if progress:
            progress(f"indirect light: tracing rays from {int((h.nodes.n_children[:h.nodes.n] == 0).sum()):,} leaves")
        texture_source_b = _rays_indirect(prepared, cfg, params, state, links, textures, stats, budget, progress)
        contact_cut = _contact_cut_leaves(prepared, stats)
    else:
        # Residual: one more sweep measures how far the answer is from a fixed point.
        b_before = state.b.copy()
        _iterate(state, links, dirl, np.inf, 1, textures)
        nd = h.nodes
        leaf = nd.n_children[: nd.n] == 0
        resid = float(np.abs(state.b[leaf] - b_before[leaf]).max()) if np.any(leaf) else 0.0
        stats.residual_rel = resid / params.display_white_w_m2
    stats.rays = prepared.rays.rays_cast - rays_before
    stats.seconds_total = time.perf_counter() - t_start
    return Solution(prepared=prepared, links=links, b=state.b, b_samples=state.b_samples,
                    params=params, stats=stats, refine_stats=refiner.stats,
                    textures=textures, decide_stats=decider.stats if decider else None,
                    texture_source_b=texture_source_b, contact_cut=contact_cut)


def _contact_cut_leaves(prepared, stats) -> np.ndarray:
    """(n_nodes,) bool: reflecting leaf elements that another surface cuts (the refiner's
    leaves included), for the smooth shading (Solution.contact_cut)."""
    t0 = time.perf_counter()
    nd = prepared.hierarchy.nodes
    n = nd.n
    leaves = np.nonzero((nd.n_children[:n] == 0) & (nd.kind[:n] == ELEMENT) & (nd.rho_max[:n] > 0))[0]
    cut = np.zeros(n, dtype=bool)
    cut[leaves] = cut_by_contact(prepared, leaves)
    stats.indirect["contact_cut_leaves"] = int(cut.sum())
    stats.indirect["seconds_contact"] = time.perf_counter() - t0
    return cut


# Leaf width over harmonic mean distance to nearby surfaces above which a leaf is split for the
# indirect light (medium; divided by sqrt(f) per quality step).
INDIRECT_SPLIT_ALPHA = 0.25


def _rays_indirect(prepared: Prepared, cfg: SolverConfig, params: ResolvedParameters, state: _State,
                   links: Links, textures: ConvTextures, stats: SolveStats, budget: Budget,
                   progress=None) -> np.ndarray:
    """Direct light through the links (one gather from the exitance), then every later bounce
    by ray transport (solve.transport); ``state`` gets the sum. Returns what the convolution
    textures carry: the exitance, pulled up the hierarchy."""
    h = prepared.hierarchy
    nd = h.nodes
    n = nd.n
    dirl = prepared.directional
    t0 = time.perf_counter()
    emitted = _State(prepared)
    _iterate(emitted, Links(), dirl, np.inf, 1)                    # B = exitance, pulled up
    state.b[:], state.b_samples[:] = emitted.b, emitted.b_samples
    _iterate(state, links, dirl, np.inf, 1, textures)               # B = E + rho H_direct
    stats.iterations.append(1)
    stats.seconds_iterate += time.perf_counter() - t0
    t0 = time.perf_counter()
    k = rays_per_leaf(int((nd.rho_max[:n] > 0).sum()), quality_factor(cfg.quality), cfg.indirect_rays)
    say = progress or (lambda *a, **kw: None)
    n_leaves = int((nd.n_children[:n] == 0).sum())
    tr = build_transport(prepared, k, cfg.seed, budget, progress=lambda f: say(
        f"indirect light: tracing {k} rays from each of {n_leaves:,} leaves", fraction=f))
    rows = tr.leaves
    reflected = state.b[rows] - nd.exitance[:n][rows]
    rec = rows[tr.receivers]
    noise = tr.first_bounce_noise(reflected @ LUMINANCE, nd.rho[:n][rec] @ LUMINANCE, state.b[rec] @ LUMINANCE,
                                  nd.area[:n][rec])
    target = cfg.indirect_noise / math.sqrt(quality_factor(cfg.quality)) if cfg.indirect_rays is None else 0.0
    first = {"first_bounce_noise": round(noise, 5), "noise_target": round(target, 5), "rays_per_leaf_first": int(k)}
    k_more = rays_for_noise(k, len(tr.receivers), noise, target, quality_factor(cfg.quality))
    first["rays_why"] = _rays_why(noise, target, k, k_more, NOISY_RAYS * quality_factor(cfg.quality),
                                  "indirect_rays" if cfg.indirect_rays else "indirect_noise 0")
    if k_more > k:
        # The first set is kept: the decision is one number for the whole scene, so its rays
        # stay an unbiased part of the estimate.
        more = build_transport(prepared, k_more - k, cfg.seed, budget, stream=1, progress=lambda f: say(
            f"indirect light: noisy at {k} rays, tracing {k_more - k} more from each of {n_leaves:,} leaves",
            fraction=f))
        tr = merge_transports(tr, more)
    res = sum_bounces(tr, nd.rho[:n][rows], reflected, cfg.tolerance * params.display_white_w_m2,
                      cfg.max_bounces, budget, progress=lambda b, f: say(
                          f"indirect light: bounce {b + 1}", fraction=f), area_leaf=nd.area[:n][rows])
    add = np.zeros((n, 3))
    add[rows] = res.b_leaf
    state.b_samples[rows] += res.b_leaf[:, None, :]
    # Every node's mean is its leaves' area-weighted mean: pull the indirect light up.
    area = nd.area[:n]
    power = add * area[:, None]
    depth, parent = nd.depth[:n], nd.parent[:n]
    for d in range(int(depth.max()) if n else 0, 0, -1):
        ids = np.nonzero(depth == d)[0]
        np.add.at(power, parent[ids], power[ids])
    inner = nd.n_children[:n] > 0
    add[inner] = power[inner] / np.maximum(area[inner], 1e-300)[:, None]
    state.b += add
    stats.residual_rel = res.residual_w_m2 / params.display_white_w_m2
    stats.indirect = {
        "method": "rays", "rays_per_leaf": int(tr.rays_per_leaf), "receivers": int(len(tr.receivers)),
        "rays": int(tr.rays_cast), "rays_landing": int(len(tr.hit_leaf)),
        "bounces": int(res.bounces), "max_bounces": int(cfg.max_bounces), "krylov_steps": int(res.krylov_steps),
        "local_steps": int(res.local_steps), "trapped_leaves": int(res.trapped_leaves),
        "trapped_area_m2": float(res.trapped_area_m2),
        "residual_rel": float(stats.residual_rel), "converged": bool(res.converged), "trapped": bool(res.trapped),
        "decay_per_bounce": round(float(res.decay), 5), "bytes": int(tr.nbytes), **first,
        **stats.indirect,
        "seconds_tracing": float(tr.seconds), "seconds_bounces": float(res.seconds)}
    stats.seconds_iterate += time.perf_counter() - t0
    return emitted.b


def _rays_why(noise: float, target: float, k: int, k_more: int, budget_rays: float, off_by: str) -> str:
    """The report's line on the indirect rays per leaf: what the first set's noise measured and
    what was done about it."""
    if target <= 0:
        return f"first bounce noise {noise:.3f}; rays as given ({off_by})"
    if noise <= target:
        return f"first bounce noise {noise:.3f}, within {target:.3f}"
    if k_more > k:
        return f"first bounce noise {noise:.3f} over {target:.3f}: {k_more - k} more rays per leaf"
    return (f"first bounce noise {noise:.3f} over {target:.3f}, but the budget of {budget_rays:.3g} "
            f"rays leaves no room for twice {k}")


def direct_light(sol: Solution) -> Solution:
    """The solution's direct light alone, B = E + rho H_direct: one gather of its final links and
    textures with only the emitters' exitance (what its shadows are made of). Shares the
    hierarchy, links and textures with ``sol``; used by the shadow benchmark to tell the
    shadows' error from the indirect light's."""
    state = _State(sol.prepared)
    dirl = sol.prepared.directional
    _iterate(state, Links(), dirl, np.inf, 1)                       # B = exitance, pulled up
    _iterate(state, sol.links, dirl, np.inf, 1, sol.textures)
    return replace(sol, b=state.b, b_samples=state.b_samples, _corner=None)
