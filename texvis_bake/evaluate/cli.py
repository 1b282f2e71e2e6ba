"""The ``sweep`` command: argument checks, the runs, the files, the optional Mitsuba check."""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import ConfigError


def run_sweep_command(args) -> int:
    from ..config import quality_level
    from .sweep import run_sweep, write_sweep

    qualities = [q.strip() for q in args.qualities.split(",") if q.strip()]
    if not qualities:
        raise ConfigError("--qualities: give at least one quality")
    for q in qualities:
        quality_level(q)
    refs = {r.strip() for r in args.reference.split(",") if r.strip()}
    if not refs <= {"mc", "mitsuba"} or "mc" not in refs:
        raise ConfigError(f"--reference {args.reference!r}: 'mc' or 'mc,mitsuba'")
    methods = {"convolution": "convolution", "plain": "plain HR"}
    chosen = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not chosen or any(m not in methods for m in chosen):
        raise ConfigError(f"--methods {args.methods!r}: convolution, plain or both")
    if args.points < 10 or args.reference_samples < 1:
        raise ConfigError("--points must be >= 10 and --reference-samples >= 1")
    out = Path(args.output)
    if not args.overwrite:
        for name in ("sweep.csv", "sweep.md", "sweep.png"):
            if (out / name).exists():
                raise ConfigError(f"{out / name}: exists (pass --overwrite to replace it)")
    if "mitsuba" in refs:
        from .mitsuba import available

        why = available()
        if why:
            raise ConfigError(f"--reference mitsuba: {why} (pip install 'texvis-bake[mitsuba]')")
    result = run_sweep(args.scene, qualities, methods=[methods[m] for m in chosen], points=args.points,
                       reference_samples=args.reference_samples)
    if "mitsuba" in refs:
        result["mitsuba"] = mitsuba_check(args.scene, out)
    files = write_sweep(result, out, overwrite=args.overwrite)
    if "mitsuba" in refs:
        with open(out / "sweep.md", "a") as f:
            f.write(mitsuba_markdown(result["mitsuba"]))
        (out / "mitsuba.json").write_text(json.dumps(result["mitsuba"], indent=1))
    print(f"sweep of {args.scene}: {len(result['rows'])} runs -> " + ", ".join(str(f) for f in files))
    return 0


def mitsuba_check(scene: str, out: Path) -> dict:
    """Bake ``scene`` at the medium quality to ``out/medium.usdc`` and compare it with Mitsuba."""
    from ..config import BakeJob
    from ..pipeline import run_bake
    from .mitsuba import compare

    out.mkdir(parents=True, exist_ok=True)
    baked = out / "medium.usdc"
    run_bake(BakeJob(scene=str(scene), output=str(baked), overwrite=True))
    return compare(scene, baked, out / "mitsuba")


def mitsuba_markdown(m: dict) -> str:
    return (f"\nMitsuba 3 ({m['variant']}, {m['spp']} spp, {m['size'][0]}x{m['size'][1]}, "
            f"{m['block']}x{m['block']} blocks, camera {m['camera']}) against the preview of the medium bake: "
            f"mean relative error {100 * m['mean_relative_error']:.1f} % (median "
            f"{100 * m['median_relative_error']:.1f} %, relative mean absolute error "
            f"{100 * m['relative_mean_abs_error']:.1f} %) over {m['lit_blocks']} lit blocks; images in `mitsuba/`.\n")
