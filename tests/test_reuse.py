"""Re-bakes of the same geometry (ies_bake.reuse): the buried-sample masks and texel areas kept
from an earlier bake give exactly what computing them again gives, and any change to what they
depend on computes them again. Plus the bounded memo (ies_bake.memo) every kept result lives in.

Each re-bake is compared with a cold bake of the same scene and settings after reuse.clear(),
never with the earlier bake's own output alone: a kept result that was wrong for the new scene
would differ from the cold bake."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from bake_helpers import instance, light, scene
from thread_helpers import run_on_threads
from ies_bake import BakeSettings, bake, reuse
from ies_bake.memo import BoundedMemo
from ies_bake.photometry import isotropic_profile, make_profile
from ies_bake.scene.shapes import box, panel

ISO = isotropic_profile(300.0)


def _settings(**kw):
    base = dict(resolution=64, samples=1, padding=0, device="auto", previews=False)
    base.update(kw)
    return BakeSettings(**base)


def _scene(box_x=0.0, lights=None):
    """A 4 x 4 m floor cut by a 1 m box half sunk into it: the floor texels inside the box are
    buried (the box's inner faces surround them), the rest are not."""
    floor = instance(panel("floor", (-2.0, 0.0, 2.0), (4.0, 0.0, 0.0), (0.0, 0.0, -4.0), 4, 4))
    cube = instance(box("cube", (box_x, 0.0, 0.0), (1.0, 1.0, 1.0)), node=1)
    lights = lights if lights is not None else [light(ISO, (0.5, 2.5, 0.7))]
    return scene([floor, cube], lights)


def _same(a, b):
    for x, y in zip(a.instances, b.instances, strict=True):
        assert np.array_equal(x.irradiance, y.irradiance), x.name
        assert np.array_equal(x.coverage, y.coverage), x.name
        for k in ("lux_min", "lux_max", "lux_avg", "area_m2", "u0", "invalid_samples", "samples"):
            assert x.stats[k] == y.stats[k], (x.name, k)


pytestmark = pytest.mark.reuse       # conftest.cold_bakes leaves reuse on for these tests


@pytest.fixture(autouse=True)
def _empty_memo(tmp_path, monkeypatch):
    """Nothing kept in memory, and a disk cache of this test's own ($IES_BAKE_CACHE_DIR/geometry)."""
    assert reuse.enabled()
    monkeypatch.setenv("IES_BAKE_CACHE_DIR", str(tmp_path / "cache"))
    reuse.clear()
    yield
    reuse.clear()


def _cold(sc, settings):
    """A bake of ``sc`` that computes everything (nothing in memory, the disk cache left out)."""
    reuse.clear()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(reuse.DISK_ENV, "0")
        return bake(sc, settings, progress=False)


def test_rebake_reuses_the_geometry_pass_exactly():
    sc, st = _scene(), _settings()
    first = bake(sc, st, progress=False)
    r1 = first.report
    assert r1["invalid_samples"] > 0 and r1["inside_rays"] > 0 and r1["inside_samples_reused"] == 0
    again = bake(sc, st, progress=False)
    r2 = again.report
    assert r2["inside_samples_reused"] == r2["samples"] == r1["samples"]
    assert r2["inside_rays"] == 0 and r2["inside_samples_skipped"] == 0
    assert r2["invalid_samples"] == r1["invalid_samples"]
    _same(again, first)
    geo = reuse.geometry_key(sc)
    for i, r in enumerate(first.instances):
        assert reuse.areas_key(geo, i, r.width, r.height) in reuse.MEMO


def test_edited_lights_reuse_and_match_a_cold_bake():
    """The designer's loop: same geometry, other lights (moved, another profile, one more)."""
    st = _settings()
    bake(_scene(), st, progress=False)
    beam = make_profile([0.0, 30.0, 60.0, 90.0], [0.0], [900.0, 700.0, 100.0, 0.0])
    edited = _scene(lights=[light(ISO, (-0.8, 2.0, 0.3)), light(beam, (1.0, 2.2, -1.0), name="beam", key=1)])
    warm = bake(edited, st, progress=False)
    assert warm.report["inside_samples_reused"] == warm.report["samples"]
    assert warm.report["inside_rays"] == 0
    _same(warm, _cold(edited, st))


def test_moved_geometry_is_computed_again():
    st = _settings()
    before = bake(_scene(), st, progress=False)
    moved = _scene(box_x=1.75)          # the box now hangs over the floor's edge: fewer buried texels
    warm = bake(moved, st, progress=False)
    assert warm.report["inside_samples_reused"] == 0 and warm.report["inside_rays"] > 0
    assert warm.report["invalid_samples"] != before.report["invalid_samples"]
    _same(warm, _cold(moved, st))


def test_geometry_edited_in_place_is_seen():
    st = _settings()
    sc = _scene()
    bake(sc, st, progress=False)
    key = reuse.geometry_key(sc)
    cube = sc.instances[1]
    cube.positions[:, 0] += np.float32(1.75)     # the same arrays, new values
    assert reuse.geometry_key(sc) != key
    warm = bake(sc, st, progress=False)
    assert warm.report["inside_samples_reused"] == 0
    _same(warm, _cold(sc, st))


@pytest.mark.parametrize("change", [dict(inside_rays=4), dict(samples=2), dict(resolution=48),
                                    dict(tile_size=1024)])
def test_other_settings_are_computed_again(change):
    sc = _scene()
    bake(sc, _settings(), progress=False)
    st = _settings(**change)
    warm = bake(sc, st, progress=False)
    r = warm.report
    if change.get("tile_size"):
        # other bands: the first band's rows differ, so its masks are not taken
        assert r["inside_samples_reused"] < r["samples"]
    else:
        assert r["inside_samples_reused"] == 0
    _same(warm, _cold(sc, st))


def test_kept_masks_do_not_depend_on_the_tiles(monkeypatch):
    """Masks kept from a bake with one tile per band serve a bake that splits each band into
    small tiles (as more lights do), and give what that bake computes cold."""
    bake_module = sys.modules["ies_bake.bake"]
    sc, st = _scene(), _settings()
    bake(sc, st, progress=False)
    monkeypatch.setattr(bake_module, "tile_limit", lambda settings, lights: 300)
    warm = bake(sc, st, progress=False)
    assert warm.report["tiles"] > 4 and warm.report["inside_samples_reused"] == warm.report["samples"]
    _same(warm, _cold(sc, st))


def test_reuse_can_be_turned_off():
    sc, st = _scene(), _settings()
    bake(sc, st, progress=False)
    assert len(reuse.MEMO) > 0
    assert reuse.set_enabled(False) is True and not reuse.enabled()
    try:
        assert len(reuse.MEMO) == 0                                  # what was kept is dropped
        r = bake(sc, st, progress=False).report
        assert r["inside_samples_reused"] == 0 and r["inside_rays"] > 0 and len(reuse.MEMO) == 0
    finally:
        reuse.set_enabled(True)


def test_no_inside_test_keeps_no_masks():
    sc = _scene()
    bake(sc, _settings(inside_rays=0), progress=False)
    r = bake(sc, _settings(inside_rays=0), progress=False).report
    assert r["inside_samples_reused"] == 0 and r["invalid_samples"] == 0


def test_kept_arrays_are_read_only_and_bounded(monkeypatch):
    sc, st = _scene(), _settings()
    monkeypatch.setattr(reuse, "MEMO", BoundedMemo(4096, 20_000))     # room for the masks, not the areas
    bake(sc, st, progress=False)
    assert reuse.MEMO.nbytes <= 20_000 and len(reuse.MEMO) > 0
    geo = reuse.geometry_key(sc)
    assert reuse.areas_key(geo, 0, 64, 64) not in reuse.MEMO           # 32 KB of float64: too big
    warm = bake(sc, st, progress=False)
    assert warm.report["inside_samples_reused"] == warm.report["samples"]
    _same(warm, _cold(sc, st))


# -- the memo --------------------------------------------------------------------------------

def test_memo_evicts_oldest_by_count_and_bytes():
    m = BoundedMemo(3, 100)
    for k in range(5):
        m.put(k, np.zeros(10, np.uint8))
    assert len(m) == 3 and [k in m for k in range(5)] == [False, False, True, True, True]
    m.put("big", np.zeros(80, np.uint8))        # the count evicts 2; then 20 + 80 fits in 100
    assert [k in m for k in (2, 3, 4, "big")] == [False, True, True, True] and m.nbytes == 100
    m.put("more", np.zeros(15, np.uint8))       # 100 + 15 > 100: the oldest go until it fits
    assert [k in m for k in (3, 4, "big", "more")] == [False, False, True, True] and m.nbytes == 95
    m.put("huge", np.zeros(101, np.uint8))      # larger than the bound on its own: not kept
    assert "huge" not in m and m.nbytes == 95
    m.put("more", np.zeros(5, np.uint8))        # replacing a key replaces its bytes
    assert m.nbytes == 85 and m.get("more").shape == (5,)
    m.clear()
    assert len(m) == 0 and m.nbytes == 0 and m.get(4) is None


def test_memo_values_are_read_only():
    m = BoundedMemo(4)
    a = m.put("a", np.arange(4.0))
    with pytest.raises(ValueError):
        a[0] = 1.0
    t = m.put("t", (np.zeros(2), np.ones(3), "label"))
    assert not t[0].flags.writeable and not t[1].flags.writeable
    with pytest.raises(ValueError):
        BoundedMemo(0)


def test_memo_is_consistent_across_threads():
    m = BoundedMemo(8, 8 * 64)

    def work(offset):
        for i in range(400):
            k = (i + offset) % 20
            v = m.get(k)
            if v is None:
                m.put(k, np.full(64, k, np.uint8))
            else:
                assert v.shape == (64,) and int(v[0]) == k
            assert m.nbytes <= 8 * 64 and len(m) <= 8

    run_on_threads(work)
    assert m.nbytes == 64 * len(m)


# -- the disk cache ----------------------------------------------------------------------------

@pytest.fixture
def disk(tmp_path):
    """This test's geometry cache folder (see _empty_memo)."""
    return tmp_path / "cache" / "geometry"


def test_a_later_process_reuses_the_disk_cache(disk):
    sc, st = _scene(), _settings()
    first = bake(sc, st, progress=False)
    files = sorted(disk.glob("*.bin"))
    assert files                                    # the masks of every band, the areas of each map
    reuse.clear()                                   # as a new process: nothing in memory
    again = bake(sc, st, progress=False)
    assert again.report["inside_samples_reused"] == again.report["samples"] and again.report["inside_rays"] == 0
    _same(again, first)
    _same(again, _cold(sc, st))


def test_damaged_or_foreign_entries_are_misses(disk, monkeypatch):
    sc, st = _scene(), _settings()
    bake(sc, st, progress=False)
    files = sorted(disk.glob("*.bin"))
    victim = files[0]
    data = bytearray(victim.read_bytes())
    data[-1] ^= 0xFF                                # one flipped bit of the compressed payload
    victim.write_bytes(bytes(data))
    reuse.clear()
    r = bake(sc, st, progress=False)
    assert victim.exists()                          # rewritten by the bake that missed it
    assert victim.read_bytes() != bytes(data)
    _same(r, _cold(sc, st))
    # another ies_bake (its sources digest differently) never reads these entries
    monkeypatch.setattr(reuse, "_CODE", b"another version")
    reuse.clear()
    r = bake(sc, st, progress=False)
    assert r.report["inside_samples_reused"] == 0 and r.report["inside_rays"] > 0


def test_disk_cache_off_and_unwritable(disk, monkeypatch, tmp_path):
    sc, st = _scene(), _settings()
    monkeypatch.setenv(reuse.DISK_ENV, "0")
    bake(sc, st, progress=False)
    assert not disk.exists()
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("IES_BAKE_CACHE_DIR", str(blocker))          # the folder cannot be made
    monkeypatch.setenv(reuse.DISK_ENV, "1")
    reuse.clear()
    r = bake(sc, st, progress=False)
    _same(r, _cold(sc, st))


def test_disk_cache_is_one_file_per_geometry_and_bounded(disk, monkeypatch):
    bake(_scene(), _settings(), progress=False)
    files = list(disk.glob("*.bin"))
    assert len(files) == 1                          # every band's masks and both maps' areas
    one = files[0].stat().st_size
    bake(_scene(), _settings(resolution=48), progress=False)      # other settings: the same file grows
    assert list(disk.glob("*.bin")) == files and files[0].stat().st_size > one
    bound = 3 * files[0].stat().st_size
    monkeypatch.setattr(reuse, "MAX_DISK_BYTES", bound)
    for x in (0.5, 1.0, 1.25, 1.75):                 # four more geometries, a file each
        bake(_scene(box_x=x), _settings(), progress=False)
    sizes = [p.stat().st_size for p in disk.glob("*.bin")]
    assert 1 <= len(sizes) < 5 and sum(sizes) <= bound


@pytest.mark.parametrize("value", [np.array([True, False, True] * 7), np.zeros((0,), bool),
                                   np.arange(12.5, step=0.5).reshape(5, 5), np.zeros((3, 0))])
def test_entries_round_trip(value):
    back = reuse._decode(reuse._encode(value))
    assert back.dtype == value.dtype and back.shape == value.shape and np.array_equal(back, value)


@pytest.mark.parametrize("payload", [b"", b"\x05\x00\x00\x00{}", b"\x02\x00\x00\x00{}" + b"x" * 40,
                                     reuse._encode(np.ones(9, bool))[:-3]])
def test_garbage_entries_decode_to_nothing(payload):
    assert reuse._decode(payload) is None


def test_cli_rebake_reads_the_geometry_pass_from_disk(tmp_path):
    """Two `ies-bake bake` processes on one scene: the second takes every mask and the areas from
    the disk cache and writes the same lightmap, bit for bit, as the first and as a cold process."""
    import importlib.util
    import json
    import os
    import subprocess
    from pathlib import Path

    from ies_bake import read_exr

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "scenes.py"
    spec = importlib.util.spec_from_file_location("ies_bake_bench_scenes", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("ies_bake_bench_scenes", mod)
    spec.loader.exec_module(mod)
    room = tmp_path / "room.gltf"
    mod.write_room_gltf(room, triangles=600, lights=2)

    def run(out, env=None):
        r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(room), "-o", str(out),
                            "--resolution", "64", "--samples", "1", "--no-previews", "--no-viewer"],
                           capture_output=True, text=True, timeout=300, env=env)
        assert r.returncode == 0, r.stderr
        return json.loads((out / "report.json").read_text())

    first, second = run(tmp_path / "a"), run(tmp_path / "b")
    cold = run(tmp_path / "c", {**os.environ, reuse.DISK_ENV: "0"})
    assert first["inside_samples_reused"] == 0 and first["inside_rays"] > 0 and first["invalid_samples"] > 0
    assert second["inside_samples_reused"] == second["samples"] and second["inside_rays"] == 0
    assert cold["inside_samples_reused"] == 0
    for inst in first["instances"]:
        a = read_exr(tmp_path / "a" / inst["exr"])
        for other in ("b", "c"):
            b = read_exr(tmp_path / other / inst["exr"])
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.alpha, b.alpha), (inst["name"], other)
    assert [i["lux_avg"] for i in second["instances"]] == [i["lux_avg"] for i in first["instances"]]


