"""The amplification inputs are refused cheaply: in a child process whose address space is capped
(RLIMIT_AS, 1 GiB: the interpreter, numpy and ies_bake take ~120 MiB of it), each input that would
otherwise allocate gigabytes ends as its clean error, within a few seconds, instead of a
MemoryError or an out-of-memory kill."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from bake_helpers import zero_accessor_asset

resource = pytest.importorskip("resource")

LIMIT = 1 << 30

CHILD = textwrap.dedent(r'''
    import json, os, resource, sys, time
    from pathlib import Path
    resource.setrlimit(resource.RLIMIT_AS, (AS_BYTES, AS_BYTES))
    import numpy as np
    from ies_bake.bake import bake
    from ies_bake.errors import IesBakeError
    from ies_bake.photometry import read_ies
    from ies_bake.scene import load_scene
    from ies_bake.scene.gltf_builder import GltfBuilder
    from ies_bake.settings import BakeSettings

    d = Path(sys.argv[1])

    def ies(name, nv, nh, values):
        head = f"IESNA:LM-63-2002\n[TEST] t\nTILT=NONE\n1 -1 1 {nv} {nh} 1 2 0 0 0\n1 1 0\n"
        angles = " ".join(str(180 * i / (nv - 1)) for i in range(nv)) + "\n"
        angles += " ".join(str(360 * i / (nh - 1)) for i in range(nh)) + "\n"
        (d / name).write_bytes(head.encode() + angles.encode() + b"1 " * values)
        return d / name

    b = GltfBuilder()
    m = b.add_mesh(np.array([[0, 0, 0], [1e30, 0, 0], [0, 1e30, 0]], np.float32), indices=np.array([[0, 1, 2]]))
    b.add_node(m)
    b.write(d / "huge_triangle.gltf")
    quad = GltfBuilder()
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    qm = quad.add_mesh(p, uv1=p[:, :2], indices=np.array([[0, 1, 2], [0, 2, 3]]))
    for k in range(16):
        quad.add_node(qm, translation=(2 * k, 0, 0))
    quad.write(d / "quads.gltf")

    def peak_rss_mib():
        # this process's own peak: VmHWM is reset by exec, while ru_maxrss keeps the peak of the
        # forked parent (pytest, hundreds of MB late in a suite) across exec
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmHWM:"):
                        return int(line.split()[1]) / 1024
        except OSError:
            pass
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    cases = {
        "decoded bytes": lambda: load_scene(d / "zeros.gltf"),          # written by the test
        "instances x triangles": lambda: load_scene(d / "inst.gltf"),
        "ies file bytes": lambda: read_ies(ies("big.ies", 5000, 5000, 25_000_000)),
        "ies table values": lambda: read_ies(ies("table.ies", 2000, 2000, 4_000_000)),
        "lightmap memory": lambda: bake(d / "quads.gltf", BakeSettings(resolution=16384, device="numpy")),
        "xatlas geometry": lambda: load_scene(d / "huge_triangle.gltf", generate_uvs=True),
    }
    out = {}
    for name, fn in cases.items():
        t0 = time.perf_counter()
        try:
            fn()
            out[name] = {"outcome": "accepted"}
        except IesBakeError as e:
            out[name] = {"outcome": type(e).__name__, "message": str(e)}
        except MemoryError:
            out[name] = {"outcome": "MemoryError"}
        out[name]["seconds"] = time.perf_counter() - t0
        out[name]["max_rss_mib_after"] = peak_rss_mib()
    out["max_rss_mib"] = peak_rss_mib()
    print(json.dumps(out))
''').replace("AS_BYTES", str(LIMIT))


def test_amplification_inputs_are_refused_under_a_1_gib_address_space(tmp_path):
    zero_accessor_asset(tmp_path / "zeros.gltf", n_acc=40, count=5_000_000, nodes=40)
    zero_accessor_asset(tmp_path / "inst.gltf", n_acc=1, count=3_000_000, nodes=64)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "IES_BAKE_CACHE": str(tmp_path / "uv")}
    r = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path)], capture_output=True, text=True, timeout=300,
                       env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    expect = {
        "decoded bytes": ("GltfError", "--max-decoded-mb"),
        "instances x triangles": ("GltfError", "--max-triangles"),
        "ies file bytes": ("IESParseError", "--max-ies-values"),
        "ies table values": ("IESParseError", "--max-ies-values"),
        "lightmap memory": ("BakeError", "--max-lightmap-mb"),
        "xatlas geometry": ("GltfError", "beyond the"),
    }
    for name, (kind, words) in expect.items():
        got = out[name]
        assert got["outcome"] == kind and words in got["message"], (name, got)
        assert got["seconds"] < 20, (name, got)
    assert out["max_rss_mib"] < 512, out
