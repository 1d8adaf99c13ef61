"""``ies-bake``: a thin shell over the API. Each command turns its arguments into one call.

    ies-bake bake SCENE -o OUT [options]     bake lightmaps for a .gltf/.glb scene (or a mesh file
                                             .obj/.ply/.stl/.off/.dae/.3mf with --lights lights.json)
    ies-bake demo [-o OUT]                   build the built-in furnished room and bake it
    ies-bake ies info FILE [--json] [--plot OUT.png]   (IES or EULUMDAT, told apart by content)
    ies-bake ies convert IN OUT              .ldt -> .ies or .ies -> .ldt (format from OUT's suffix)
    ies-bake devices                         list OpenCL devices

Exit status: 0 success, 2 bad input or options (one line on stderr, no traceback), 1 internal error
(traceback only with --debug).
"""
from __future__ import annotations

import argparse
from pathlib import Path
import signal
import sys
import warnings

from . import __version__
from .errors import IesBakeError, printable
from .jsonutil import dumps
from .preflight import check_output_folder
from .process import exit_now, tune_cli_process
from .settings import BakeSettings


#: The demo room bakes at 32 texels per metre (3 cm texels) unless told otherwise: about 0.6 M
#: texels, a second or two on 2 cores.
DEMO_TEXEL_DENSITY = 32.0
#: The demo gathers three bounces of indirect light unless told otherwise.
DEMO_BOUNCES = 3
#: ... with 128 rays a gather point (the demo's many small charts make most texels rim texels,
#: gathered one by one), to stay within a few seconds.
DEMO_INDIRECT_RAYS = 128


def _add_bake_options(p: argparse.ArgumentParser) -> None:
    d = BakeSettings()
    size = p.add_mutually_exclusive_group()
    size.add_argument("--resolution", type=int, metavar="N", help="N x N texels for every lightmap")
    size.add_argument("--texel-density", type=float, metavar="D",
                      help=f"texels per metre (default {d.texel_density:g}; demo: {DEMO_TEXEL_DENSITY:g}); "
                           "size rounded up to a multiple of 4")
    p.add_argument("--min-size", type=int, default=d.min_size, metavar="N", help=f"smallest lightmap side (default {d.min_size})")
    p.add_argument("--max-size", type=int, default=d.max_size, metavar="N", help=f"largest lightmap side (default {d.max_size})")
    p.add_argument("--samples", type=int, default=d.samples, metavar="S",
                   help=f"S x S stratified samples per texel; 1 = texel centre (default {d.samples})")
    p.add_argument("--padding", type=int, default=d.padding, metavar="P", help=f"gutter texels filled by dilation (default {d.padding})")
    p.add_argument("--half", action="store_true", help="write half-float EXR channels (default float32)")
    p.add_argument("--device", default=d.device,
                   help="'auto' (PoCL CPU), 'numpy' (reference), or an OpenCL 'PLATFORM[:DEVICE]' index/name")
    p.add_argument("--tile-size", type=int, default=d.tile_size, metavar="N", help=f"samples per tile; bounds memory (default {d.tile_size})")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="Embree tracing threads (default: all cores)")
    p.add_argument("--no-shadows", action="store_true", help="skip Embree occlusion (unshadowed irradiance)")
    p.add_argument("--inside-rays", type=int, default=d.inside_rays, metavar="N",
                   help=f"rays per sample to detect samples buried in geometry; 0 disables (default {d.inside_rays})")
    p.add_argument("--shadow-bias", type=float, default=None, metavar="M", help="fixed shadow-ray offset in metres (default: each ray's own error bound)")
    p.add_argument("--profile-resolution", type=int, default=d.profile_resolution, metavar="R",
                   help=f"octahedral grid size the IES profiles are resampled to (default {d.profile_resolution})")
    p.add_argument("--default-albedo", type=float, default=d.default_albedo, metavar="A",
                   help=f"grey albedo of primitives without a material (default {d.default_albedo:g})")
    p.add_argument("--albedo", type=float, default=None, metavar="A",
                   help="grey albedo for every surface, overriding the materials (default: the materials)")
    p.add_argument("--bounces", type=int, default=None, metavar="N",
                   help=f"indirect bounces, 0..16 (default {d.bounces}; demo: {DEMO_BOUNCES})")
    p.add_argument("--indirect-rays", type=int, default=None, metavar="K",
                   help=f"rays per gather point, a power of two in 16..4096 (default {d.indirect_rays}; "
                        f"demo: {DEMO_INDIRECT_RAYS})")
    p.add_argument("--indirect-scale", type=int, default=d.indirect_scale, metavar="F",
                   help=f"gather indirect light on a 1/F lightmap per axis, 1..16 (default {d.indirect_scale})")
    p.add_argument("--no-previews", action="store_true", help="do not write PNG previews")
    p.add_argument("--no-viewer", action="store_true", help="do not write the index.html viewer page")
    p.add_argument("--no-report-html", action="store_true", help="do not write report.html")
    p.add_argument("--work-plane", type=float, default=None, metavar="H",
                   help="a horizontal calculation grid at height H m (+Y up) over the scene's X/Z bounds")
    p.add_argument("--grid-border", type=float, default=d.grid_border, metavar="B",
                   help=f"inset of the work plane from the scene's bounds, m (default {d.grid_border:g})")
    p.add_argument("--grid-spacing", type=float, default=d.grid_spacing, metavar="S",
                   help=f"work-plane point spacing, m (default {d.grid_spacing:g}; also grids.json's default)")
    p.add_argument("--grids", default=None, metavar="grids.json", help="named calculation rectangles (see README)")
    p.add_argument("--light-groups", default=None, choices=("extras", "by-profile", "by-node", "none"),
                   help="light groups stored as EXR layers group.<name> for relighting (default: extras.light_group "
                        "of the light nodes when any has one)")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")
    p.add_argument("--max-decoded-mb", type=int, default=d.max_decoded_mb, metavar="MB",
                   help=f"budget of decoded glTF accessor data (default {d.max_decoded_mb} MiB)")
    p.add_argument("--max-triangles", type=int, default=d.max_triangles, metavar="N",
                   help=f"budget of world triangles, all instances together (default {d.max_triangles:,})")
    p.add_argument("--max-lightmap-mb", type=int, default=d.max_lightmap_mb, metavar="MB",
                   help=f"budget of lightmap memory, 32 bytes a texel (default {d.max_lightmap_mb} MiB)")
    _add_ies_limit(p)


