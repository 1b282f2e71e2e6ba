"""Typed, validated configuration.

Every parameter is a dataclass field whose metadata gives its unit and a docstring; the CLI builds
its options from the same metadata, and pipeline files (TOML) are checked against it: an unknown
section or key is a :class:`ConfigError` naming the file and the key.

Parameters whose default is ``None`` are *automatic*: the solver derives them from the scene (its
size and its display white, see :func:`texvis_bake.solve.solver.resolve_parameters`) so that the
same scene at another scale or brightness gets the same relative result. The resolved values are
written to the report.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_type_hints

from .errors import ConfigError


def param(default: Any, unit: str, doc: str, *, minimum: float | None = None,
          maximum: float | None = None, choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field carrying its unit, docstring and admissible range."""
    return field(default=default, metadata={"unit": unit, "doc": doc, "min": minimum,
                                            "max": maximum, "choices": choices})


@dataclass(frozen=True)
class LoadOptions:
    """How scene files are interpreted (load stage)."""

    meters_per_unit: float | None = param(
        None, "m", "Scale of file units for formats that do not state it (OBJ). USD uses its "
        "metersPerUnit and glTF is meters; this overrides both when set.", minimum=1e-12)
    double_sided: str = param(
        "auto", "", "Which surfaces receive and reflect light on both sides: 'auto' follows the "
        "file (USD doubleSided, glTF material.doubleSided; OBJ: single-sided), 'always', 'never'.",
        choices=("auto", "always", "never"))
    skip_unsupported_lights: bool = param(
        False, "", "Bake without lights the solver cannot honour (e.g. DomeLight) instead of "
        "refusing the scene; each skipped light is listed in the report.")
    skip_unsupported_prims: bool = param(
        False, "", "Bake without geometry the solver cannot light (curves, points, volumes, NURBS) "
        "instead of refusing the scene; each skipped prim is listed in the report.")
    allow_no_lights: bool = param(
        False, "", "Accept a scene without any light or emissive surface (it bakes black).")
    default_reflectance: float = param(
        0.5, "", "Diffuse reflectance of surfaces with no material and no displayColor.",
        minimum=0.0, maximum=1.0)
    coincident: str = param(
        "merge", "", "Coincident triangles (the same three corners twice): 'merge' keeps the first "
        "(a single-sided triangle with a reversed copy becomes one double-sided triangle, so "
        "light is not absorbed twice); 'keep' keeps every triangle as drawn (the preview).",
        choices=("merge", "keep"))


QUALITY_PRESETS = {"draft": 0.0, "low": 1.0, "medium": 2.0, "high": 3.0, "ultra": 4.0}


def quality_level(text: str) -> float:
    """The quality knob's number: a preset name (draft 0, low 1, medium 2, high 3, ultra 4) or a
    number in [0, 6]."""
    key = str(text).strip().lower()
    if key in QUALITY_PRESETS:
        return QUALITY_PRESETS[key]
    try:
        q = float(key)
    except ValueError:
        raise ConfigError(f"quality: {text!r} is neither a preset ({', '.join(QUALITY_PRESETS)}) "
                          "nor a number") from None
    if not 0.0 <= q <= 6.0:
        raise ConfigError(f"quality: {text!r} must lie in 0..6 (draft 0 ... ultra 4)")
    return q


def quality_factor(text: str) -> float:
    """f = 2^(q - 2): every accuracy threshold is divided by f (medium: 1; each step: x2)."""
    return 2.0 ** (quality_level(text) - 2.0)


