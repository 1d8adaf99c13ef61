#!/usr/bin/env python
"""Interleaved A/B of one command under two ies_bake checkouts: how this project judges a speed
change on a noisy machine, where two benchmark runs minutes apart differ by more than the change.

    python benchmarks/ab.py --base ../old-checkout [--head .] [-n 12] [--gap 3] -- bake room.gltf -o OUT --resolution 1024

Runs ``python -m ies_bake.cli ARGS`` once untimed per side (bytecode, PoCL's and the program cache
filled), then ``n`` times per side alternately (base, head, base, ...), each a fresh process with
``PYTHONPATH`` set to that side's checkout, so that load from elsewhere falls on both alike. Prints
the median and range of wall seconds and of process CPU seconds (user + sys of the child) per side,
and their ratio; ``--json OUT`` also writes every repeat. Make a base checkout with, e.g.,
``git worktree add ../base <commit>``. The command must be the same work for both sides (the same
scene and options); its output folder is overwritten.

``--gap SECONDS`` idles that long before each timed process. On the benchmark VM (a guest with free
page reporting) a process started right after another reuses the memory the last one freed, and
one started after a pause faults it in from the host again: the room's bake with numpy's arrays on
huge pages took 1.17 s back to back and 1.67 s with 3 s between runs (1.15 / 1.23 s without the
huge pages). A user's single run is the second kind; ``--gap 3`` measures it.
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
    # cold bakes, each computing its whole geometry pass (export IES_BAKE_GEOMETRY_CACHE=1 to
    # time re-bakes that take it from ies_bake.reuse's disk cache instead)
    env.setdefault("IES_BAKE_GEOMETRY_CACHE", "0")
    env.pop("PYTHONDONTWRITEBYTECODE", None)      # an installed package has its bytecode
    return env


#: The child's start: ``python -m`` (and ``-c``) would put the working folder first on sys.path,
#: so an A/B run from inside a checkout imported that checkout's ies_bake on *both* sides, whatever
#: PYTHONPATH said. The first entry is dropped before anything is imported, leaving PYTHONPATH's
#: checkout first; then the CLI runs as ``python -m ies_bake.cli`` would.
CHILD = "import sys, runpy; sys.path.pop(0); runpy.run_module('ies_bake.cli', run_name='__main__', alter_sys=True)"
#: The same start, printing where ies_bake was imported from (checked once per side).
PROBE = "import sys; sys.path.pop(0); import ies_bake; print(ies_bake.__file__)"


#: The longest --gap: a free page report comes ~2 s after memory is freed, so minutes are plenty.
MAX_GAP_S = 600.0


class CommandFailed(Exception):
    """The timed command exited non-zero (its last stderr line says why)."""


def check_side(checkout: Path) -> None:
    """Raise CommandFailed unless a child started as the timed ones are imports ies_bake from
    ``checkout`` (not an installed copy, nor the working folder's)."""
    done = subprocess.run([sys.executable, "-c", PROBE], env=_child_env(checkout), capture_output=True, text=True)
    where = Path(done.stdout.strip()).resolve() if done.returncode == 0 else None
    if where is None or where.parent.parent != checkout.resolve():
        why = done.stdout.strip() or (done.stderr.strip().splitlines() or ["?"])[-1]
        raise CommandFailed(f"a child for {checkout} imports ies_bake from {why}, not from that checkout")


def run_once(checkout: Path, args: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one ``python -m ies_bake.cli ARGS`` under ``checkout``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CHILD, *args], env=_child_env(checkout),
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        why = (done.stderr.strip().splitlines() or [""])[-1]
        raise CommandFailed(f"ies-bake {' '.join(args)} exited {done.returncode} under {checkout}: {why}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def ab(base: Path, head: Path, args: list[str], n: int, gap: float = 0.0, sleep=time.sleep) -> dict:
    """Every repeat of both sides; ``gap`` seconds of idle before each timed process (``sleep``
    does the waiting)."""
    sides = {"base": base, "head": head}
    for checkout in sides.values():          # untimed: the right package, bytecode and caches
        check_side(checkout)
        run_once(checkout, args)
    runs: dict[str, list] = {k: [] for k in sides}
    for _ in range(n):
        for name, checkout in sides.items():
            if gap > 0:
                sleep(gap)
            runs[name].append(run_once(checkout, args))
    out = {"args": args, "n": n, "gap_seconds": gap, "load_average_end": list(os.getloadavg())}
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
        print("usage: ab.py --base DIR [--head DIR] [-n N] [--gap SECONDS] [--json OUT] -- ies-bake arguments", file=sys.stderr)
        return 2
    cut = argv.index("--")
    p = argparse.ArgumentParser(prog="ab.py")
    p.add_argument("--base", type=Path, required=True, help="the checkout to compare against")
    p.add_argument("--head", type=Path, default=Path(__file__).resolve().parents[1],
                   help="the checkout under test (default: this one)")
    p.add_argument("-n", type=int, default=12, help="timed processes per side (default 12)")
    p.add_argument("--gap", type=float, default=0.0, metavar="SECONDS",
                   help="idle seconds before each timed process (default 0): 3 lets a VM with free page "
                        "reporting hand the last process's memory back first, as before a user's single run")
    p.add_argument("--json", type=Path, help="write every repeat here")
    opts = p.parse_args(argv[:cut])
    if not 0.0 <= opts.gap <= MAX_GAP_S:          # NaN fails both comparisons
        print(f"ab.py: --gap must be between 0 and {MAX_GAP_S:g} seconds, got {opts.gap!r}", file=sys.stderr)
        return 2
    for side in (opts.base, opts.head):
        if not (side / "ies_bake" / "__init__.py").is_file():
            print(f"ab.py: {side} is not an ies_bake checkout (no ies_bake/__init__.py)", file=sys.stderr)
            return 2
    try:
        res = ab(opts.base.resolve(), opts.head.resolve(), argv[cut + 1:], max(1, opts.n), opts.gap)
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
          f"({res['n']} processes a side, {res['gap_seconds']:g} s idle before each, "
          f"load average at the end {res['load_average_end'][0]:.2f})")
    if opts.json:
        opts.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
