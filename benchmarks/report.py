"""The summary of a run (each section's headline figures against its targets) and its forms: the
plain-text table, the Markdown for the README, the PNG of scaling curves and targets."""
from __future__ import annotations

from pathlib import Path

from .common import STAGES
from .sections.scaling import RSS_LIMIT_MIB


def summarise(res: dict, sections: list) -> dict:
    """Every section's ``summary(res)`` merged, plus ``targets``: for each target of those
    sections its operator, value, the measured figure and whether it is met (None: not measured)."""
    s: dict = {}
    targets = {}
    for sec in sections:
        s.update(sec.summary(res))
    for sec in sections:
        for name, (op, target, meaning) in sec.TARGETS.items():
            v = s[name]
            met = None if v is None else (v >= target if op == ">=" else v < target)
            targets[name] = {"op": op, "target": target, "measured": v, "met": met, "meaning": meaning}
    s["targets"] = targets
    return s


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        a = abs(v)
        txt = f"{v:.3g}" if a < 100 else (f"{v:,.0f}" if a < 1e6 else f"{v / 1e6:.2f}M")
        return txt + unit
    return f"{v:,}{unit}" if isinstance(v, int) else f"{v}{unit}"


def _target_text(name: str, summary: dict) -> tuple[str, str]:
    t = summary["targets"].get(name)
    if t is None:
        return "", ""
    return f"{t['op']} {_fmt(float(t['target']))}", {True: "yes", False: "NO", None: "n/a"}[t["met"]]


def _machine(prov: dict) -> str:
    cl = prov["opencl"]
    return (f"{prov['cpu_model']}, {prov['cores_available']} cores, {prov['os']}, {prov['python']}, "
            f"OpenCL {cl['platform']} {cl['driver']} on {cl['device']}")


def format_table(res: dict, sections: list) -> str:
    s, prov = res["summary"], res["provenance"]
    lines = [f"ies_bake benchmarks ({prov['mode']}) on {_machine(prov)}",
             f"  commit {prov['git_commit'] or 'n/a'}{' (dirty)' if prov['git_dirty'] else ''}, {prov['date_utc']}, "
             f"load average {prov['load_average_start']} -> {prov.get('load_average_end')}", ""]
    lines.append(f"  {'figure':<44} {'measured':>12} {'target':>10} {'met':>4}")
    for sec in sections:
        for key, label, unit in sec.SUMMARY_ROWS:
            tgt, met = _target_text(key, s)
            lines.append(f"  {label:<44} {_fmt(s[key], unit):>12} {tgt:>10} {met:>4}")
    for sec in sections:
        if hasattr(sec, "table_lines"):
            lines += [""] + sec.table_lines(res)
    return "\n".join(lines)


def format_markdown(res: dict, sections: list) -> str:
    s, prov = res["summary"], res["provenance"]
    out = [f"Measured on {_machine(prov)}; `benchmarks/run.py --{prov['mode']}` "
           f"({prov['date_utc']}, commit {(prov['git_commit'] or 'n/a')[:10]}).", "",
           "| figure | measured | target | met |", "|---|---:|---:|:---:|"]
    for sec in sections:
        for key, label, unit in sec.SUMMARY_ROWS:
            tgt, met = _target_text(key, s)
            out.append(f"| {label} | {_fmt(s[key], unit)} | {tgt} | {met} |")
    for sec in sections:
        if hasattr(sec, "markdown_lines"):
            out += [""] + sec.markdown_lines(res)
    return "\n".join(out)


BAR_LABELS = {
    "shadow_vs_embree_ratio": "shadow /\nraw Embree",
    "end_to_end_vs_embree_ratio": "end-to-end /\nraw Embree",
    "kernel_vs_numpy_speedup": "kernel /\nnumpy",
    "demo_cold_seconds": "demo cold\n(s)",
    "demo_warm_seconds": "demo warm\n(s)",
    "peak_rss_4096_32_mib": "RSS 4096^2\n(MiB)",
    "room_process_seconds": "room process\n(s)",
    "room_imports_seconds": "room imports\n(s)",
    "room_write_seconds": "room write\n(s)",
}


