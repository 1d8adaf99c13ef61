"""Section ``demo``: culling on the built-in demo scene and ``ies-bake demo`` wall time in new
processes, cold (empty PoCL cache and empty ies_bake program cache: the first run after an
install, which also keeps the built program) and warm (both caches as the cold run left them)."""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

from ..common import Mode, child_env, cli_command, median

NAME = "demo"
TITLE = "demo scene: culling, `ies-bake demo` cold / warm"
KEYS = ("demo",)
TARGETS = {
    "demo_cold_seconds": ("<", 10.0, "`ies-bake demo` wall time, new process, empty PoCL cache"),
    "demo_warm_seconds": ("<", 3.0, "`ies-bake demo` wall time, new process, warm PoCL cache"),
}
SUMMARY_ROWS = [
    ("rays_saved_by_culling", "demo: rays not traced (culled pairs)", ""),
    ("rays_saved_by_culling_fraction", "demo: culled fraction of pairs", ""),
    ("demo_rays_saved_by_exact_culling", "demo: rays proven unoccluded (exact culling)", ""),
    ("demo_cold_seconds", "`ies-bake demo`, cold", " s"),
    ("demo_warm_seconds", "`ies-bake demo`, warm", " s"),
]


def demo_command(out_dir: str) -> list[str]:
    """``ies-bake demo -o OUT`` (see common.cli_command)."""
    return cli_command("demo", "-o", out_dir)


def _demo_run(cache: str, work: Path, tag: str) -> dict:
    out = work / tag
    cmd = demo_command(str(out))
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                          env=child_env(cache, cache + "_programs"), cwd=str(work))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    rep = json.loads((out / "report.json").read_text())
    keep = ("pairs", "pairs_culled", "rays", "inside_rays", "samples", "lights_culled",
            "rays_saved_by_exact_culling", "inside_samples_skipped")
    return {"wall_seconds": wall, "stages": rep["seconds"], "kernel_seconds": rep.get("kernel_seconds", {}),
            **{k: rep[k] for k in keep}}


def bench_demo(mode: Mode) -> dict:
    """``ies-bake demo`` (which builds the demo scene into its output folder and bakes it with the
    demo's settings) in new processes; culling figures from the report.json it writes."""
    cold, warm = [], []
    with tempfile.TemporaryDirectory(prefix="ies_bake_demo_runs_") as work:
        for i in range(mode.demo_repeats):
            cache = os.path.join(work, f"pocl_{i}")
            os.mkdir(cache)
            cold.append(_demo_run(cache, Path(work), f"cold_{i}"))
            warm.append(_demo_run(cache, Path(work), f"warm_{i}"))
    rep = warm[-1]
    if any((r["pairs"], r["pairs_culled"], r["rays"]) != (rep["pairs"], rep["pairs_culled"], rep["rays"])
           for r in cold + warm):
        raise RuntimeError("demo runs did different work: the bake is meant to be deterministic")
    culling = {"pairs": rep["pairs"], "pairs_culled": rep["pairs_culled"], "rays": rep["rays"],
               "culled_fraction": rep["pairs_culled"] / rep["pairs"] if rep["pairs"] else 0.0,
               "lights_culled": rep["lights_culled"], "samples": rep["samples"],
               "rays_saved_by_exact_culling": rep["rays_saved_by_exact_culling"],
               "inside_samples_skipped": rep["inside_samples_skipped"]}
    return {"command": demo_command("OUT"), "culling": culling, "cold": cold, "warm": warm,
            "cold_seconds": median(c["wall_seconds"] for c in cold),
            "warm_seconds": median(c["wall_seconds"] for c in warm)}



def run(mode, ctx) -> dict:
    return {"demo": bench_demo(mode)}


def summary(res: dict) -> dict:
    demo = res["demo"]
    return {
        "rays_saved_by_culling": demo["culling"]["pairs_culled"],
        "rays_saved_by_culling_fraction": demo["culling"]["culled_fraction"],
        "demo_rays_saved_by_exact_culling": demo["culling"]["rays_saved_by_exact_culling"],
        "demo_cold_seconds": demo["cold_seconds"],
        "demo_warm_seconds": demo["warm_seconds"],
    }