def test_the_code_digest_is_that_of_the_code_loaded(tmp_path):
    """Taken at import: a process that loaded ies_bake before a source file changed keeps filing
    its results under its own code's digest, and a process started after the change gets another
    digest (it once took the digest at the first lookup, so old code's results went under the
    new code's name)."""
    import os
    import subprocess
    from pathlib import Path

    digest = [sys.executable, "-c", "import ies_bake.reuse as r; print(r._code_version().hex())"]
    loaded = reuse._code_version()
    src = Path(reuse.__file__)
    st = src.stat()
    try:
        os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))     # as an edit or a reinstall does
        assert reuse._code_version() == loaded
        after = subprocess.run(digest, capture_output=True, text=True, timeout=120).stdout.strip()
        assert after and after != loaded.hex()
    finally:
        os.utime(src, ns=(st.st_atime_ns, st.st_mtime_ns))
    again = subprocess.run(digest, capture_output=True, text=True, timeout=120).stdout.strip()
    assert again == loaded.hex()


def test_a_well_formed_file_with_wrong_entries_is_a_miss(disk):
    """Entries that pass the file's checksum but are not what the key's result is (JSON's
    Infinity as a shape, a float mask, areas of another size) are misses, never a crash."""
    import json as _json

    sc, st = _scene(), _settings()
    bake(sc, st, progress=False)
    f = next(disk.glob("*.bin"))
    entries = reuse._unpack(reuse.read_checked(f, reuse.MAGIC))
    keys = [_json.loads(k) for k in entries]
    inside = next(k for k in keys if k[0] == "inside")
    areas = next(k for k in keys if k[0] == "areas")
    head = b'{"dtype": "bool", "shape": [Infinity]}'
    bad = {_json.dumps(inside): len(head).to_bytes(4, "little") + head + b"x",
           _json.dumps(areas): reuse._encode(np.zeros((3, 3)))}
    reuse.write_checked(f, reuse.MAGIC, reuse._pack(bad))
    reuse.clear()
    assert reuse.load(tuple(inside)) is None and reuse.load(tuple(areas)) is None
    r = bake(sc, st, progress=False)
    _same(r, _cold(sc, st))


