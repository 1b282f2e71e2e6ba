"""Command line: ``texvis-bake bake SCENE -o OUT [--report R.json]`` and ``texvis-bake bench``.

Only this module maps errors to exit codes: 0 success, 2 a TexvisError (one line on stderr, no
traceback), 130 interrupted.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import get_type_hints

from .config import BakeJob, LightmapOptions, LoadOptions, SolverConfig, describe, load_pipeline, with_overrides
from .errors import TexvisError


def _add_params(parser: argparse.ArgumentParser, cls: type, group_title: str) -> None:
    group = parser.add_argument_group(group_title)
    hints = get_type_hints(cls)
    for name, unit, doc, default in describe(cls):
        flag = "--" + name.replace("_", "-")
        typ = hints[name]
        base = next((a for a in getattr(typ, "__args__", ()) if a is not type(None)), typ)
        shown = "auto" if default is None else default
        help_text = f"{doc} [{unit}] (default: {shown})" if unit else f"{doc} (default: {shown})"
        help_text = help_text.replace("%", "%%")
        if base is bool:
            # On by default: --NAME / --no-NAME; off by default: a plain switch.
            action = argparse.BooleanOptionalAction if default is True else "store_true"
            group.add_argument(flag, dest=f"{cls.__name__}.{name}", action=action, default=None,
                               help=help_text)
        else:
            group.add_argument(flag, dest=f"{cls.__name__}.{name}", type=base, default=None,
                               metavar=unit.replace("^", "").upper() if unit else ("N" if base is int else "X"),
                               help=help_text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="texvis-bake", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bake", help="bake a scene", description="Bake a scene (USD, glTF or OBJ) with "
                       "hierarchical radiosity and write a new file with per-vertex radiosity.")
    b.add_argument("scene", nargs="?", help="input scene (.usd/.usda/.usdc/.usdz, .gltf/.glb, .obj)")
    b.add_argument("-o", "--output", help="output file; its suffix picks the format (.usda/.usdc/.usdz)")
    b.add_argument("--report", help="write the bake report (JSON) here")
    b.add_argument("--config", help="pipeline file (TOML) with [bake], [load], [solver] sections; "
                   "command-line options override it")
    b.add_argument("--overwrite", action="store_true", default=None, help="replace existing outputs")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress display (--progress none)")
    b.add_argument("--progress", choices=["auto", "line", "plain", "none"], default="auto",
                   help="auto: a self-overwriting line on a terminal, nothing otherwise; line: always that line; "
                   "plain: one line per stage and one every 30 s within a long stage (for logs); none")
    _add_params(b, LoadOptions, "scene loading")
    _add_params(b, SolverConfig, "solver (SI units; 'auto' defaults scale with the scene)")
    _add_params(b, LightmapOptions, "lightmap atlas")
    rn = sub.add_parser("run", help="bake every scene of a batch pipeline file that is not up to date",
                        description="Bake the scenes of a batch pipeline file (scenes = [globs], output = "
                        "\"baked/{stem}.usdc\", shared [bake]/[load]/[solver], [[jobs]] overrides; see "
                        "docs/pipelines.md). A scene whose outputs were made from the same inputs, parameters "
                        "and version is skipped. Exit code 0: nothing failed; 2: an input was bad; 1: a bake failed.")
    rn.add_argument("pipeline", help="the batch pipeline file (TOML)")
    rn.add_argument("--force", action="store_true", help="bake every scene, up to date or not")
    rn.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="bake N scenes at once in local processes, or on N LocalCluster workers with --scheduler local "
                    "(default 1: one at a time, each using every core)")
    rn.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="run on Dask: tcp://HOST:PORT of a running scheduler, or 'local' for a LocalCluster")
    bench = sub.add_parser("bench", help="benchmarks (printed tables, not timed tests)")
    pv = sub.add_parser("preview", help="render a lightmapped USD/glTF output to a PNG (headless OpenGL)")
    pv.add_argument("asset", help="a texvis-bake output (.usda/.usdc/.usdz, .gltf/.glb)")
    pv.add_argument("-o", "--output", required=True, help="the image (.png, 8-bit sRGB)")
    pv.add_argument("--camera", default=None, help="camera name (prim path or its last part); 'auto' frames "
                    "the scene (default: the file's first camera, else auto)")
    pv.add_argument("--exposure", type=float, default=0.0, metavar="EV",
                    help="exposure in stops (display value x 2^EV; 0: display white = 1.0)")
    pv.add_argument("--size", default="512x512", metavar="WxH", help="image size in pixels (default 512x512)")
    pv.add_argument("--overwrite", action="store_true", help="replace an existing image")
    wu = sub.add_parser("warmup", help="compile the kernels a bake needs, ahead of the first bake (run once after "
                   "installing, e.g. in a container image)",
                   description="Bake a small generated room in a temporary folder so that numba compiles and "
                   "caches every kernel a bake uses; later bakes start warm.")
    wu.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    sw = sub.add_parser("sweep", help="bake a scene at several qualities with and without convolution links: "
                        "error against time (CSV, Markdown, plot)")
    sw.add_argument("scene", help="input scene")
    sw.add_argument("-o", "--output", required=True, help="directory for sweep.csv, sweep.md, sweep.png")
    sw.add_argument("--qualities", default="draft,low,medium,high",
                    help="comma-separated presets or numbers (default draft,low,medium,high)")
    sw.add_argument("--reference", default="mc", help="references: 'mc' (the Monte Carlo estimator at surface "
                    "points, cached by scene content) and optionally ',mitsuba' (Mitsuba 3 render of the "
                    "scene against the preview of the medium-quality bake)")
    sw.add_argument("--points", type=int, default=4000, help="reference surface points (default 4000)")
    sw.add_argument("--reference-samples", type=int, default=1024, help="paths per reference point (default 1024)")
    sw.add_argument("--methods", default="convolution,plain", help="convolution, plain or both (default)")
    sw.add_argument("--overwrite", action="store_true", help="replace existing sweep files")
    bench.add_argument("name", choices=["solve", "conv-link", "shadows", "atlas", "scenes", "batch"],
                       help="solve: scaling on generated rooms; conv-link: one 256^2 convolution link; "
                            "shadows: office with/without convolution links against a reference; "
                            "atlas: lightmap atlas + texels + files, cold and cached "
                            "(--sizes in triangles, default 20000,70000); scenes: real scenes, one fresh "
                            "process each, against Mitsuba (default: the shared interiors)")
    bench.add_argument("paths", nargs="*", help="scenes: the scene files (default: ../shared/scenes interiors)")
    bench.add_argument("--quality", default="medium", help="scenes: the quality to bake at (default medium)")
    bench.add_argument("--scaling", action="store_true", help="scenes: also decimated to 25k-200k triangles, "
                       "with the growth exponent")
    bench.add_argument("--mitsuba-spp", type=int, default=1024, help="scenes: Mitsuba samples per pixel")
    bench.add_argument("--no-mitsuba", action="store_true", help="scenes: skip the Mitsuba check")
    bench.add_argument("--daylight", action="store_true", help="scenes: also the daylight interiors (two generated "
                       "rooms lit through windows, the classroom and the white room under a sky)")
    bench.add_argument("--indirect", default="rays", help="scenes: indirect light method(s) to bake with: "
                       "rays, links, or links,rays for both side by side (default rays, the solver's default)")
    bench.add_argument("--final-gather", default="on", help="scenes: the lightmap's final gather of direct light: "
                       "on, off, or on,off to bake each scene both ways side by side")
    bench.add_argument("-o", "--output", default=None, help="scenes: output directory (default out/bench_scenes)")
    bench.add_argument("--sizes", default=None, help="polygon counts (solve; default "
                       "1000,4000,16000,64000), triangle counts (atlas; default 20000,70000) or room polygon counts "
                       "(batch; default 8 from 1000 to 16000)")
    bench.add_argument("--repeat", type=int, default=1, help="runs per size (median reported)")
    return p


def _jobs_from_args(args: argparse.Namespace) -> list[BakeJob]:
    """The jobs to run: a pipeline file's (all of them, in order) or one from the options;
    options given on the command line override every job's value."""
    jobs = load_pipeline(args.config) if args.config else [BakeJob()]
    if len(jobs) > 1 and (args.scene or args.output or args.report):
        raise TexvisError(f"{args.config}: holds {len(jobs)} jobs; a scene, -o or --report on the "
                          "command line would apply to all of them")
    overrides = {"scene": args.scene, "output": args.output, "report": args.report,
                 "overwrite": args.overwrite}
    out = []
    for job in jobs:
        job = dataclasses.replace(job, **{k: v for k, v in overrides.items() if v is not None})
        for cls, field_name in ((LoadOptions, "load"), (SolverConfig, "solver"), (LightmapOptions, "atlas")):
            vals = {k.split(".", 1)[1]: v for k, v in vars(args).items()
                    if k.startswith(cls.__name__ + ".") and v is not None}
            if vals:
                job = dataclasses.replace(job, **{field_name: with_overrides(getattr(job, field_name), vals,
                                                                               f"--{field_name} options")})
        out.append(job)
    return out


