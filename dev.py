#!/usr/bin/env python3
"""Set-up and entry point for a fresh checkout: needs nothing but Python >= 3.11.

    python3 dev.py bake [SCENE] [texvis-bake bake options...]   # default: the bundled Cornell box
    python3 dev.py test [pytest options...]                      # the whole test suite
    python3 dev.py bench [solve|...]                             # benchmarks (not timed tests)
    python3 dev.py run ARGS...                                   # any texvis-bake command

On first use (or when pyproject.toml changed) it creates ./.venv, installs the package with its
test extras into it and runs ``texvis-bake warmup`` (compiles the numba kernels a bake needs, about
1.5 minutes on two cores, so that the first bake starts warm); later calls reuse it.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".texvis-installed"
DEFAULT_SCENE = ROOT / "samples" / "cornell_box.usda"


def _venv_python() -> Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _quiet(cmd: list[str]) -> None:
    """Run an installer step, showing its output only when it fails (pip passes the build
    backend's informational notices through even with --quiet)."""
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.stderr.write(done.stdout + done.stderr)
        sys.exit(f"[dev] failed: {' '.join(cmd)}")


def _ensure_env() -> Path:
    if sys.version_info < (3, 11):
        sys.exit(f"texvis-bake needs Python >= 3.11, this is {sys.version.split()[0]}")
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == want and _venv_python().exists():
        return _venv_python()
    if not _venv_python().exists():
        print(f"[dev] creating virtual environment in {VENV}", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    py = str(_venv_python())
    print("[dev] installing texvis-bake and its dependencies (first use only)", file=sys.stderr)
    _quiet([py, "-m", "pip", "install", "--quiet", "--upgrade", "pip"])
    _quiet([py, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[test]"])
    print("[dev] compiling the kernels a bake needs (texvis-bake warmup, first use only)", file=sys.stderr)
    if subprocess.call([py, "-m", "texvis_bake", "warmup", "-q"], cwd=ROOT) != 0:
        print("[dev] warning: the warm-up failed; the first bake will compile the kernels itself", file=sys.stderr)
    STAMP.write_text(want)
    return _venv_python()


def main(argv: list[str]) -> int:
    if not argv or argv[0] in {"-h", "--help"}:
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    py = str(_ensure_env())
    env = dict(os.environ)
    if cmd == "bake":
        scene = str(DEFAULT_SCENE)
        if rest and not rest[0].startswith("-"):
            scene, rest = rest[0], rest[1:]
        if "-o" not in rest and "--output" not in rest:
            out_dir = ROOT / "out"
            out_dir.mkdir(exist_ok=True)
            stem = Path(scene).stem
            rest = ["-o", str(out_dir / f"{stem}_baked.usda"),
                    "--report", str(out_dir / f"{stem}_report.json"), "--overwrite", *rest]
        args = [py, "-m", "texvis_bake", "bake", scene, *rest]
    elif cmd == "test":
        args = [py, "-m", "pytest", *rest]
    elif cmd == "bench":
        args = [py, "-m", "texvis_bake", "bench", *(rest or ["solve"])]
    elif cmd == "run":
        args = [py, "-m", "texvis_bake", *rest]
    else:
        print(f"unknown command {cmd!r}; see python3 dev.py --help", file=sys.stderr)
        return 2
    return subprocess.call(args, cwd=ROOT, env=env)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