@dataclass(frozen=True)
class SolverConfig:
    """Hierarchical radiosity with clustering (solve stage). Units are SI: m, m^2, W/m^2."""

    quality: str = param(
        "medium", "", "One knob for accuracy against time: draft, low, medium, high, ultra or a "
        "number 0..6 (medium = 2). With f = 2^(q-2) it divides eps_max, eps and area_min by f, "
        "a_min by max(f, 1), e_max by sqrt(f), multiplies t_max by f and the lightmap's automatic "
        "side by sqrt(f); any of them given explicitly overrides the knob.")

    eps_max: float | None = param(
        None, "W/m^2", "Largest accepted error bound of one link on the receiver's radiosity "
        "(upper minus lower transferred radiosity). Default: 5% of display white.", minimum=0.0)
    eps: float | None = param(
        None, "W/m^2", "A link whose largest possible transfer is below this is accepted without "
        "refinement (energy too small to matter). Default: 0.05% of display white.", minimum=0.0)
    area_min: float | None = param(
        None, "m^2", "Elements are not split below this area. Default: (scene diagonal/256)^2.",
        minimum=0.0)
    e_max: float | None = param(
        None, "m", "Convolution links: largest accepted error of the penumbra width their masks "
        "draw (seed E_max); more blocker planes are used until it is met. Default: scene "
        "diagonal / 50.", minimum=0.0)
    a_min: float | None = param(
        None, "m^2", "Smallest receiver of a convolution link (seed A_min). Default: "
        "(scene diagonal / 10)^2.", minimum=0.0)
    t_max: float | None = param(
        None, "s", "Largest predicted FFT time C (2 + 2N) n^2 log2(n)^2 of one convolution link "
        "(seed t_max); C is measured once per machine. Default: 0.05 s.", minimum=0.0)
    max_sub_blockers: int = param(
        16, "", "Most blocker planes of one convolution link (each one more image and its FFTs).",
        minimum=1, maximum=64)
    no_convolution: bool = param(
        False, "", "Plain hierarchical radiosity: shadows only from refined standard links "
        "(the seed's Fig. 14 comparison).")
    no_energy_normalisation: bool = param(
        False, "", "With indirect = 'links': keep the links' transfers as estimated instead of scaling them so that each "
        "patch sends out the fraction of its light that ray-traced hemisphere samples (16 per "
        "leaf element, 256 per emitting one) say reaches a surface, where the two differ by "
        "more than the samples' noise (closed scenes then balance energy within 1%).")
    indirect: str = param(
        "rays", "", "How light travels after its first reflection: 'links' through the "
        "hierarchy's links like the direct light (the seed's method; cluster links carry it "
        "between distant groups), 'rays' by a fixed set of rays cast from every leaf element "
        "(solve.transport: needs no energy normalisation, refines links only for the direct "
        "light; scenes with a DomeLight need 'rays').", choices=("links", "rays"))
    indirect_rays: int | None = param(
        None, "", "With indirect = 'rays': rays per leaf element (rounded up to a square). "
        "Default: about 4.2 million x f in all, between 64 f (at least 16) and 1024 per leaf.",
        minimum=1, maximum=65536)
    indirect_noise: float = param(
        0.1, "", "With indirect = 'rays' and indirect_rays automatic: when the first bounce the rays "
        "carry is noisier than this (area-weighted mean relative standard error at the leaves, by "
        "their own rays; at medium, / sqrt(f) at other qualities), the rays are cast again, "
        "(noise / this)^2 times as many, at most 16.8 million x f in all and 1024 per leaf (a room "
        "lit by a sunlit patch: 0.38 at 64 rays). 0 turns it off.", minimum=0.0, maximum=1.0)
    sky_sources: int = param(
        0, "", "Distant sources each DomeLight is split into (cones over the sphere of "
        "directions, prepare.sky). 0: automatic, about 64 sqrt(f), finer where the map varies, "
        "and a sun in the map as its own small source.", minimum=0, maximum=4096)
    max_bounces: int = param(
        64, "", "With indirect = 'rays': most applications of the ray transport after the first "
        "reflection: plain bounces, then GMRES steps that sum the rest of the series to the "
        "tolerance. Light that does not decay (a closed reflectance-1 enclosure) is summed plainly "
        "this far, the reference path tracers' depth.", minimum=1)
    tolerance: float = param(
        1e-4, "", "Iterations stop when the largest change of any element's radiosity, relative "
        "to display white, is below this.", minimum=0.0)
    max_iterations: int = param(500, "", "Upper bound on gather/push-pull iterations per pass.",
                                minimum=1)
    refine_passes: int = param(
        4, "", "Refine/solve passes: after each solve the links are re-checked with the new "
        "radiosities (indirect light) and refined where their error grew.", minimum=1)
    shadow_rays: int = param(4, "", "Visibility rays per link not proven visible by shaft "
                             "culling (receiver samples paired with emitter samples).",
                             minimum=1, maximum=16)
    display_white: float | None = param(
        None, "W/m^2", "Radiosity shown as white (1.0) in previews and used to normalise the "
        "error thresholds. Default: twice the mean luminance of non-emitting surfaces, estimated "
        "by a short Monte Carlo pass before refinement.", minimum=0.0)
    seed: int = param(1, "", "Seed of every random choice (results are deterministic).")
    threads: int = param(0, "", "Threads for ray casting; 0 = all cores.", minimum=0)
    time_limit: float | None = param(
        None, "s", "Stop the bake with an error once it has run this long (checked at every "
        "refinement batch, solver pass and stage). Default: no limit.", minimum=0.0)
    max_memory: float | None = param(
        None, "MiB", "Stop the bake with an error before its resident memory, or the memory its "
        "element and link counts predict, exceeds this. Default: 85% of the machine's memory.",
        minimum=1.0)

    def __post_init__(self):
        quality_level(self.quality)          # refuse a bad knob value at once