def _short(x, curve: str) -> str:
    """Tick label: tile sizes in Ki/Mi samples, triangle counts in k/M, the rest as is."""
    x = int(x)
    units = {"tile_size": ((2**20, "Mi"), (1024, "Ki")), "triangles": ((10**6, "M"), (1000, "k"))}
    for div, suffix in units.get(curve, ()):
        if x >= div:
            return f"{x / div:.3g}{suffix}"
    return str(x)


def plot(res: dict, path) -> None:
    """One panel per scaling curve (seconds and peak RSS on a twin axis, log x), the summary
    ratios against their targets, and the end-to-end stage breakdown."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter

    fig = Figure(figsize=(16, 9), layout="constrained")
    axes = fig.subplots(2, 3).ravel()
    labels = {"lightmap_size": "lightmap side (texels)", "lights": "lights", "triangles": "triangles",
              "tile_size": "tile size (samples)"}
    for ax, (curve, c) in zip(axes, res.get("scaling", {}).items()):
        pts = [p for p in c["points"] if "error" not in p]
        xs = [p["triangles_actual"] if curve == "triangles" else p["x"] for p in pts]
        ax.plot(xs, [p["seconds"] for p in pts], "o-", color="tab:blue", label="bake seconds")
        ax.set_xscale("log")
        ax.set_xticks(xs, [_short(x, curve) for x in xs])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(labels.get(curve, curve))
        ax.set_ylabel("seconds", color="tab:blue")
        twin = ax.twinx()
        twin.plot(xs, [p["peak_rss_mib"] for p in pts], "s--", color="tab:red", label="peak RSS")
        twin.set_ylabel("peak RSS (MiB)", color="tab:red")
        ax.set_ylim(bottom=0)
        twin.set_ylim(bottom=0)
        if curve == "lightmap_size" and pts and max(p["peak_rss_mib"] for p in pts) > 0.25 * RSS_LIMIT_MIB:
            twin.axhline(RSS_LIMIT_MIB, color="tab:red", lw=0.8, ls=":", label="4 GB limit")
        fixed = ", ".join(f"{k}={v}" for k, v in c["fixed"].items() if k != c["parameter"])
        ax.set_title(f"{curve} ({fixed})", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    ax = axes[4]
    names, heights, texts, colours = [], [], [], []
    for name, t in res["summary"]["targets"].items():
        if t["measured"] is None:
            continue
        # bar height = fraction of the target reached, so 1 is the line to clear for every kind
        frac = t["measured"] / t["target"] if t["op"] == ">=" else t["target"] / max(t["measured"], 1e-12)
        names.append(BAR_LABELS.get(name, name))
        heights.append(frac)
        texts.append(f"{t['measured']:.3g}\n({t['op']} {t['target']:.3g})")
        colours.append("tab:green" if t["met"] else "tab:orange")
    bars = ax.bar(range(len(names)), heights, color=colours)
    for b, txt in zip(bars, texts):
        ax.annotate(txt, (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom", fontsize=7)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylim(0, 1.3 * max(heights + [1.0]))
    ax.set_xticks(range(len(names)), names, fontsize=7)
    ax.set_ylabel("measured / target (time and memory: target / measured)")
    ax.set_title("summary against targets (>= 1 met)", fontsize=9)
    ax = axes[5]
    if "end_to_end" in res:
        st = res["end_to_end"]["stages"]
        keys = [k for k in STAGES if st.get(k, 0.0) > 0]
        ax.barh(keys, [st[k] for k in keys], color="tab:purple")
        ax.invert_yaxis()
        ax.set_xlabel("seconds (median)")
        ax.set_title(f"end-to-end stages, {res['end_to_end']['seconds_total']:.2f} s total", fontsize=9)
    fig.suptitle(f"ies_bake benchmarks ({res['provenance']['mode']}): {_machine(res['provenance'])}", fontsize=9)
    from ies_bake import atomic

    with atomic.replacing(Path(path)) as tmp:           # the package's one atomic writer
        fig.savefig(tmp, format="png", dpi=110)

