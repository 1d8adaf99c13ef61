"""The hardening audit's classes, each with its own small reproducer: silent NaN / negative flux,
late crashes of the writer, messages without a place, environment faults, inputs that cost far
more than their size. Each must end as a clean error naming the file and the place, or as a
correct, finite result (checked against closed forms)."""
from __future__ import annotations

import errno
import importlib
import contextlib
import json
import math
import os
import subprocess
import sys
import threading
import tracemalloc
import warnings

import numpy as np
import pytest

from ies_bake import atomic, cli
from ies_bake.bake import BakeResult, InstanceResult, bake
from ies_bake.errors import BakeError, GltfError, IESParseError, printable
from ies_bake.guards import LoadLimits, ies_byte_limit
from ies_bake.outputs.exr import write_exr
from ies_bake.jsonutil import dumps
from ies_bake.outputs.write import write_outputs
from ies_bake.photometry import isotropic_profile, read_ies
from ies_bake.scene import load_scene
from ies_bake.scene import uvgen
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.settings import BakeSettings

from bake_helpers import instance, light, scene as make_scene, unit_uv_quad, zero_accessor_asset

QUAD_P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
QUAD_T = np.array([[0, 1, 2], [0, 2, 3]])


def ies_text(ptype: int, v, h, cd="1000", *, mult="1", ballast="1", blp="1", version="IESNA:LM-63-2002") -> bytes:
    """A minimal LM-63 file: record 1 on line 4, record 2 on line 5, V on line 6, H on 7, candela on 8."""
    nv, nh = len(v), len(h)
    return (f"{version}\n[TEST] t\nTILT=NONE\n1 -1 {mult} {nv} {nh} {ptype} 2 0 0 0\n{ballast} {blp} 10\n"
            + " ".join(map(str, v)) + "\n" + " ".join(map(str, h)) + "\n" + " ".join([cd] * (nv * nh)) + "\n").encode()


# ------------------------------------------------------------------------------------------------
# 1-3, 11: IES


@pytest.mark.parametrize("h", ["4611686018427387904", "1e300", "-721"])
def test_huge_single_horizontal_angle_is_refused(h):
    with pytest.raises(IESParseError) as ei:
        read_ies(ies_text(1, [0, 90, 180], [h]), name="big_h.ies")
    assert ei.value.line == 7 and "outside -360..720" in ei.value.reason
    assert str(ei.value).startswith("big_h.ies: line 7: ")


@pytest.mark.parametrize("mult, ballast, blp, cd", [
    ("1e300", "1e300", "1", "0"),      # inf x 0 candela: the peak check alone saw NaN
    ("1e200", "1e200", "0", "0"),      # inf x 0 = NaN scale
    ("1", "1", "0", "100"),            # zero ballast-lamp factor: every intensity 0
    ("0", "1", "1", "100"),
])
def test_scale_must_be_finite_and_positive(mult, ballast, blp, cd):
    with pytest.raises(IESParseError) as ei:
        read_ies(ies_text(1, [0, 90, 180], [0], cd, mult=mult, ballast=ballast, blp=blp), name="scale.ies")
    assert ei.value.line == 4 and "not a finite positive scale" in ei.value.reason


def test_lm63_2019_ignores_the_generation_type_in_the_scale():
    p = read_ies(ies_text(1, [0, 90, 180], [0], "100", blp="1.10000", version="IES:LM-63-2019"))
    assert p.scale == 1.0 and p.total_flux() == pytest.approx(4 * math.pi * 100)


@pytest.mark.parametrize("ptype, v, h", [
    (1, [0, 90, 180.001], [0]),                                   # Type C: V a hair past the nadir pole
    (1, [-0.0009, 90, 180.0009], [0, 90, 180, 270, 360]),
    (2, [-180, 0, 180], [-90.001, 0, 90.001]),                    # Type B: lateral angle past +-90
    (3, [-90.001, 0, 90.001], [-180, 0, 180]),                    # Type A: vertical past +-90
])
def test_angles_a_hair_past_the_poles_integrate_the_whole_sphere(ptype, v, h):
    # a uniform 1e6 cd over the whole sphere emits exactly 4 pi 1e6 lm; unclamped it was about -7e5
    p = read_ies(ies_text(ptype, v, h, "1e6"))
    assert p.total_flux() == pytest.approx(4 * math.pi * 1e6, rel=1e-9)
    d = np.random.default_rng(1).normal(size=(200, 3))
    assert np.all(p.intensity(d) == pytest.approx(1e6))