@dataclass(frozen=True)
class LightmapOptions:
    """The lightmap atlas (bake stage)."""

    lightmap: str = param(
        "", "", "Write the lightmap here (.exr, linear float irradiance W/m^2) and an 8-bit sRGB "
        "PNG beside it. Default: OUT_lightmap.exr beside a .usda/.usdc/.gltf output; only inside "
        "a .usdz or .glb. See docs/pipelines.md for the encoding.")
    texels_per_m: float | None = param(
        None, "1/m", "Lightmap texel density. Default: about a 1024^2 atlas for the scene's "
        "receiving area; lowered when the charts would not fit atlas_max_size.", minimum=1e-9)
    atlas_max_size: int = param(4096, "", "Largest atlas side in texels.", minimum=16, maximum=16384)
    min_texels_across: float = param(
        4.0, "texels", "Texels across the narrowest object: an object narrower than this at the "
        "base density (a baluster, handle or pipe; its width is the middle extent of its surface's "
        "second moments) gets a higher density, up to 4096 texels and 256x per object. With the "
        "automatic density the base density is lowered to pay for them (the atlas keeps its texel "
        "count, at most half of it for raised objects). Objects left under it are listed in the "
        "report and warned of. 0 turns it off.", minimum=0.0, maximum=64.0)
    padding: int = param(2, "", "Texels between charts (filled by dilation).", minimum=1, maximum=16)
    final_gather: bool = param(
        True, "", "Recompute each texel's direct light at its own point from the solver's links "
        "(exact form factor to each emitter element, the texel's own shadow rays where a link is "
        "partly visible) instead of reading the solution's smooth field: shadow edges, penumbrae "
        "and lamps near walls at texel resolution. With indirect = 'rays' only.")
    gather_rays: int | None = param(
        None, "", "Final gather: shadow rays per texel, shared by its partly visible emitters in "
        "proportion to their light times the refiner's visibility: a quarter first (at least 8), the rest "
        "for texels where another texel of their neighbourhood saw a penumbra; each emitter's visibility "
        "is pooled with the neighbourhood's as far as its texels look alike. Default: 32 x f (quality "
        "knob), 8..1024.",
        minimum=1, maximum=1024)
    reuse_uv: bool = param(
        False, "", "Use the input's second UV set (USD primvars:st1, glTF TEXCOORD_1) as the lightmap "
        "layout instead of unwrapping with xatlas (it must lie in [0,1] without overlaps).")
    unlit: bool = param(
        False, "", "glTF: KHR_materials_unlit materials with the radiosity baked into the base colour "
        "(for viewers without MOZ_lightmap support) instead of base colour x lightmap.")
    vertex_colors: bool = param(
        False, "", "USD: write the solver's element mesh with per-vertex radiosity (displayColor) "
        "instead of the lightmapped asset.")


@dataclass(frozen=True)
class BakeJob:
    """One bake in a pipeline file: ``[bake]`` plus the ``[load]`` and ``[solver]`` sections."""

    scene: str = param("", "", "Input scene (.usd/.usda/.usdc/.usdz, .gltf/.glb, .obj).")
    output: str = param("", "", "Output file; its suffix picks the format.")
    report: str = param("", "", "Report JSON path ('' for none).")
    overwrite: bool = param(False, "", "Replace existing outputs.")
    load: LoadOptions = field(default_factory=LoadOptions)
    solver: SolverConfig = field(default_factory=SolverConfig)
    atlas: LightmapOptions = field(default_factory=LightmapOptions)


