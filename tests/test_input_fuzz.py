"""Seeded mutation fuzzing of the two parsers and the baked-glTF writer.

Each case mutates a valid input (IES: tokens and lines of the bundled profiles; glTF: any value,
key or array item of a small scene with meshes, an IES and a KHR light) and asserts that the only
outcomes are a profile / Scene with finite results, or IESParseError / GltfError; a scene that loads
must also be written back without error (no late crash in the writer). Case ``i`` is generated from
``SeedSequence([SEED, i])`` alone, so a failure names a case that reproduces by itself.

The loops stop at a fixed number of cases or after IES_BAKE_FUZZ_SECONDS (default 60) seconds in
all, whichever comes first, so the suite stays bounded on a busy machine.
"""
from __future__ import annotations

import copy
import json
import os
from pathlib import Path
import time

import numpy as np
import pytest

from ies_bake.errors import GltfError, IESParseError
from ies_bake.photometry import isotropic_profile, read_ies
from ies_bake.scene.build import build_scene
from ies_bake.scene.gltf_baked import write_baked_gltf
from ies_bake.scene.gltf_builder import GltfBuilder
from ies_bake.scene.gltf_read import parse_asset
from ies_bake.scene.model import Scene

SEED = 20261218
BUDGET = float(os.environ.get("IES_BAKE_FUZZ_SECONDS") or 60.0)
PROFILES = sorted((Path(__file__).resolve().parents[1] / "ies_bake" / "data" / "profiles").glob("*.ies"))

# Values that broke earlier versions or sit on a boundary: poles +- the angle tolerance, huge and
# tiny magnitudes, overflowing products, counts near the table limit.
NUMBERS = ["0", "-0", "1", "-1", "2", "90", "180", "180.001", "-90.001", "90.001", "360", "720.5", "-360.5",
           "4611686018427387904", "1e300", "-1e300", "1e308", "1e-320", "3.4e38", "1e15", "1e16", "0.5",
           "1000000", "1001", "65535", "1e6", "-1e-9", "7", "0.0009"]
JUNK = ["nan", "inf", "-inf", "1e999", "0x10", "1_0", "abc", "[MORE]", "TILT=INCLUDE", "\x1b[2J", "\x07", ","]


def _deadline(share: float) -> float:
    return time.monotonic() + BUDGET * share


# ------------------------------------------------------------------------------------------------
# IES