def _add_cluster_options(p: argparse.ArgumentParser) -> None:
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="bake on a local Dask cluster of N worker processes (needs ies_bake[distributed])")
    where.add_argument("--scheduler", metavar="ADDR",
                       help="bake on a running Dask cluster: tcp://HOST:PORT or a dask --scheduler-file")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="seconds to reach the scheduler and find a worker before giving up (default 30)")


def _cluster(args):
    """A context giving the Dask client of --workers / --scheduler, or None without them."""
    from contextlib import nullcontext

    from .errors import BakeError

    if args.workers is None and args.scheduler is None:
        return nullcontext(None)
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise BakeError(None, "--workers", f"must be in 1..1024, got {args.workers}")
    if not args.connect_timeout > 0:
        raise BakeError(None, "--connect-timeout", f"must be > 0 seconds, got {args.connect_timeout:g}")
    try:
        from .distributed import cluster_client
    except ImportError as exc:
        raise BakeError(None, "--workers" if args.workers is not None else "--scheduler",
                        f"Dask is not installed ({exc}): pip install \"ies_bake[distributed]\"") from None
    return cluster_client(args.workers, args.scheduler, args.connect_timeout)


def _add_ies_limit(p: argparse.ArgumentParser) -> None:
    d = BakeSettings()
    p.add_argument("--max-ies-values", type=int, default=d.max_ies_values, metavar="N",
                   help=f"largest IES candela table accepted, values (default {d.max_ies_values:,})")