def test_memo_makes_nested_arrays_read_only():
    """The UV memo's value is a list of ChartedPrimitive objects: their arrays too."""
    from ies_bake.scene.uvgen import ChartedPrimitive

    m = BoundedMemo(4)
    part = ChartedPrimitive(np.arange(3, dtype=np.uint32), np.zeros((1, 3), np.uint32), np.zeros((3, 2), np.float32))
    m.put("uv", [part])
    assert not any(a.flags.writeable for a in (part.vmapping, part.triangles, part.uvs))
    assert m.nbytes == part.vmapping.nbytes + part.triangles.nbytes + part.uvs.nbytes


def test_a_long_lived_process_holds_only_a_few_geometries_files(disk, monkeypatch):
    """The files read or written are kept for the last few geometries only; an evicted one is
    read again when its geometry comes back."""
    monkeypatch.setattr(reuse, "_BUNDLES_MAX", 3)
    for x in (0.0, 0.25, 0.5, 0.75, 1.0, 1.25):
        bake(_scene(box_x=x), _settings(inside_rays=2, resolution=32), progress=False)
        assert len(reuse._BUNDLES) <= 3
    assert len(list(disk.glob("*.bin"))) == 6
    reuse.MEMO.clear()                               # the first geometry's results: only on disk now
    assert reuse.geometry_key(_scene(box_x=0.0)).hex() not in reuse._BUNDLES
    r = bake(_scene(box_x=0.0), _settings(inside_rays=2, resolution=32), progress=False)
    assert r.report["inside_samples_reused"] == r.report["samples"]