def _mutate_ies(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    text = data.decode("latin-1")
    lines = text.split("\n")
    tilt = next(i for i, l in enumerate(lines) if l.strip().upper().startswith("TILT"))
    notes = []
    for _ in range(int(rng.integers(1, 4))):
        kind = int(rng.integers(0, 7))
        if kind <= 3:     # replace one number after TILT, mostly in the header records
            li = int(rng.integers(tilt + 1, min(len(lines), tilt + 4) if kind < 2 else len(lines)))
            toks = lines[li].split()
            if not toks:
                continue
            k = int(rng.integers(0, len(toks)))
            pool = NUMBERS if kind != 3 else JUNK
            toks[k] = pool[int(rng.integers(0, len(pool)))]
            lines[li] = " ".join(toks)
            notes.append(f"line {li + 1} token {k} -> {toks[k]!r}")
        elif kind == 4:   # drop a line
            li = int(rng.integers(0, len(lines)))
            notes.append(f"drop line {li + 1}")
            del lines[li]
        elif kind == 5:   # duplicate a line
            li = int(rng.integers(0, len(lines)))
            lines.insert(li, lines[li])
            notes.append(f"duplicate line {li + 1}")
        else:             # truncate
            cut = int(rng.integers(0, len(text)))
            notes.append(f"truncate at char {cut}")
            return "\n".join(lines).encode("latin-1", "replace")[:cut], "; ".join(notes)
    return "\n".join(lines).encode("latin-1", "replace"), "; ".join(notes)


def test_ies_mutations_end_in_a_finite_profile_or_a_parse_error():
    assert PROFILES, "bundled profiles missing"
    originals = [p.read_bytes() for p in PROFILES]
    dirs = np.random.default_rng(0).normal(size=(64, 3))
    deadline = _deadline(0.4)
    done = accepted = 0
    for i in range(10000):
        if time.monotonic() > deadline:
            break
        rng = np.random.default_rng(np.random.SeedSequence([SEED, i]))
        src = int(rng.integers(0, len(originals)))
        data, what = _mutate_ies(originals[src], rng)
        case = f"IES case {i} ({PROFILES[src].name}: {what})"
        try:
            p = read_ies(data, name="fuzz.ies")
        except IESParseError as e:
            assert e.reason and (e.line is None or e.line >= 1), case
        except Exception as e:  # anything else is a bug in the parser
            pytest.fail(f"{case}: {type(e).__name__}: {e}")
        else:
            accepted += 1
            flux = p.total_flux()
            assert np.isfinite(flux) and flux >= 0.0, f"{case}: flux {flux}"
            cd = p.intensity(dirs)
            assert np.all(np.isfinite(cd)) and np.all(cd >= 0.0), case
            grid = p.to_grid(16).values
            assert np.all(np.isfinite(grid)) and np.all(grid >= 0.0), case
        done += 1
    assert done >= 200 and accepted >= 10, (done, accepted)


# ------------------------------------------------------------------------------------------------
# glTF

VALUES = [None, True, False, 0, -1, 1, 2, 3, 7, 2 ** 31, 2 ** 62, 0.5, -0.5, 3.4e38, -3.4e38, 1e-45, 1e999,
          "", "x", "../escape.bin", "http://example.com/a.bin", "data:,", "\x1b[2J\x07", "VEC3", "SCALAR",
          [], [0], [0, 0, 0], [1e999], [[]], {}, {"a": 1}, {"buffer": 9}, 5126, 5123, 34962]


def _scene_doc(folder: Path) -> tuple[dict, bytes]:
    b = GltfBuilder()
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    m = b.add_mesh(p, np.tile([0, 0, 1], (4, 1)), uv1=p[:, :2], indices=np.array([[0, 1, 2], [0, 2, 3]]),
                   name="Quad")
    b.add_node(m, name="Quad")
    b.add_node(m, name="Quad2", translation=(0, 0, 1), scale=(2, 1, 1))
    lp = b.add_ies_profile(isotropic_profile(50.0), embed="bufferView")
    b.add_node(light=lp, translation=(0.5, 0.5, 2))
    k = b.add_punctual_light("point", intensity=10.0)
    b.add_node(light=k, translation=(0.5, 0.5, 3))
    b.write(folder / "base.gltf", embed_buffers=True)
    doc = json.loads((folder / "base.gltf").read_text())
    return doc, b"x" * 8


def _slots(value, out: list, ptr=()):
    """Every (container, key) pair under ``value``, in document order."""
    if isinstance(value, dict):
        for k, v in value.items():
            out.append((value, k, ptr + (k,)))
            _slots(v, out, ptr + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.append((value, i, ptr + (i,)))
            _slots(v, out, ptr + (i,))
    return out


def _mutate_doc(doc: dict, rng: np.random.Generator) -> tuple[dict, str]:
    doc = copy.deepcopy(doc)
    notes = []
    for _ in range(int(rng.integers(1, 4))):
        slots = _slots(doc, [])
        # skip the data URI itself most of the time: mutating it only exercises base64 errors
        container, key, ptr = slots[int(rng.integers(0, len(slots)))]
        kind = int(rng.integers(0, 6))
        if kind <= 3:
            v = VALUES[int(rng.integers(0, len(VALUES)))]
            container[key] = copy.deepcopy(v)
            notes.append(f"{'/'.join(map(str, ptr))} = {v!r}")
        elif kind == 4:
            if isinstance(container, dict):
                del container[key]
            else:
                container.pop(key)
            notes.append(f"delete {'/'.join(map(str, ptr))}")
        elif isinstance(container, list):
            container.append(copy.deepcopy(container[key]))
            notes.append(f"append a copy of {'/'.join(map(str, ptr))}")
    return doc, "; ".join(notes)


def _finite_scene(s: Scene) -> bool:
    arrays = [a for inst in s.instances for a in (inst.positions, inst.normals, inst.uvs)]
    arrays += [l.position for l in s.lights] + [l.color for l in s.lights]
    return (all(np.isfinite(a).all() for a in arrays)
            and all(np.isfinite(l.multiplier) and np.isfinite(l.profile.total_flux()) for l in s.lights))


def test_gltf_mutations_end_in_a_finite_scene_or_a_gltf_error(tmp_path):
    doc0, _ = _scene_doc(tmp_path)
    out = tmp_path / "out"
    deadline = _deadline(0.6)
    done = loaded = 0
    for i in range(5000):
        if time.monotonic() > deadline:
            break
        rng = np.random.default_rng(np.random.SeedSequence([SEED, 1, i]))
        doc, what = _mutate_doc(doc0, rng)
        case = f"glTF case {i} ({what})"
        text = json.dumps(doc, allow_nan=True).replace("Infinity", "1e999")
        try:
            asset = parse_asset(text.encode("utf-8", "surrogatepass"), path="fuzz.gltf", base_dir=str(tmp_path))
            s = build_scene(asset)
        except GltfError as e:
            assert e.path == "fuzz.gltf" and e.reason, case
            done += 1
            continue
        except Exception as e:  # anything else is a bug in the loader
            pytest.fail(f"{case}: {type(e).__name__}: {e}")
        assert _finite_scene(s), case
        try:  # what loaded is written back: no late crash in the writer
            write_baked_gltf(asset, out / "fuzz.baked.gltf", {int(inst.node): {"uri": f"{inst.name}.exr"}
                                                               for inst in s.instances})
        except Exception as e:
            pytest.fail(f"{case}: the writer failed after a clean load: {type(e).__name__}: {e}")
        loaded += 1
        done += 1
    assert done >= 100 and loaded >= 10, (done, loaded)
