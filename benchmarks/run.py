#!/usr/bin/env python
"""ies_bake benchmark harness: the bake against baselines measured in the same run.

    python benchmarks/run.py [--quick | --smoke] [--sections a,b] [--json OUT.json] [--plot OUT.png]
                             [--markdown [OUT.md]] [--threads N]

Sections (``sections/*.py``, registered in ``sections/__init__.py``; benchmarks/README.md says what
each number means):

- shadow   -- the shadow stage against raw Embree on the exact rays the bake traced, the
              buried-sample test likewise (inside), the whole bake's rates (end_to_end);
- kernel   -- the OpenCL contribution kernel vs its numpy twin; kernel build cold, with PoCL's cache,
              and from ies_bake's program binary cache, each in a new process (build);
- demo     -- culling on the built-in demo scene, ``ies-bake demo`` wall time cold and warm;
- scaling  -- lightmap size, light count, triangle count, tile size; one subprocess per point;
- process  -- the 8-light room baked by a whole ``ies-bake bake`` process, and its wall split.

Machines here are noisy shared boxes: ratios against baselines from the same run are the primary
figures; absolute numbers come with the machine named in "provenance". Every timed figure is the
median of repeats after an untimed warm-up.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(REPO) not in sys.path:  # a source checkout: ies_bake need not be installed
    sys.path.insert(0, str(REPO))

PACKAGE = "ies_bake_benchmarks"

if __name__ == "__main__":
    # the in-process sections time the bake under the process settings the CLI gives itself
    # (one BLAS thread, no huge pages for numpy), which must be made before numpy is imported;
    # provenance records them
    from ies_bake.process import tune_cli_process

    tune_cli_process()


def _load_package():
    # This folder as a package under a private name: a bare ``import scenes`` (or a namespace
    # ``benchmarks``) could pick up an unrelated installed module of the same name.
    if PACKAGE in sys.modules:
        return sys.modules[PACKAGE]
    spec = importlib.util.spec_from_file_location(PACKAGE, HERE / "__init__.py",
                                                  submodule_search_locations=[str(HERE)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[PACKAGE] = mod
    spec.loader.exec_module(mod)
    return mod


_load_package()
common = importlib.import_module(f"{PACKAGE}.common")
report = importlib.import_module(f"{PACKAGE}.report")
sections = importlib.import_module(f"{PACKAGE}.sections")
scenes = importlib.import_module(f"{PACKAGE}.scenes")
_embree = importlib.import_module(f"{PACKAGE}.sections.embree")
_kernels = importlib.import_module(f"{PACKAGE}.sections.kernels")
_scaling = importlib.import_module(f"{PACKAGE}.sections.scaling")

# the names callers (tests/test_benchmarks.py, scripts) used when everything lived here
Mode, MODES, SCHEMA_VERSION, STAGES = common.Mode, common.MODES, common.SCHEMA_VERSION, common.STAGES
bake_settings, median, _json_default = common.bake_settings, common.median, common.json_default
SHADOW_STAGES, kernel_inputs = _embree.SHADOW_STAGES, _kernels.kernel_inputs
RSS_LIMIT_MIB = _scaling.RSS_LIMIT_MIB
TARGETS = sections.all_targets()
SUMMARY_ROWS = sections.all_summary_rows()


def run_all(mode, *, threads: int | None = None, names=None, log=print) -> dict:
    """Run the sections named in ``names`` (all when None) in order; the result dict holds
    ``schema_version``, ``provenance``, each section's KEYS, ``sections`` (the names run) and
    ``summary``."""
    from ies_bake import reuse

    chosen = sections.load(names)
    # every figure is of cold bakes (each computes its whole geometry pass), as a user's first
    # bake of a scene: re-bakes that reuse it (ies_bake.reuse) are measured apart, by the shadow
    # section's "rebake" entry
    was = reuse.set_enabled(False)
    try:
        return _run_sections(chosen, mode, threads, log)
    finally:
        reuse.set_enabled(was)


def _run_sections(chosen, mode, threads, log) -> dict:
    t0 = time.perf_counter()
    res = {"schema_version": SCHEMA_VERSION}
    res["provenance"] = common.provenance(mode)
    ctx = SimpleNamespace(threads=threads or common.core_count(), log=log, results=res)
    for i, sec in enumerate(chosen, 1):
        log(f"[{i}/{len(chosen)}] {sec.TITLE} ({mode.name})")
        out = sec.run(mode, ctx)
        missing = set(sec.KEYS) - set(out)
        if missing:
            raise RuntimeError(f"section {sec.NAME} returned no {sorted(missing)}")
        res.update(out)
    res["sections"] = [sec.NAME for sec in chosen]
    res["provenance"]["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    res["provenance"]["harness_seconds"] = time.perf_counter() - t0
    res["summary"] = report.summarise(res, chosen)
    return res


def _probes() -> dict:
    out = {}
    for sec in sections.load():
        out.update(getattr(sec, "PROBES", {}))
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description="ies_bake benchmarks (see benchmarks/README.md)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a subset of sizes (a few minutes on 2 cores)")
    size.add_argument("--smoke", action="store_true", help="tiniest sizes, 1 repeat (for the test suite)")
    p.add_argument("--sections", metavar="A,B",
                   help="run only these sections, in their usual order (" +
                        ", ".join(n for n, _ in sections.SECTIONS) + "; default all)")
    p.add_argument("--json", metavar="OUT.json", help="write every figure with provenance as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write the scaling curves and summary as a PNG")
    p.add_argument("--markdown", nargs="?", const="-", metavar="OUT.md",
                   help="print (or write to OUT.md) a Markdown table for the README")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="threads for the bake's Embree tracing and the raw ceiling (default: every core)")
    p.add_argument("--point", help=argparse.SUPPRESS)   # child: one scaling point (JSON spec)
    p.add_argument("--probe", help=argparse.SUPPRESS)   # child: a section's probe (PROBES)
    return p


def main(argv: list[str] | None = None) -> dict | None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.point is not None:
        common.answer(_scaling.run_point(json.loads(args.point)))
        return None
    if args.probe is not None:
        probes = _probes()
        if args.probe not in probes:
            parser.error(f"unknown probe {args.probe!r}")
        common.answer(probes[args.probe]())
        return None
    names = None
    if args.sections:
        names = [n.strip() for n in args.sections.split(",") if n.strip()]
        try:
            sections.load(names)
        except ValueError as exc:
            parser.error(str(exc))
    mode = MODES["smoke" if args.smoke else "quick" if args.quick else "full"]
    res = run_all(mode, threads=args.threads, names=names, log=lambda m: print(m, file=sys.stderr, flush=True))
    chosen = sections.load(names)
    if args.json:
        common.atomic_write(Path(args.json), (json.dumps(res, indent=2, default=_json_default) + "\n").encode())
    if args.plot:
        report.plot(res, args.plot)
    print(report.format_table(res, chosen))
    if args.markdown:
        md = report.format_markdown(res, chosen)
        if args.markdown == "-":
            print()
            print(md)
        else:
            common.atomic_write(Path(args.markdown), (md + "\n").encode())
    return res


if __name__ == "__main__":
    main()