def _interrupted(signum, frame):
    """SIGINT/SIGTERM: the bake stops at its next check (every refinement batch, solver
    iteration and stage) and unwinds, removing its temporary outputs. Raising here instead
    could land inside a compiled kernel or numba's compiler, where the exception is lost or
    mangled; a second signal raises at once."""
    from .limits import interrupt_requested, request_interrupt

    if interrupt_requested():
        raise KeyboardInterrupt
    request_interrupt()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupted)
        signal.signal(signal.SIGINT, _interrupted)
    try:
        if args.command == "bake":
            from .pipeline import run_bake
            from .progress import Progress

            for job in _jobs_from_args(args):
                result = run_bake(job, Progress(style="none" if args.quiet else args.progress))
                r = result.report
                h = r["hierarchy"]
                conv = r["effects"]["convolution"]["links"]
                ind = r["solve"].get("indirect", {})
                steps = (f"{ind['rays']:,} indirect rays, {ind['bounces']} bounces" if ind.get("method") == "rays"
                         else f"{r['solve']['iterations']} iterations")
                print(f"baked {r['input']['file']} -> {r['output']}: {h['leaf_elements']:,} elements, "
                      f"{h['links']['total']:,} links ({conv} convolution), {steps}, {r['times_s']['total']:.2f} s")
                for w in r.get("lightmap", {}).get("warnings", []):
                    print(f"texvis-bake: warning: {w}", file=sys.stderr)
            return 0
        if args.command == "run":
            from .batch.run import print_summary, run_batch

            if args.jobs < 1:
                raise TexvisError(f"--jobs {args.jobs}: must be at least 1")
            if args.jobs > 1 and args.scheduler and args.scheduler != "local":
                raise TexvisError("--jobs with --scheduler ADDRESS: the cluster's workers decide (--jobs sets "
                                  "the workers of --scheduler local only)")
            summary = run_batch(args.pipeline, jobs=args.jobs, scheduler=args.scheduler, force=args.force)
            print_summary(summary)
            return summary.exit_code
        if args.command == "warmup":
            import time

            from .warmup import warm_up

            t0 = time.perf_counter()
            info = warm_up(None if args.quiet else (lambda m: print(f"texvis-bake: {m}", file=sys.stderr)))
            print(f"warm-up: {info['kernels_compiled']} kernels compiled or loaded from the cache in "
                  f"{time.perf_counter() - t0:.1f} s")
            return 0
        if args.command == "preview":
            from .preview.render import parse_size, preview_file

            info = preview_file(args.asset, args.output, camera=args.camera, exposure_ev=args.exposure,
                                size=parse_size(args.size), overwrite=args.overwrite)
            print(f"preview {args.asset} -> {args.output}: camera {info['camera']}, "
                  f"{info['size'][0]}x{info['size'][1]}, {info['triangles']:,} triangles")
            return 0
        if args.command == "sweep":
            from .evaluate.cli import run_sweep_command

            return run_sweep_command(args)
        if args.command == "bench":
            if args.name == "conv-link":
                from .bench import shadows

                shadows.print_conv_link(shadows.conv_link(max(args.repeat, 30)))
                return 0
            if args.name == "shadows":
                from .bench import shadows

                for name in ("office", "occluder"):
                    shadows.print_shadows(shadows.shadows(name))
                return 0
            if args.name == "scenes":
                from .bench import scenes

                return scenes.main(args.paths, args.output, args.quality, args.scaling, args.mitsuba_spp,
                                   not args.no_mitsuba, args.indirect, args.final_gather, args.daylight)
            if args.name == "batch":
                from .bench import batch

                return batch.main([int(s) for s in args.sizes.split(",")] if args.sizes else None)
            if args.name == "atlas":
                from .bench import atlas

                return atlas.main([int(s) for s in (args.sizes or "20000,70000").split(",")])
            from .bench import solve_scaling

            return solve_scaling.main([int(s) for s in (args.sizes or "1000,4000,16000,64000").split(",")],
                                      args.repeat)
    except TexvisError as exc:
        print(f"texvis-bake: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("texvis-bake: interrupted", file=sys.stderr)
        return 130
    except SystemError:
        # A second signal that lands inside a compiled kernel surfaces as a SystemError.
        from .limits import interrupt_requested

        if interrupt_requested():
            print("texvis-bake: interrupted", file=sys.stderr)
            return 130
        raise
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