def _settings_from(args, *, default_density: float | None = None, default_bounces: int = 0,
                   default_rays: int | None = None, **extra) -> BakeSettings:
    d = BakeSettings()
    density = args.texel_density
    if density is None:
        density = default_density if default_density is not None else d.texel_density
    if args.grids is not None:
        from .analysis.grids import read_grids

        read_grids(args.grids, args.grid_spacing)     # a bad grids.json fails before any work
    return BakeSettings(
        resolution=args.resolution,
        texel_density=density,
        min_size=args.min_size, max_size=args.max_size, padding=args.padding, samples=args.samples,
        inside_rays=args.inside_rays, shadows=not args.no_shadows, shadow_bias=args.shadow_bias,
        device=args.device, tile_size=args.tile_size, threads=args.threads,
        profile_resolution=args.profile_resolution, half=args.half, previews=not args.no_previews, viewer=not args.no_viewer,
        default_albedo=args.default_albedo, albedo=args.albedo,
        bounces=default_bounces if args.bounces is None else args.bounces, indirect_rays=(args.indirect_rays if args.indirect_rays is not None
                                                      else default_rays or d.indirect_rays),
        indirect_scale=args.indirect_scale,
        report_html=not args.no_report_html, work_plane=args.work_plane, grid_border=args.grid_border,
        grid_spacing=args.grid_spacing, grids=args.grids, light_groups=args.light_groups,
        max_decoded_mb=args.max_decoded_mb, max_triangles=args.max_triangles,
        max_lightmap_mb=args.max_lightmap_mb, max_ies_values=args.max_ies_values,
        **extra,
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ies-bake",
        description="Bake irradiance lightmaps (lux: direct, and bounced with --bounces) for glTF scenes "
                    "lit by IES lights.",
    )
    parser.add_argument("--version", action="version", version=f"ies_bake {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("bake", help="bake lightmaps for a .gltf/.glb scene")
    p.add_argument("scene", help=".gltf or .glb file with EXT_lights_ies (or KHR_lights_punctual) lights, or "
                                 ".obj/.ply/.stl/.off/.dae/.3mf with --lights")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output folder, replaced as a whole when the bake is written")
    p.add_argument("--lights", metavar="LIGHTS.json",
                   help="lights of a mesh file: name, position, rotation, profile, multiplier, color per light")
    p.add_argument("--uv-set", type=int, choices=(0, 1), default=1, help="TEXCOORD_n holding lightmap UVs (default 1)")
    p.add_argument("--generate-uvs", action="store_true", help="generate lightmap UVs with xatlas where missing")
    p.add_argument("--allow-external", action="store_true",
                   help="allow URIs outside the asset's folder (local files only; never the network)")
    _add_cluster_options(p)
    _add_bake_options(p)

    p = sub.add_parser("demo", help="build the built-in furnished room (seven IES luminaires, six profiles) and bake it")
    p.add_argument("-o", "--output", default="ies_bake_demo", metavar="OUT", help="output folder (default ./ies_bake_demo)")
    _add_bake_options(p)

    p = sub.add_parser("ies", help="IES profile tools")
    isub = p.add_subparsers(dest="ies_command", required=True, metavar="SUBCOMMAND")
    q = isub.add_parser("info", help="describe an IES LM-63 or EULUMDAT (.ldt) file")
    q.add_argument("file")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.add_argument("--plot", metavar="OUT.png", help="write the polar candela diagram (C0-C180, C90-C270)")
    _add_ies_limit(q)
    q = isub.add_parser("convert", help="convert between IES LM-63 (.ies) and EULUMDAT (.ldt)")
    q.add_argument("input", help="an IES or EULUMDAT file (format read from the content)")
    q.add_argument("output", help="OUT.ies (LM-63-2002) or OUT.ldt (EULUMDAT)")
    _add_ies_limit(q)

    sub.add_parser("devices", help="list OpenCL devices")
    p = sub.add_parser("view", help="serve a bake folder's viewer on 127.0.0.1 and open it in the browser")
    p.add_argument("out", metavar="OUT", help="a folder written by ies-bake bake or demo")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free one)")
    p.add_argument("--no-browser", action="store_true", help="only serve; do not open a browser")
    return parser


def _print_bake_summary(report: dict, out: Path) -> None:
    print(f"baked {len(report['instances'])} lightmaps from {len(report['lights'])} lights into {out}/")
    width = max([len(r["name"]) for r in report["instances"]] + [8])
    for r in report["instances"]:
        print(f"  {r['name']:<{width}}  {r['width']:>4}x{r['height']:<4}  "
              f"lux min {r['lux_min']:9.2f}  avg {r.get('lux_avg', r['lux_mean']):9.2f}  max {r['lux_max']:9.2f}")
    s = report["seconds"]
    culled = report["pairs_culled"] / report["pairs"] * 100 if report["pairs"] else 0.0
    print(f"  {report['pairs']:,} texel-light pairs, {culled:.1f}% culled before tracing, "
          f"{report['rays']:,} shadow rays; bake {s.get('total', 0):.2f} s, write {s.get('write', 0):.2f} s")
    for w in report.get("warnings", []):  # on stderr, once each: stdout stays the summary
        print(f"  warning: {printable(w)}", file=sys.stderr)
    for g in report.get("grids", []):
        print(f"  grid {g['name']}: {g['rows']}x{g['cols']} points, Eavg {g['lux_avg']:.2f} lx, U0 {g['u0']:.3f}, "
              f"Ud {g['ud']:.3f}")
    outs = report.get("outputs", {})
    if outs.get("gltf"):
        print(f"  baked scene: {outs['gltf']}")
    print(f"  report: {outs.get('report')}")


