"""The on-disk cache of built OpenCL programs (ies_bake.device.program_cache): a program loaded
from it computes bit-identical results to one built from source; every damaged, foreign or
unwritable cache falls back to a source build without failing."""
from __future__ import annotations

import numpy as np
import pytest

from ies_bake.device import program_cache
from ies_bake.device.opencl import OpenCLBackend
from ies_bake.device.pack import pack_lights
from ies_bake.device.runner import BUILD_OPTIONS, Runner, kernel_source
from ies_bake.photometry import make_profile


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv(program_cache.CACHE_ENV, str(folder))
    return folder


def _inputs(seed=0, k=3000, n_lights=5):
    rng = np.random.default_rng(seed)
    v = np.linspace(0, 180, 19)
    h = np.linspace(0, 360, 13)
    cd = rng.uniform(0, 400, (h.size, v.size))
    cd[-1] = cd[0]
    prof = make_profile(v, h, cd, photometric_type="C")
    from types import SimpleNamespace

    lights = [SimpleNamespace(position=rng.uniform(-2, 2, 3), world_from_light=np.eye(3),
                              multiplier=float(rng.uniform(0.5, 2)), color=rng.uniform(0.2, 1, 3),
                              profile=prof) for _ in range(n_lights)]
    grid = prof.to_grid(32)
    pack = pack_lights(lights, lambda _l: grid)
    pos = rng.uniform(-3, 3, (k, 3)).astype(np.float32)
    nrm = rng.normal(size=(k, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1)[:, None]).astype(np.float32)
    return pack, pos, nrm


def _run_kernels(runner: Runner):
    """Contribution, shadow rays and accumulation outputs of one small tile on ``runner``."""
    pack, pos, nrm = _inputs()
    be = OpenCLBackend(pack, runner=runner)
    be.load_samples(pos, nrm, nrm)
    contrib = be.contribution().copy()
    k = pos.shape[0]
    rays = [np.array(a, copy=True) for a in be.shadow_rays(np.arange(k, dtype=np.int32), 1e-4)]
    acc = be.accumulate(np.arange(0, k + 1, 3, dtype=np.int32)[: k // 3 + 1], np.ones(k, bool), contrib)
    acc = [np.array(a, copy=True) for a in (acc if isinstance(acc, tuple) else (acc,))]
    be.close()
    return [contrib, *rays, *acc]


def test_binary_cache_round_trip_is_bit_identical(cache):
    src = Runner()
    assert src.program_origin == "source"            # the cache folder is empty
    assert not cache.exists()                        # a bake only reads the cache
    expected = _run_kernels(src)                     # launched: the binary holds the machine code
    path = program_cache.store_program(src)
    assert path is not None and path.is_file() and path.parent.parent == cache
    assert path.name == f"{program_cache.program_key(src.device, kernel_source(), BUILD_OPTIONS)}.bin"
    again = program_cache.store_program(src)         # an existing valid entry is kept, not refetched
    assert again == path
    hit = Runner()
    assert hit.program_origin == "binary cache" and hit.description["program"] == "binary cache"
    assert set(hit.kernels) == set(src.kernels)
    got = _run_kernels(hit)
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()             # same program, same bits


def test_damaged_entry_is_removed_and_source_built(cache):
    src = Runner()
    _run_kernels(src)
    path = program_cache.store_program(src)
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF                                 # checksum no longer matches
    path.write_bytes(bytes(data))
    r = Runner()
    assert r.program_origin == "source"
    assert not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a cache file")            # wrong magic, truncated
    assert Runner().program_origin == "source" and not path.exists()


def test_foreign_binary_is_refused_by_the_driver_and_source_built(cache):
    """A file whose checksum holds but whose payload is no program for this device (as from
    another device or a driver that changed its format) goes to the driver, which refuses it."""
    src = Runner()
    key = src.program_key
    path = program_cache.store_binary(key, b"\x7fELF this is no PoCL program binary" * 8)
    assert path is not None and program_cache.load_binary(key) is not None
    r = Runner()
    assert r.program_origin == "source"
    assert not path.exists()
    np.testing.assert_array_equal(_run_kernels(r)[0], _run_kernels(src)[0])


def test_unwritable_or_disabled_cache_never_fails(tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("the cache folder cannot be created under a file")
    monkeypatch.setenv(program_cache.CACHE_ENV, str(blocker / "cache"))
    r = Runner()
    assert r.program_origin == "source"
    _run_kernels(r)
    assert program_cache.store_program(r) is None
    assert program_cache.prebuild() is None
    monkeypatch.setenv(program_cache.CACHE_ENV, "")
    assert program_cache.cache_dir() is None and program_cache.entry_path("0" * 64) is None
    assert program_cache.store_binary("0" * 64, b"x") is None
    assert Runner().program_origin == "source"


def test_cache_dir_defaults(monkeypatch, tmp_path):
    monkeypatch.delenv(program_cache.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert program_cache.cache_dir() == tmp_path / "xdg" / "ies_bake"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert program_cache.cache_dir() == tmp_path / "home" / ".cache" / "ies_bake"


def test_key_covers_source_options_and_device():
    r = Runner()
    base = program_cache.program_key(r.device, kernel_source(), BUILD_OPTIONS)
    assert base == r.program_key and len(base) == 64
    assert program_cache.program_key(r.device, kernel_source() + "\n", BUILD_OPTIONS) != base
    assert program_cache.program_key(r.device, kernel_source(), BUILD_OPTIONS[:-1]) != base

    class Other:        # the same device as seen through another driver version
        def __init__(self, d):
            self.platform, self.name, self.version = d.platform, d.name, d.version
            self.driver_version, self.vendor_id = d.driver_version + "x", d.vendor_id

    assert program_cache.program_key(Other(r.device), kernel_source(), BUILD_OPTIONS) != base