def test_two_angles_on_a_pole_are_refused():
    with pytest.raises(IESParseError) as ei:
        read_ies(ies_text(1, [0, 90, 180, 180.0005], [0]))
    assert ei.value.line == 6 and "180 degree limit" in ei.value.reason


def test_ies_table_limit_is_checked_before_the_table_is_read():
    data = ies_text(1, np.round(np.linspace(0, 180, 1001), 4).tolist(), np.round(np.linspace(0, 360, 1001), 4).tolist(),
                    "1")
    tracemalloc.start()
    try:
        with pytest.raises(IESParseError) as ei:
            read_ies(data, name="big.ies")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert ei.value.line == 4 and "--max-ies-values" in ei.value.reason and "1002001" in ei.value.reason
    assert peak < 3 * len(data)            # the text, not a list of a million tokens
    p = read_ies(data, max_values=2_000_000)   # the flag raises it
    assert p.candela.shape == (1001, 1001)
    assert p.total_flux() == pytest.approx(4 * math.pi, rel=1e-9)


def test_ies_file_beyond_the_byte_limit_is_not_read(tmp_path):
    f = tmp_path / "huge.ies"
    with open(f, "wb") as fh:
        fh.truncate(ies_byte_limit(1000) + 1)       # sparse: nothing is really written
    tracemalloc.start()
    try:
        with pytest.raises(IESParseError) as ei:
            read_ies(f, max_values=1000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "--max-ies-values" in ei.value.reason and peak < 1 << 20


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_ies_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "pipe.ies"
    os.mkfifo(fifo)
    out = {}
    t = threading.Thread(target=lambda: out.update(e=_raises(read_ies, fifo)), daemon=True)
    t.start()
    t.join(20)
    assert not t.is_alive(), "reading a FIFO blocked"
    assert isinstance(out["e"], IESParseError) and "not a regular file" in out["e"].reason


def _raises(fn, *args, **kw):
    try:
        fn(*args, **kw)
    except Exception as e:  # returned to the test thread
        return e
    return None


def test_ies_info_cli_names_the_flag(tmp_path, capsys):
    f = tmp_path / "t.ies"
    f.write_bytes(ies_text(1, [0, 45, 90, 135, 180], [0, 90, 180, 270, 360], "5"))
    assert cli.main(["ies", "info", str(f), "--max-ies-values", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(f) in err and "line 4" in err and "--max-ies-values" in err
    assert cli.main(["ies", "info", str(f), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["total_flux_lm"] == pytest.approx(4 * math.pi * 5)


# ------------------------------------------------------------------------------------------------
# glTF fixtures


def _builder(*, ies=True) -> GltfBuilder:
    """mesh 0 (POSITION=acc 0, NORMAL=1, TEXCOORD_1=2, indices=3) on node 0; IES light on node 1."""
    b = GltfBuilder()
    m = b.add_mesh(QUAD_P, np.tile([0, 0, 1], (4, 1)), uv1=QUAD_P[:, :2], indices=QUAD_T, name="Quad")
    b.add_node(m, name="Quad")
    if ies:
        lp = b.add_ies_profile(isotropic_profile(50.0), embed="bufferView")
        b.add_node(light=lp, translation=(0.5, 0.5, 2))
    return b


@pytest.fixture
def base(tmp_path):
    d = tmp_path / "asset"
    d.mkdir()
    _builder().write(d / "base.gltf")
    return d / "base.gltf"


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _load_error(path, **kw) -> GltfError:
    with pytest.raises(GltfError) as ei:
        load_scene(path, **kw)
    assert ei.value.path == str(path)
    return ei.value


# ------------------------------------------------------------------------------------------------
# 4, 7: multipliers, intensities, messages


def test_huge_node_multiplier_is_refused_at_its_pointer(base):
    _edit(base, lambda d: d["nodes"][1]["extensions"]["EXT_lights_ies"].__setitem__("multiplier", 3.4e38))
    e = _load_error(base)
    assert e.pointer == "/nodes/1/extensions/EXT_lights_ies/multiplier" and "not plausible" in e.reason


@pytest.mark.parametrize("light, where", [
    ({"type": "point", "intensity": 1e38}, "/extensions/KHR_lights_punctual/lights/0/intensity"),
    ({"type": "spot", "intensity": 1e20}, "/extensions/KHR_lights_punctual/lights/0/intensity"),
])
def test_punctual_intensity_errors_name_file_and_pointer(tmp_path, light, where):
    b = _builder(ies=False)
    b.add_punctual_light(light["type"], intensity=light["intensity"], color=light.get("color"))
    path = tmp_path / "khr.gltf"
    b.write(path)
    _edit(path, lambda d: d["nodes"].append({"extensions": {"KHR_lights_punctual": {"light": 0}}})
          or d["scenes"][0]["nodes"].append(len(d["nodes"]) - 1))
    e = _load_error(path)
    assert e.pointer == where and "not plausible" in e.reason
    assert str(e).startswith(f"{path}: {where}: ")


def test_a_huge_punctual_colour_is_clamped_not_folded_into_the_intensity(tmp_path):
    # colours are clamped to [0, 1] as both light specs say (scene.lights.light_color), so a huge
    # colour can no longer lift the intensity past the plausibility bound: it loads at 1e10 cd
    from ies_bake.scene import load_scene

    b = _builder(ies=False)
    b.add_punctual_light("point", intensity=1e10, color=[1e10, 1, 1])
    path = tmp_path / "khr.gltf"
    b.write(path)
    _edit(path, lambda d: d["nodes"].append({"extensions": {"KHR_lights_punctual": {"light": 0}}})
          or d["scenes"][0]["nodes"].append(len(d["nodes"]) - 1))
    s = load_scene(path)
    (lamp,) = s.lights
    assert lamp.multiplier == 1.0 and list(lamp.color) == [1.0, 1.0, 1.0]
    assert lamp.profile.intensity(np.array([[0.0, 0.0, -1.0]]))[0] == pytest.approx(1e10)
    assert any("/extensions/KHR_lights_punctual/lights/0/color" in w and "clamped" in w for w in s.warnings)


@pytest.mark.parametrize("device", ["auto", "numpy"])
def test_a_non_finite_lightmap_is_an_error_not_an_output(tmp_path, device):
    # built in memory, past the loader's bounds: 1e38 x 1e14 cd overflows float32 lux
    quad = unit_uv_quad("floor", (0, 0, 0), (1, 0, 0), (0, 1, 0))
    prof = isotropic_profile(1e14)
    s = make_scene([instance(quad)], [light(prof, (0.5, 0.5, 1.0), multiplier=1e38)])
    with pytest.raises(BakeError) as ei, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # the numpy twin's float32 cast overflows, as it should
        bake(s, BakeSettings(resolution=8, samples=1, device=device, previews=False, shadows=False,
                             inside_rays=0))
    assert ei.value.where == "instance 'floor'" and "non-finite" in ei.value.reason


def test_write_outputs_refuses_nan_before_writing_anything(tmp_path):
    img = np.ones((4, 4, 3), np.float32)
    img[1, 2, 0] = np.nan
    r = InstanceResult("wall", 0, 4, 4, img, np.ones((4, 4), np.float32), {})
    res = BakeResult(None, BakeSettings(previews=False), [r], {"seconds": {}, "lights": []})
    out = tmp_path / "out"
    with pytest.raises(BakeError) as ei:
        write_outputs(res, out)
    assert ei.value.where == "instance 'wall'" and "1 non-finite" in ei.value.reason
    assert not out.exists() or not any(out.iterdir())
    res.instances[0].irradiance = np.ones((4, 4, 3), np.float32)
    res.report["lights"] = [{"flux": float("inf")}]
    with pytest.raises(BakeError, match="non-finite number"):
        write_outputs(res, out)
    assert not out.exists() or not any(out.iterdir())


def test_json_never_holds_bare_nan():
    assert json.loads(dumps({"a": 1.5, "b": [0.0]})) == {"a": 1.5, "b": [0.0]}
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(BakeError):
            dumps({"x": [bad]}, "report.json")


def test_control_characters_are_escaped():
    e = GltfError("evil\x07.gltf", "/extensionsUsed/0", "name '\x1b[2J' \x9b bad\nline")
    s = str(e)
    assert not any(ord(c) < 32 or 0x7f <= ord(c) <= 0x9f for c in s)
    assert "\\x1b[2J" in s and "\\x07" in s and "\\x9b" in s and "\\n" in s
    assert printable("plain text, ü") == "plain text, ü"


def test_cli_bake_escapes_warnings_and_hides_runtime_warnings(base, tmp_path, capsys, monkeypatch):
    _edit(base, lambda d: d.setdefault("extensionsUsed", []).append("\x1b]0;pwned\x07EXT_x"))
    out = tmp_path / "out"
    real = cli._cmd_bake

    def noisy(args):
        warnings.warn("overflow encountered in multiply", RuntimeWarning)
        return real(args)

    monkeypatch.setattr(cli, "_cmd_bake", noisy)
    rc = cli.main(["bake", str(base), "-o", str(out), "--resolution", "8", "--samples", "1", "--device", "numpy",
                   "--no-previews"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    # warnings go to stderr, escaped; numpy's RuntimeWarning never reaches it
    for stream in (cap.out, cap.err):
        assert "\x1b" not in stream and "\x07" not in stream
    assert "\\x1b]0;pwned\\x07EXT_x" in cap.err
    assert "RuntimeWarning" not in cap.err and "overflow encountered" not in cap.err


# ------------------------------------------------------------------------------------------------
# 5, 6: wrong types at the top level, fields only the writer reads


@pytest.mark.parametrize("edit, pointer", [
    (lambda d: d.__setitem__("bufferViews", 5), "/bufferViews"),
    (lambda d: d.__setitem__("meshes", {}), "/meshes"),
    (lambda d: d.__setitem__("accessors", {}), "/accessors"),
    (lambda d: d["accessors"][0].__setitem__("type", []), "/accessors/0/type"),
    (lambda d: d.__setitem__("materials", 3), "/materials"),
    (lambda d: d.__setitem__("textures", [1]), "/textures/0"),
    (lambda d: d.__setitem__("images", "x.png"), "/images"),
    (lambda d: d.__setitem__("samplers", [[]]), "/samplers/0"),
    (lambda d: d.__setitem__("extensions", []), "/extensions"),
    (lambda d: d["extensions"].__setitem__("EXT_lights_ies", []), "/extensions/EXT_lights_ies"),
    (lambda d: d["nodes"][0].__setitem__("name", {"x": 1}), "/nodes/0/name"),
    # unused parts the baked-glTF writer copies
    (lambda d: d["bufferViews"].append({"buffer": 7, "byteLength": 4}), "/bufferViews/5/buffer"),
    (lambda d: d["bufferViews"].append({"buffer": 0, "byteLength": 4, "byteOffset": "8"}), "/bufferViews/5/byteOffset"),
    (lambda d: d["accessors"].append({"componentType": 5126, "count": 1, "type": "SCALAR", "max": [1e999]}),
     "/accessors/4/max/0"),
    (lambda d: d["accessors"].append({"componentType": 5126, "count": 1, "type": "SCALAR", "min": "0"}),
     "/accessors/4/min"),
    (lambda d: d.__setitem__("extras", {"deep": [[{"v": -1e999}]]}), "/extras/deep/0/0/v"),
    (lambda d: d.__setitem__("images", [{"uri": "../outside.png"}]), "/images/0/uri"),
    (lambda d: d.__setitem__("images", [{"uri": "missing.png"}]), "/images/0/uri"),
    (lambda d: d["extensions"]["EXT_lights_ies"]["lights"].append({"uri": "../x.ies"}),
     "/extensions/EXT_lights_ies/lights/1/uri"),
])
def test_bad_fields_are_load_time_errors(base, edit, pointer):
    _edit(base, edit)
    text = base.read_text().replace("Infinity", "1e999")  # json.dumps writes inf as Infinity
    base.write_text(text)
    assert _load_error(base).pointer == pointer


def test_images_inside_the_folder_load_and_are_copied(base, tmp_path):
    (base.parent / "tex.png").write_bytes(b"\x89PNG fake")
    _edit(base, lambda d: d.__setitem__("images", [{"uri": "tex.png"}]))
    res = bake(base, BakeSettings(resolution=8, samples=1, device="numpy", previews=False))
    write_outputs(res, tmp_path / "out")
    assert (tmp_path / "out" / "tex.png").read_bytes() == b"\x89PNG fake"


# ------------------------------------------------------------------------------------------------
# 8: environment faults


def test_unwritable_output_folder_is_detected_before_the_bake(base, tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")      # a folder below a regular file cannot be created, even by root
    bake_module = importlib.import_module("ies_bake.bake")   # the package's `bake` is the function
    monkeypatch.setattr(bake_module, "bake", lambda *a, **k: pytest.fail("baked before checking the output"))
    rc = cli.main(["bake", str(base), "-o", str(blocker / "out"), "--device", "numpy"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and f"{blocker / 'out'}: cannot write to the output folder" in err


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EFBIG, errno.EROFS])
def test_write_faults_name_the_final_file(tmp_path, monkeypatch, code):
    target = tmp_path / "report.json"
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(code, os.strerror(code))))
    with pytest.raises(OSError) as ei:
        atomic.write_text(target, "{}")
    assert ei.value.errno == code and ei.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []      # the temporary file is gone, nothing half-written


def test_exr_write_failure_is_an_oserror_naming_the_file(tmp_path, monkeypatch):
    import OpenEXR

    class Broken:
        def __init__(self, *a):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def write(self, name):
            raise RuntimeError("Failed to write pixel data to image file. No space left on device.")

    monkeypatch.setattr(OpenEXR, "File", Broken)
    with pytest.raises(OSError) as ei:
        write_exr(tmp_path / "a.exr", np.zeros((2, 2, 3), np.float32))
    assert ei.value.filename == str(tmp_path / "a.exr") and "No space left" in ei.value.strerror
    assert list(tmp_path.iterdir()) == []


def _cli(args, *, env=None, shell_prefix=""):
    cmd = " ".join([shell_prefix, sys.executable, "-m", "ies_bake.cli", *map(str, args)])
    return subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


@pytest.mark.skipif(sys.platform == "win32", reason="ulimit is POSIX")
def test_file_size_limit_gives_one_clean_line(base, tmp_path):
    # OpenCL: refused before LLVM could abort (exit 134); numpy: the EXR write fails with EFBIG
    r = _cli(["bake", base, "-o", tmp_path / "o1", "--resolution", "8"], shell_prefix="ulimit -f 64;",
             env={"POCL_CACHE_DIR": str(tmp_path / "pocl")})
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "ulimit -f" in r.stderr, r.stderr
    r = _cli(["bake", base, "-o", tmp_path / "o2", "--resolution", "128", "--device", "numpy", "--no-previews"],
             shell_prefix="ulimit -f 8;")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert str(tmp_path / "o2" / "Quad.exr") in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o2" / "Quad.exr").exists()


def test_unwritable_pocl_cache_falls_back(base, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = _cli(["bake", base, "-o", tmp_path / "o", "--resolution", "8", "--samples", "1", "--no-previews"],
             env={"POCL_CACHE_DIR": str(blocker / "pocl")})
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "Quad.exr").is_file()


# ------------------------------------------------------------------------------------------------
# 9, 10: amplification


def test_total_decoded_bytes_are_capped_before_decoding(tmp_path):
    # 40 accessors of 60 MiB each, every one under the 64 MiB per-accessor cap: 2.4 GB in all
    p = zero_accessor_asset(tmp_path / "zeros.gltf", n_acc=40, count=5_000_000)
    assert p.stat().st_size < 8000
    tracemalloc.start()
    try:
        e = _load_error(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert e.pointer.startswith("/accessors/") and "--max-decoded-mb" in e.reason
    assert peak < 1 << 20
    small = LoadLimits(max_decoded_bytes=1 << 20)
    e = _load_error(zero_accessor_asset(tmp_path / "one.gltf", n_acc=1, count=100_000), limits=small)
    assert e.pointer == "/accessors/0"


def test_instances_times_triangles_are_capped_before_instancing(tmp_path):
    p = zero_accessor_asset(tmp_path / "inst.gltf", n_acc=1, count=3_000_000, nodes=16)
    tracemalloc.start()
    try:
        e = _load_error(p, limits=LoadLimits(max_triangles=10_000_000))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert e.pointer == "/nodes/10" and "--max-triangles" in e.reason and "11000000" in e.reason
    assert peak < 1 << 20


def test_lightmap_budget_is_checked_before_the_bake(base):
    with pytest.raises(BakeError) as ei:
        bake(base, BakeSettings(resolution=4096, max_lightmap_mb=100, device="numpy"))
    assert ei.value.path == str(base) and "--max-lightmap-mb" in ei.value.reason and "512 MiB" in ei.value.reason


def test_buffer_reads_only_its_byte_length(base):
    binp = base.with_suffix(".bin")
    n = binp.stat().st_size
    with open(binp, "r+b") as f:
        f.truncate(3 << 30)          # 3 GiB, sparse: costs no disk
    tracemalloc.start()
    try:
        s = load_scene(base)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(s.asset.buffers[0]) == n and peak < 16 << 20


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_buffer_fifo_is_refused_without_blocking(base):
    binp = base.with_suffix(".bin")
    binp.unlink()
    os.mkfifo(binp)
    out = {}
    t = threading.Thread(target=lambda: out.update(e=_raises(load_scene, base)), daemon=True)
    t.start()
    t.join(20)
    assert not t.is_alive(), "reading a FIFO buffer blocked"
    e = out["e"]
    assert isinstance(e, GltfError) and e.pointer == "/buffers/0/uri" and "not a regular file" in e.reason


# ------------------------------------------------------------------------------------------------
# 12: xatlas


def test_huge_triangle_is_refused_before_xatlas(tmp_path):
    b = GltfBuilder()
    m = b.add_mesh(np.array([[0, 0, 0], [1e30, 0, 0], [0, 1e30, 0]], np.float32), indices=np.array([[0, 1, 2]]))
    b.add_node(m)
    path = tmp_path / "huge.gltf"
    b.write(path)
    e = _load_error(path, generate_uvs=True)
    assert e.pointer == "/meshes/0" and "1e+30 m" in e.reason


def test_degenerate_mesh_is_refused_before_xatlas():
    with pytest.raises(uvgen.UVGenerationError, match="zero area"):
        uvgen.generate_lightmap_uvs([(np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32))],
                                    use_cache=False)


def test_xatlas_runs_under_a_time_bound():
    g = np.stack(np.meshgrid(np.arange(60.0), np.arange(60.0)), -1).reshape(-1, 2)
    pos = np.c_[g, np.sin(g[:, 0]) * np.cos(g[:, 1])].astype(np.float32)
    i = np.arange(59)[:, None] * 60 + np.arange(59)[None, :]
    tri = np.r_[np.c_[i.ravel(), i.ravel() + 1, i.ravel() + 61], np.c_[i.ravel(), i.ravel() + 61, i.ravel() + 60]]
    with pytest.raises(uvgen.UVGenerationError, match="did not finish within"):
        uvgen._run_xatlas([(pos, tri.astype(np.uint32))], 1024, 4, timeout=0.01)
    parts = uvgen._run_xatlas([(pos, tri.astype(np.uint32))], 256, 2, timeout=120)
    assert np.array_equal(pos[parts[0].vmapping[parts[0].triangles]], pos[tri])


def _crashing_child(counter, crashes: int) -> list[str]:
    """An xatlas child that kills itself with SIGSEGV in its first ``crashes`` runs (counted in a file)."""
    code = (f"import os, signal, sys; p = {str(counter)!r}; n = int(open(p).read()) if os.path.exists(p) else 0\n"
            f"open(p, 'w').write(str(n + 1))\n"
            f"if n < {crashes}: os.kill(os.getpid(), signal.SIGSEGV)\n"
            "from ies_bake.scene.uvgen import child_main; child_main()")
    return [sys.executable, "-c", code]


def test_xatlas_child_killed_by_a_signal_is_run_again(tmp_path, monkeypatch):
    # xatlas's worker threads occasionally crash a run on 2-core machines; a rerun charts the mesh
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    tri = np.array([[0, 1, 2], [1, 3, 2]], np.uint32)
    want = uvgen._run_xatlas([(pos, tri)], 256, 2)
    counter = tmp_path / "runs"
    monkeypatch.setattr(uvgen, "_child_command", lambda: _crashing_child(counter, uvgen.XATLAS_ATTEMPTS - 1))
    got = uvgen._run_xatlas([(pos, tri)], 256, 2)
    assert int(counter.read_text()) == uvgen.XATLAS_ATTEMPTS
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a.uvs, b.uvs)
        np.testing.assert_array_equal(a.triangles, b.triangles)
    counter.unlink()
    monkeypatch.setattr(uvgen, "_child_command", lambda: _crashing_child(counter, uvgen.XATLAS_ATTEMPTS))
    with pytest.raises(uvgen.UVGenerationError, match=f"killed by SIGSEGV in each of {uvgen.XATLAS_ATTEMPTS} runs"):
        uvgen._run_xatlas([(pos, tri)], 256, 2)
    assert int(counter.read_text()) == uvgen.XATLAS_ATTEMPTS      # no run beyond the bound


def test_xatlas_child_failure_is_not_run_again(tmp_path, monkeypatch):
    counter = tmp_path / "runs"
    code = (f"p = {str(counter)!r}; import os; n = int(open(p).read()) if os.path.exists(p) else 0\n"
            "open(p, 'w').write(str(n + 1)); import sys; sys.stderr.write('ValueError: bad mesh'); sys.exit(1)")
    monkeypatch.setattr(uvgen, "_child_command", lambda: [sys.executable, "-c", code])
    with pytest.raises(uvgen.UVGenerationError, match="^ValueError: bad mesh$"):
        uvgen._run_xatlas([(np.eye(3, dtype=np.float32), np.array([[0, 1, 2]], np.uint32))], 256, 2)
    assert counter.read_text() == "1"       # an error xatlas reports is a property of the input


def test_streamed_lightmaps_are_written_as_baked_and_not_kept(tmp_path):
    from ies_bake.outputs.exr import read_exr
    from ies_bake.outputs.write import LightmapWriter

    n = 10
    quads = [instance(unit_uv_quad(f"q{k}", (2.0 * k, 0, 0), (1, 0, 0), (0, 1, 0)), name=f"q{k}", node=k)
             for k in range(n)]
    s = make_scene(quads, [light(isotropic_profile(100.0), (5.0, 0.5, 1.0))])
    st = BakeSettings(resolution=256, samples=1, device="numpy", previews=False, shadows=False, inside_rays=0)
    bake(make_scene(quads[:1], s.lights), st)      # warm the first-call caches outside the traced runs
    peaks = {}
    for mode in ("keep", "stream"):
        out = tmp_path / mode
        with (LightmapWriter(out, st) if mode == "stream" else contextlib.nullcontext()) as writer:
            tracemalloc.start()
            try:
                res = bake(s, st, on_lightmap=writer)
                peaks[mode] = tracemalloc.get_traced_memory()[1]
            finally:
                tracemalloc.stop()
            write_outputs(res, out, streamed=writer)
        if mode == "stream":
            assert all(r.irradiance is None and r.coverage is None for r in res.instances)
            assert sorted(writer.written) == sorted(f"q{k}" for k in range(n))
            assert not list(tmp_path.glob(".stream.spill-*"))      # the spill folder is gone
    for k in range(n):
        a, b = read_exr(tmp_path / "keep" / f"q{k}.exr"), read_exr(tmp_path / "stream" / f"q{k}.exr")
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.alpha, b.alpha)
        assert a.attributes["lights"] == b.attributes["lights"]
    keep, stream = (json.loads((tmp_path / m / "report.json").read_text()) for m in ("keep", "stream"))
    assert keep["instances"] == stream["instances"] and keep["lights"] == stream["lights"]
    # kept: ten dilated (256, 256, 3) + coverage (256, 256) float32 maps = 10 x 1 MiB; streamed: one
    # at a time, plus the EXR writer's contiguous channel copies (1 MiB) while it is written
    assert peaks["keep"] - peaks["stream"] > 4 * (1 << 20), peaks


def _one_baked_quad():
    q = instance(unit_uv_quad("q", (0, 0, 0), (1, 0, 0), (0, 1, 0)), name="q", node=0)
    s = make_scene([q], [light(isotropic_profile(100.0), (0.3, 0.6, 1.0))])
    st = BakeSettings(resolution=64, samples=1, device="numpy", shadows=False, inside_rays=0)
    return bake(s, st), st


def test_streamed_previews_made_side_by_side_are_the_previews(tmp_path, monkeypatch):
    from ies_bake.outputs import write as w
    from ies_bake.outputs.preview import lux_png, tonemap_png

    res, st = _one_baked_quad()
    r = res.instances[0]
    info = {"lights": [], "uv_set": 1}
    for split in (False, True):
        (tmp_path / str(split)).mkdir()
        w._write_instance(tmp_path / str(split), ("q.exr", "q.png", "q.lux.png"), r, st, info, split_previews=split)
        assert (tmp_path / str(split) / "q.png").read_bytes() == tonemap_png(r.irradiance, r.coverage)
        assert (tmp_path / str(split) / "q.lux.png").read_bytes() == lux_png("q", r.irradiance, r.coverage,
                                                                              avg=r.stats["lux_avg"])
    # the streamed writer splits them: the CLI's files are those same bytes
    with w.LightmapWriter(tmp_path / "out", st) as writer:
        writer(r, info)
        assert (writer.spill / "q.png").read_bytes() == (tmp_path / "True" / "q.png").read_bytes()
        assert (writer.spill / "q.lux.png").read_bytes() == (tmp_path / "True" / "q.lux.png").read_bytes()
    # --threads 1: the previews stay on the bake's thread
    import dataclasses

    def no_thread(*a, **k):
        raise AssertionError("a preview thread was started with threads=1")

    monkeypatch.setattr(w, "_both", no_thread)
    with w.LightmapWriter(tmp_path / "one", dataclasses.replace(st, threads=1)) as writer:
        writer(r, info)
        assert (writer.spill / "q.lux.png").read_bytes() == (tmp_path / "True" / "q.lux.png").read_bytes()


@pytest.mark.parametrize("failing", ["tonemap_png", "lux_png"])
def test_a_failing_preview_on_either_thread_is_raised_and_nothing_half_written(tmp_path, monkeypatch, failing):
    from ies_bake.outputs import write as w

    res, st = _one_baked_quad()

    def boom(*a, **k):
        raise MemoryError(f"{failing} ran out of memory")

    monkeypatch.setattr(w, failing, boom)
    with w.LightmapWriter(tmp_path / "out", st) as writer:
        with pytest.raises(MemoryError, match=failing):
            writer(res.instances[0], {"lights": [], "uv_set": 1})
        assert not (writer.spill / "q.png").exists() and not (writer.spill / "q.lux.png").exists()
        assert writer.written == []
    assert not any(t.name == "ies_bake-preview" for t in threading.enumerate())    # joined, not left running
