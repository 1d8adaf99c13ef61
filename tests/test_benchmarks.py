"""The benchmark harness in its smallest mode (``--smoke``): the JSON schema, and that every
reported figure is consistent with the others (ratios are quotients of the reported rates, the
recorded rays are the rays the bake reports, tile size does not change the work). Never speed:
these machines are shared and noisy."""
from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import os
import statistics
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


bench = _load("ies_bake_benchmark_run", REPO / "benchmarks" / "run.py")
scenes = bench.scenes
SMOKE = bench.MODES["smoke"]


def close(a, b, rel=1e-12):
    return math.isclose(a, b, rel_tol=rel, abs_tol=0.0)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    paths = {"json": out / "b.json", "png": out / "b.png", "md": out / "b.md"}
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        res = bench.main(["--smoke", "--json", str(paths["json"]), "--plot", str(paths["png"]),
                          "--markdown", str(paths["md"])])
    return res, paths, stdout.getvalue()


def test_json_file_holds_the_result(run):
    res, paths, _ = run
    on_disk = json.loads(paths["json"].read_text())
    assert on_disk == json.loads(json.dumps(res, default=bench._json_default))
    assert on_disk["schema_version"] == bench.SCHEMA_VERSION
    for key in ("provenance", "shadow", "inside", "end_to_end", "kernel", "build", "demo", "scaling", "process",
                "summary"):
        assert key in on_disk, key
    assert on_disk["sections"] == [name for name, _ in bench.sections.SECTIONS]


def test_provenance_names_the_machine(run):
    import numpy
    import pyopencl

    prov = run[0]["provenance"]
    assert prov["mode"] == "smoke"
    assert isinstance(prov["cpu_model"], str) and prov["cpu_model"]
    assert prov["cores_available"] >= 1 and prov["cpu_count"] >= prov["cores_available"]
    assert prov["python"].endswith(".".join(map(str, sys.version_info[:2])) + "." + str(sys.version_info[2]))
    for key in ("platform", "device", "driver"):
        assert isinstance(prov["opencl"][key], str) and prov["opencl"][key]
    assert prov["packages"]["numpy"] == numpy.__version__
    assert prov["packages"]["pyopencl"] == pyopencl.VERSION_TEXT
    datetime.fromisoformat(prov["date_utc"])
    # the process settings the timings ran under, as this process has them
    assert prov["process_environment"] == {k: os.environ.get(k) for k in (
        "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMPY_MADVISE_HUGEPAGE")}
    assert prov["git_commit"] is None or (len(prov["git_commit"]) == 40
                                          and all(c in "0123456789abcdef" for c in prov["git_commit"]))
    assert prov["harness_seconds"] > 0


def test_shadow_rates_are_quotients_of_the_recorded_rays(run):
    res = run[0]
    sh, e2e = res["shadow"], res["end_to_end"]
    raw = sh["raw_embree"]
    # the rays traced raw are exactly the rays the bake traced: same count, same answers
    assert sh["rays"] == e2e["rays"] == raw["rays"] > 0
    assert raw["mismatched_vs_bake"] == 0
    assert 0 < raw["occluded"] < raw["rays"]
    assert e2e["rays"] == e2e["pairs"] - e2e["pairs_culled"] - e2e["rays_saved_by_exact_culling"]
    # the reference bake traces every ray exact culling saved
    assert e2e["reference"]["rays"] == e2e["rays"] + e2e["rays_saved_by_exact_culling"]
    assert close(e2e["exact_culling_speedup"], e2e["reference"]["seconds_total"] / e2e["seconds_total"])
    assert raw["threads"] == sh["scene"]["threads"] >= 1
    assert close(raw["seconds"], statistics.median(raw["seconds_repeats"]))
    assert close(raw["rays_per_second"], raw["rays"] / raw["seconds"])
    assert close(raw["single_thread_rays_per_second"], raw["rays"] / raw["single_thread_seconds"])
    assert close(sh["bake_shadow_seconds"], statistics.median(sh["bake_shadow_seconds_repeats"]))
    # one repeat in smoke: the shadow stage is exactly the sum of its stage times
    assert close(sh["bake_shadow_seconds"], sum(sh["bake_shadow_stages"][k] for k in bench.SHADOW_STAGES))
    assert close(sh["bake_shadow_rays_per_second"], sh["rays"] / sh["bake_shadow_seconds"])
    assert close(sh["shadow_vs_embree_ratio"], sh["bake_shadow_rays_per_second"] / raw["rays_per_second"])
    assert close(sh["bake_trace_only_rays_per_second"], sh["rays"] / e2e["stages"]["trace"])
    assert res["summary"]["shadow_vs_embree_ratio"] == sh["shadow_vs_embree_ratio"]
    # the same ratios in CPU seconds, from the bake's own per-stage CPU times
    assert sh["bake_shadow_cpu_seconds"] > 0 and sh["raw_embree_cpu_seconds"] > 0
    assert close(sh["shadow_vs_embree_cpu_ratio"], sh["raw_embree_cpu_seconds"] / sh["bake_shadow_cpu_seconds"])
    assert close(e2e["end_to_end_vs_embree_cpu_ratio"],
                 (e2e["pairs"] / e2e["seconds_total_cpu"]) / (sh["rays"] / sh["raw_embree_cpu_seconds"]))
    assert res["summary"]["shadow_vs_embree_cpu_ratio"] == sh["shadow_vs_embree_cpu_ratio"]