def _cmd_bake(args) -> int:
    import time

    from .bake import bake
    from .outputs.write import LightmapWriter, write_outputs
    from .progress import make_bar, phase
    from .scene.mesh_formats import check_scene_format, load_mesh_scene

    settings = _settings_from(args, uv_set=args.uv_set, generate_uvs=args.generate_uvs,
                              allow_external=args.allow_external)
    kind = check_scene_format(args.scene, args.lights)     # fail before any work
    check_output_folder(args.output)      # a foreign, read-only or full output folder fails now
    bar = make_bar()
    try:
        scene, load_s = args.scene, None
        if kind == "mesh":
            t0 = time.perf_counter()
            phase(bar, "loading", 1, "scene")
            scene = load_mesh_scene(args.scene, args.lights, allow_external=args.allow_external)
            load_s = time.perf_counter() - t0
            if bar is not None:
                bar.update(1)
        with _cluster(args) as client, LightmapWriter(args.output, settings) as writer:
            # finished lightmaps go to disk at once, written here (never by a worker)
            result = bake(scene, settings, progress=bar, on_lightmap=writer, client=client)
            if load_s is not None:    # loaded here, not by bake(): count it as the bake's load stage
                sec = result.report["seconds"]
                sec["load"] = sec.get("load", 0.0) + load_s
                sec["total"] = sec.get("total", 0.0) + load_s
            report = write_outputs(result, args.output, progress=bar, streamed=writer)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(dumps(report))
    else:
        _print_bake_summary(report, Path(args.output))
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_demo
    from .progress import make_bar

    check_output_folder(args.output)
    bar = make_bar()
    try:
        report = run_demo(args.output, _settings_from(args, default_density=DEMO_TEXEL_DENSITY,
                                                         default_bounces=DEMO_BOUNCES,
                                                         default_rays=DEMO_INDIRECT_RAYS), progress=bar)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(dumps(report))
    else:
        print(f"demo scene: {report['outputs']['scene']} (profiles in {report['outputs']['profiles']}/)")
        _print_bake_summary(report, Path(args.output))
    return 0


def _cmd_ies(args) -> int:
    return _cmd_ies_convert(args) if args.ies_command == "convert" else _cmd_ies_info(args)


def _cmd_ies_convert(args) -> int:
    from .errors import BakeError
    from .photometry import read_profile, write_ies, write_ldt

    writers = {".ies": write_ies, ".ldt": write_ldt}
    suffix = Path(args.output).suffix.lower()
    if suffix not in writers:
        raise BakeError(args.output, None, f"unknown output format {suffix or '(no suffix)'!r}: expected .ies or .ldt")
    from .photometry.eulumdat import ldt_losses

    profile = read_profile(args.input, max_values=args.max_ies_values)
    writers[suffix](profile, args.output)
    lost = ldt_losses(profile) if suffix == ".ldt" else []
    for w in [*profile.warnings, *lost]:
        print(f"  warning: {printable(w)}", file=sys.stderr)
    print(f"{args.input} -> {args.output}: {profile.total_flux():.1f} lm")
    return 0


def _cmd_ies_info(args) -> int:
    from .photometry import read_profile
    from .photometry.report import describe, format_text, plot_polar

    profile = read_profile(args.file, max_values=args.max_ies_values)
    desc = describe(profile)
    if args.plot:
        plot_polar(profile, args.plot)
        desc["plot"] = str(args.plot)
    if args.json:
        print(dumps(desc, args.file))
    else:
        print(format_text(desc))
        if args.plot:
            print(f"polar diagram: {args.plot}")
    return 0


def _cmd_devices(args) -> int:
    from .device.runner import list_devices

    devices = list_devices()
    for d in devices:
        print(d)
    print("numpy (reference twin, always available)")
    return 0


def _cmd_view(args) -> int:
    from .outputs.viewer import view_main

    return view_main(args.out, args.port, args.no_browser)


def main(argv: list[str] | None = None) -> int:
    try:
        tune_cli_process()     # one BLAS thread, no huge pages for numpy: see ies_bake.process
    except IesBakeError as exc:    # a value of the user's environment numpy could not read
        print(f"ies-bake: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"bake": _cmd_bake, "demo": _cmd_demo, "ies": _cmd_ies, "devices": _cmd_devices, "view": _cmd_view}
    if hasattr(signal, "SIGXFSZ"):
        # Past `ulimit -f` a write then fails with EFBIG (reported below) instead of killing the process.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        with warnings.catch_warnings():
            # numpy's RuntimeWarnings (overflow, invalid value) are not the user's to read: every
            # result is checked for NaN and infinity before it is written.
            warnings.simplefilter("ignore", RuntimeWarning)
            return handlers[args.command](args)
    except IesBakeError as exc:
        print(f"ies-bake: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # missing / unreadable inputs, full disks, read-only or size-limited outputs
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ies-bake: error: {printable(where)}{printable(exc.strerror or exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ies-bake: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line unless --debug
        if args.debug:
            raise
        print(f"ies-bake: internal error: {type(exc).__name__}: {printable(exc)} (rerun with --debug for the "
              "traceback)", file=sys.stderr)
        return 1


def run() -> None:
    """The ``ies-bake`` console script and ``python -m ies_bake.cli``: :func:`main`, then the
    process ends at once with its exit code (ies_bake.process.exit_now). A traceback that
    ``--debug`` lets out ends the process the usual way."""
    exit_now(main())


if __name__ == "__main__":
    run()