def _check_value(owner: str, f: dataclasses.Field, value: Any, typ: Any) -> Any:
    """Coerce/validate one value against its field; raise ConfigError naming ``owner``."""
    name = f"{owner}.{f.name}"
    base = typ
    optional = False
    if getattr(typ, "__args__", None) and type(None) in typ.__args__:
        optional = True
        base = next(a for a in typ.__args__ if a is not type(None))
    if value is None or (optional and isinstance(value, str) and value == "auto"):
        if optional:
            return None
        raise ConfigError(f"{name}: a value is required")
    if base is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true/false, got {value!r}")
    elif base is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
    elif base is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{name}: must be finite, got {value!r}")
    elif base is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
    md = f.metadata
    if md.get("choices") and value not in md["choices"]:
        raise ConfigError(f"{name}: must be one of {', '.join(md['choices'])}, got {value!r}")
    if md.get("min") is not None and isinstance(value, (int, float)) and value < md["min"]:
        raise ConfigError(f"{name}: must be >= {md['min']}, got {value!r}")
    if md.get("max") is not None and isinstance(value, (int, float)) and value > md["max"]:
        raise ConfigError(f"{name}: must be <= {md['max']}, got {value!r}")
    return value


def build(cls: type, values: dict[str, Any], owner: str) -> Any:
    """Build dataclass ``cls`` from a mapping; unknown keys are an error naming ``owner``."""
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{owner}: unknown key {key!r} (known: {', '.join(sorted(known))})")
    kwargs = {}
    for key, value in values.items():
        f = known[key]
        if dataclasses.is_dataclass(hints[key]):
            if not isinstance(value, dict):
                raise ConfigError(f"{owner}.{key}: expected a table")
            kwargs[key] = build(hints[key], value, f"{owner}.{key}")
        else:
            kwargs[key] = _check_value(owner, f, value, hints[key])
    return cls(**kwargs)


def with_overrides(obj: Any, values: dict[str, Any], owner: str) -> Any:
    """A copy of dataclass ``obj`` with ``values`` validated and replaced."""
    current = {f.name: getattr(obj, f.name) for f in fields(obj)}
    current.update(values)
    hints = get_type_hints(type(obj))
    known = {f.name: f for f in fields(obj)}
    for key in values:
        if key not in known:
            raise ConfigError(f"{owner}: unknown key {key!r}")
    checked = {k: (v if dataclasses.is_dataclass(hints[k]) else _check_value(owner, known[k], v, hints[k]))
               for k, v in current.items()}
    return type(obj)(**checked)


def load_pipeline(path: str | Path) -> list[BakeJob]:
    """Read a pipeline file: a ``[bake]`` job, or ``[[jobs]]`` tables each shaped like one.

    Relative paths in a job are relative to the pipeline file.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: pipeline file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    tables = data.pop("jobs", None)
    if tables is None:
        tables = [data]
    elif data:
        raise ConfigError(f"{path}: unknown top-level key {next(iter(data))!r} beside [[jobs]]")
    jobs = []
    for i, table in enumerate(tables):
        owner = f"{path}" if len(tables) == 1 else f"{path}: jobs[{i}]"
        table = dict(table)
        bake = table.pop("bake", {})
        lightmap = {k: bake.pop(k) for k in [f.name for f in fields(LightmapOptions)] if k in bake}
        merged = {**bake, **{k: table.pop(k) for k in ("load", "solver") if k in table}}
        if table:
            raise ConfigError(f"{owner}: unknown section {next(iter(table))!r} "
                              "(known: bake, load, solver)")
        job = build(BakeJob, merged, owner)
        job = dataclasses.replace(job, atlas=build(LightmapOptions, lightmap, f"{owner} [bake]"))
        resolve = lambda p: str((path.parent / p).resolve()) if p else p  # noqa: E731
        jobs.append(dataclasses.replace(job, scene=resolve(job.scene), output=resolve(job.output),
                                        report=resolve(job.report),
                                        atlas=dataclasses.replace(job.atlas, lightmap=resolve(job.atlas.lightmap))))
    return jobs


def describe(cls: type) -> list[tuple[str, str, str, Any]]:
    """(name, unit, doc, default) of each parameter of ``cls``: for --help and docs/pipelines.md."""
    return [(f.name, f.metadata.get("unit", ""), f.metadata.get("doc", ""), f.default)
            for f in fields(cls) if "doc" in f.metadata]