def test_inside_rays_recorded_and_retraced(run):
    ins, e2e = run[0]["inside"], run[0]["end_to_end"]
    assert ins["rays"] == e2e["inside_rays"] > 0
    assert ins["mismatched_vs_bake"] == 0
    # two-pass inside test: at least ceil(n/2) rays per sample, at most n
    n = bench.bake_settings().inside_rays
    cast = e2e["samples"] - e2e["inside_samples_skipped"]       # the rest are proven outside
    assert cast * ((n + 1) // 2) <= ins["rays"] <= cast * n
    assert close(ins["inside_vs_embree_ratio"], ins["raw_intersect_seconds"] / ins["bake_inside_seconds"])
    assert close(ins["bake_inside_rays_per_second"], ins["rays"] / e2e["stages"]["inside"])


def test_end_to_end_rates(run):
    res = run[0]
    e2e, raw = res["end_to_end"], res["shadow"]["raw_embree"]
    sc = e2e["scene"]
    assert sc["lights"] == SMOKE.shadow_lights and sc["resolution"] == SMOKE.shadow_resolution
    assert e2e["pairs"] == sc["lights"] * e2e["samples"]            # every light emits
    assert 0 < e2e["samples"] <= sc["resolution"] ** 2 * sc["samples_per_texel"]
    assert close(e2e["pairs_per_second"], e2e["pairs"] / e2e["seconds_total"])
    assert close(e2e["samples_per_second"], e2e["samples"] / e2e["seconds_total"])
    assert close(e2e["end_to_end_vs_embree_ratio"], e2e["pairs_per_second"] / raw["rays_per_second"])
    stages = e2e["stages"]
    assert set(stages) == set(bench.STAGES)
    assert all(v >= 0 for v in stages.values())
    assert sum(stages.values()) <= e2e["seconds_total"] * (1 + 1e-9)   # one repeat: parts of the total
    assert e2e["kernel_seconds"]["contribution"] > 0
    # the re-bakes reused every sample's buried-sample test (and traced the same shadow rays)
    rb = e2e["rebake"]
    assert rb["inside_samples_reused"] == e2e["samples"] and rb["stages"].get("inside", 0.0) == 0.0
    assert close(rb["speedup"], e2e["seconds_total"] / rb["seconds_total"])
    assert close(res["summary"]["rebake_speedup"], rb["speedup"])
    assert e2e["inside_rays"] > 0          # while every figure above is of cold bakes


def test_kernel_against_numpy(run):
    top = run[0]["kernel"]
    assert top["layout"] == "tile" and top["strided"]["layout"] == "strided"
    for k in (top, top["strided"]):
        assert (k["samples"], k["lights"]) == (SMOKE.kernel_samples, SMOKE.kernel_lights)
        assert k["pairs"] == k["samples"] * k["lights"]
        # both backends received the same inputs: the kernel is the numpy twin within float32 rounding
        assert k["peak_lux"] > 0 and k["max_abs_diff_over_peak"] < 1e-3
        assert close(k["kernel_seconds"], statistics.median(k["kernel_seconds_repeats"]))
        assert close(k["numpy_seconds"], statistics.median(k["numpy_seconds_repeats"]))
        assert close(k["kernel_vs_numpy_speedup"], k["numpy_seconds"] / k["kernel_seconds"])
        assert close(k["kernel_pairs_per_second"], k["pairs"] / k["kernel_seconds"])
        assert k["kernel_call_wall_seconds"] > 0


def test_kernel_inputs_layouts():
    """"tile" is one contiguous run of texel-ordered samples; "strided" spans the whole atlas."""
    _, tile, _, _ = bench.kernel_inputs(512, 2, 16, "tile")
    _, strided, _, _ = bench.kernel_inputs(512, 2, 16, "strided")
    step = lambda p: np.linalg.norm(np.diff(p.astype(np.float64), axis=0), axis=1)   # noqa: E731
    assert np.median(step(tile)) < 0.5 * np.median(step(strided))


def test_build_probe_sums(run):
    b = run[0]["build"]
    for entry in b["cold"] + b["cached"]:
        assert close(entry["build_seconds"], entry["program_build_seconds"] + sum(entry["first_launch_seconds"].values()))
        assert set(entry["first_launch_seconds"]) == {"contribution", "shadow_rays", "accumulate"}
        assert entry["process_seconds"] > entry["build_seconds"]
    assert close(b["cold_seconds"], statistics.median(e["build_seconds"] for e in b["cold"]))
    assert close(b["cached_seconds"], statistics.median(e["build_seconds"] for e in b["cached"]))
    assert close(b["binary_cache_seconds"], statistics.median(e["build_seconds"] for e in b["binary_cache"]))
    assert run[0]["summary"]["kernel_build_cold_seconds"] == b["cold_seconds"]
    assert run[0]["summary"]["kernel_build_binary_cache_seconds"] == b["binary_cache_seconds"]
    # the cold and PoCL-cached children compile from source; the cold one kept the binary, which
    # the third child (empty PoCL cache) loads instead of compiling
    assert all(e["program"] == "source" for e in b["cold"] + b["cached"])
    assert all(e["stored"] for e in b["cold"])
    assert all(e["program"] == "binary cache" for e in b["binary_cache"])


def test_demo_culling(run):
    d, s = run[0]["demo"], run[0]["summary"]
    c = d["culling"]
    assert c["pairs_culled"] > 0                       # the demo has back-facing texel-light pairs
    assert c["rays"] == c["pairs"] - c["pairs_culled"] - c["rays_saved_by_exact_culling"]
    assert s["demo_rays_saved_by_exact_culling"] == c["rays_saved_by_exact_culling"]
    assert close(c["culled_fraction"], c["pairs_culled"] / c["pairs"])
    assert s["rays_saved_by_culling"] == c["pairs_culled"]
    assert s["rays_saved_by_culling_fraction"] == c["culled_fraction"]
    assert len(d["cold"]) == len(d["warm"]) == SMOKE.demo_repeats
    for r in d["cold"] + d["warm"]:
        assert r["wall_seconds"] > r["stages"]["total"] > 0          # the process does the bake and more
    assert close(s["demo_cold_seconds"], statistics.median(r["wall_seconds"] for r in d["cold"]))
    assert close(s["demo_warm_seconds"], statistics.median(r["wall_seconds"] for r in d["warm"]))
    assert d["command"][-3:] == ["demo", "-o", "OUT"]


def test_process_split(run):
    p, s = run[0]["process"], run[0]["summary"]
    assert p["scene"]["resolution"] == SMOKE.process_resolution and p["scene"]["lights"] == 8
    assert len(p["runs"]) == SMOKE.process_repeats
    assert close(p["wall_seconds"], statistics.median(p["wall_seconds_repeats"]))
    for r in p["runs"]:
        assert r["wall_seconds"] > r["seconds"]["total"] + r["seconds"]["write"] > 0   # the process does more
        assert r["device"] == "binary cache"                # warm: `ies-bake demo` kept the program
        assert (r["pairs"], r["rays"]) == (p["runs"][0]["pairs"], p["runs"][0]["rays"])
    sp = p["split"]
    # the parts are the wall time: "other" is what is left of it
    assert close(sum(sp.values()), p["wall_seconds"], rel=1e-9)
    assert sp["interpreter"] > 0 and sp["load"] > 0 and sp["bake"] > 0 and sp["write"] > 0
    # the EXR and previews the CLI streamed during the bake count as writing, not baking
    assert p["write_streamed_during_bake_seconds"] > 0
    assert close(sp["write"], p["stages"]["write"] + p["write_streamed_during_bake_seconds"])
    assert p["bytecode_files"] > 0          # the timed processes imported ies_bake from bytecode
    assert 0 < sp["imports_before_bake"] <= p["imports_seconds"]
    assert close(p["imports_seconds"], p["imports_total_seconds"] - p["imports_bare_interpreter_seconds"])
    assert close(sum(p["imports_by_package"].values()), p["imports_total_seconds"], rel=1e-9)
    assert {"numpy", "pyopencl"} <= set(p["imports_by_package"])
    n = p["numpy"]
    assert close(n["numpy_vs_opencl_process"], n["numpy_wall_seconds"] / n["opencl_wall_seconds"])
    assert all(r["device"] == "numpy" for r in n["numpy_runs"])
    assert s["room_process_seconds"] == p["wall_seconds"] and s["room_write_seconds"] == sp["write"]
    assert p["idle_before_each_seconds"] == SMOKE.process_idle_s
    # cold runs compute the whole geometry pass; the re-bakes read all of it from the disk cache
    assert all(r["inside_samples_reused"] == 0 for r in p["runs"])
    rb = p["rebake"]
    assert rb["runs"] and all(r["inside_samples_reused"] == r["samples"] > 0 for r in rb["runs"])
    assert all(r["rays"] == p["runs"][0]["rays"] for r in rb["runs"])
    assert s["room_rebake_process_seconds"] == rb["wall_seconds"]


def test_process_runs_idle_before_each_timed_bake(tmp_path, monkeypatch):
    """Each timed room process follows ``idle`` seconds of sleep (a user's single run, see
    sections/process.py); the smoke mode's runs do not wait, the others' do."""
    proc = bench.sections.load(["process"])[0]
    events = []

    def fake_run(cmd, env, cwd, timeout=600):
        out = Path(cmd[cmd.index("-o") + 1])
        out.mkdir(parents=True)
        (out / "report.json").write_text(json.dumps({"seconds": {"total": 1.0}, "pairs": 1, "rays": 1,
                                                     "device": {"program": "binary cache"}}))
        events.append("bake")
        return 1.5, None

    monkeypatch.setattr(proc, "_run", fake_run)
    monkeypatch.setattr(proc.time, "sleep", lambda s: events.append(s))
    runs = proc._timed_bakes(tmp_path, {}, tmp_path / "room.gltf", 64, 2, "t", idle=2.5)
    assert events == [2.5, "bake", 2.5, "bake"] and len(runs) == 2
    events.clear()
    proc._timed_bakes(tmp_path, {}, tmp_path / "room.gltf", 64, 1, "u")
    assert events == ["bake"]
    assert SMOKE.process_idle_s == 0 and bench.MODES["quick"].process_idle_s > 0


def test_import_profile_counts_self_time_once():
    proc = bench.sections.load(["process"])[0]
    text = ("import time: self [us] | cumulative | imported package\n"
            "import time:       100 |        100 |   numpy._core\n"
            "import time:        50 |        150 | numpy\n"
            "import time:       200 |        200 | ies_bake.outputs.write\n"
            "import time:      1000 |       1000 |   pyopencl.cltypes\n"
            "import time:      3000 |       4000 | pyopencl\n"
            "import time:         7 |          7 | json\n")
    prof = proc.import_profile(text)
    assert close(prof["total"], 4357e-6)
    assert close(prof["before_bake"], 350e-6)          # up to and including the anchor
    assert close(prof["by_package"]["pyopencl"], 4000e-6)
    assert close(sum(prof["by_package"].values()), prof["total"])


def test_sections_option_runs_a_subset(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--smoke", "--sections", "nonsense"])
    assert "unknown section" in capsys.readouterr().err


def test_scaling_points(run):
    sc = run[0]["scaling"]
    assert set(sc) == set(SMOKE.scaling)
    for curve, (param, values, fixed) in SMOKE.scaling.items():
        pts = sc[curve]["points"]
        assert [p["x"] for p in pts] == values
        for p in pts:
            assert "error" not in p, p.get("error")
            assert p["settings"][param] == p["x"]
            assert all(p["settings"][k] == v for k, v in fixed.items())
            assert p["seconds"] > 0 and p["process_seconds"] > p["seconds"]
            assert p["peak_rss_mib"] >= p["peak_rss_before_bake_mib"] > 0
            assert p["pairs"] == p["settings"]["lights"] * p["samples"]
            assert p["rays"] == p["pairs"] - p["pairs_culled"] - p["rays_saved_by_exact_culling"]
    tiles = sc["tile_size"]["points"]
    # results never depend on the tile size: the same pairs at every tile size (exact culling
    # proves per block of a tile, so how many of the positive pairs it proves may move)
    assert len({(p["pairs"], p["pairs_culled"], p["rays"] + p["rays_saved_by_exact_culling"]) for p in tiles}) == 1
    assert tiles[0]["tiles"] >= tiles[-1]["tiles"]
    sizes = sc["lightmap_size"]["points"]
    assert all(p["samples"] <= p["x"] ** 2 for p in sizes)
    assert sizes[0]["samples"] < sizes[-1]["samples"]
    tris = sc["triangles"]["points"]
    assert all(abs(p["triangles_actual"] - p["x"]) <= 0.05 * p["x"] for p in tris)


def test_summary_targets(run):
    s = run[0]["summary"]
    assert set(s["targets"]) == set(bench.TARGETS)
    for name, t in s["targets"].items():
        op, target, _ = bench.TARGETS[name]
        assert (t["op"], t["target"]) == (op, target)
        assert t["measured"] == s[name]
        if t["measured"] is None:
            assert t["met"] is None
        else:
            assert t["met"] == (t["measured"] >= target if op == ">=" else t["measured"] < target)
    assert s["peak_rss_4096_32_mib"] is None      # smoke has no 4096^2 point
    assert close(s["end_to_end_vs_embree_ratio"], s["pairs_per_second"] / s["raw_embree_rays_per_second"])


def test_plot_markdown_and_table(run):
    res, paths, stdout = run
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = paths["md"].read_text()
    assert "| figure | measured | target | met |" in md
    assert res["provenance"]["cpu_model"] in md
    for _, label, _ in bench.SUMMARY_ROWS:
        assert f"| {label} |" in md
        assert label in stdout
    assert f"{res['end_to_end']['pairs']:,} pairs" in md


def test_recording_restores_the_visibility_class(run):
    from ies_bake import visibility

    # the harness wraps these two during its warm-up bake; afterwards they are the originals
    assert "occluded_shifted" not in visibility.EmbreeVisibility.__dict__
    assert visibility.EmbreeVisibility.occluded_shifted is visibility._Visibility.occluded_shifted
    assert visibility.EmbreeVisibility.__dict__["_closest_shifted"].__qualname__ == "EmbreeVisibility._closest_shifted"
    assert "occluded" not in visibility.EmbreeVisibility.__dict__


def test_benchmark_scene_shape():
    for target in (1_000, 10_000, 100_000):
        mesh = scenes.room_mesh(target)
        assert abs(mesh.triangle_count - target) <= 0.05 * target
        assert mesh.uv1.min() >= 0 and mesh.uv1.max() <= 1
    lights = scenes.room_lights(10)
    lo = np.array([-scenes.ROOM[0] / 2, 0, -scenes.ROOM[2] / 2])
    hi = np.array([scenes.ROOM[0] / 2, scenes.ROOM[1], scenes.ROOM[2] / 2])
    for l in lights:
        m = l.world_from_light
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(m), 1.0)
        np.testing.assert_allclose(m @ [0, 0, -1], [0, -1, 0], atol=1e-12)   # photometric nadir points down
        assert np.all(l.position > lo) and np.all(l.position < hi)
    assert len({tuple(l.position) for l in lights}) == 10
