#!/usr/bin/env python
"""Interleaved A/B of one command under two ies_bake checkouts: how this project judges a speed
change on a noisy machine, where two benchmark runs minutes apart differ by more than the change.

    python benchmarks/ab.py --base ../old-checkout [--head .] [-n 12] -- bake room.gltf -o OUT --resolution 1024

Runs ``python -m ies_bake.cli ARGS`` once untimed per side (bytecode, PoCL's and the program cache
filled), then ``n`` times per side alternately (base, head, base, ...), each a fresh process with
``PYTHONPATH`` set to that side's checkout, so that load from elsewhere falls on both alike. Prints
the median and range of wall seconds and of process CPU seconds (user + sys of the child) per side,
and their ratio; ``--json OUT`` also writes every repeat. Make a base checkout with, e.g.,
``git worktree add ../base <commit>``. The command must be the same work for both sides (the same
scene and options); its output folder is overwritten.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _child_env(checkout: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    env.pop("PYTHONDONTWRITEBYTECODE", None)      # an installed package has its bytecode
    return env


class CommandFailed(Exception):
    """The timed command exited non-zero (its last stderr line says why)."""


def run_once(checkout: Path, args: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one ``python -m ies_bake.cli ARGS`` under ``checkout``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "ies_bake.cli", *args], env=_child_env(checkout),
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        why = (done.stderr.strip().splitlines() or [""])[-1]
        raise CommandFailed(f"ies-bake {' '.join(args)} exited {done.returncode} under {checkout}: {why}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def ab(base: Path, head: Path, args: list[str], n: int) -> dict:
    sides = {"base": base, "head": head}
    for checkout in sides.values():          # untimed: bytecode and caches
        run_once(checkout, args)
    runs: dict[str, list] = {k: [] for k in sides}
    for _ in range(n):
        for name, checkout in sides.items():
            runs[name].append(run_once(checkout, args))
    out = {"args": args, "n": n, "load_average_end": list(os.getloadavg())}
    for name, checkout in sides.items():
        wall = [w for w, _ in runs[name]]
        cpu = [c for _, c in runs[name]]
        out[name] = {"checkout": str(checkout), "wall_seconds": wall, "cpu_seconds": cpu,
                     "wall_median": statistics.median(wall), "cpu_median": statistics.median(cpu)}
    out["head_over_base_wall"] = out["head"]["wall_median"] / max(out["base"]["wall_median"], 1e-9)
    out["head_over_base_cpu"] = out["head"]["cpu_median"] / max(out["base"]["cpu_median"], 1e-9)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" not in argv:
        print("usage: ab.py --base DIR [--head DIR] [-n N] [--json OUT] -- ies-bake arguments", file=sys.stderr)
        return 2
    cut = argv.index("--")
    p = argparse.ArgumentParser(prog="ab.py")
    p.add_argument("--base", type=Path, required=True, help="the checkout to compare against")
    p.add_argument("--head", type=Path, default=Path(__file__).resolve().parents[1],
                   help="the checkout under test (default: this one)")
    p.add_argument("-n", type=int, default=12, help="timed processes per side (default 12)")
    p.add_argument("--json", type=Path, help="write every repeat here")
    opts = p.parse_args(argv[:cut])
    for side in (opts.base, opts.head):
        if not (side / "ies_bake" / "__init__.py").is_file():
            print(f"ab.py: {side} is not an ies_bake checkout (no ies_bake/__init__.py)", file=sys.stderr)
            return 2
    try:
        res = ab(opts.base.resolve(), opts.head.resolve(), argv[cut + 1:], max(1, opts.n))
    except CommandFailed as e:
        print(f"ab.py: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ab.py: interrupted", file=sys.stderr)
        return 130
    for name in ("base", "head"):
        r = res[name]
        print(f"{name}: {r['checkout']}\n  wall median {r['wall_median']:.3f} s "
              f"({min(r['wall_seconds']):.3f}-{max(r['wall_seconds']):.3f}), "
              f"CPU median {r['cpu_median']:.3f} s ({min(r['cpu_seconds']):.3f}-{max(r['cpu_seconds']):.3f})")
    print(f"head / base: wall {res['head_over_base_wall']:.3f}x, CPU {res['head_over_base_cpu']:.3f}x "
          f"({res['n']} processes a side, load average at the end {res['load_average_end'][0]:.2f})")
    if opts.json:
        opts.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
