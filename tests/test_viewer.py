"""The viewer's files, manifest and local server (no browser: tests/test_browser.py has that)."""
from __future__ import annotations

import http.client
import json
import os
import re
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

import ies_bake
from ies_bake.errors import BakeError
from ies_bake.outputs import serve, viewer
from ies_bake.outputs.viewer import (ASSETS, THREE_VERSION, lux_scale, start_server, view_main,
                                     write_viewer)


def _fake_bake(out: Path, *, extra: dict | None = None, half=False) -> dict:
    """A bake folder with two small EXRs and a (stub) baked glTF, and its report."""
    import OpenEXR

    out.mkdir(parents=True, exist_ok=True)
    (out / "room.baked.gltf").write_text('{"asset": {"version": "2.0"}}')
    instances = []
    rng = np.random.default_rng(7)
    for node, name in enumerate(["floor", "wall 1"]):
        rgb = (rng.random((6, 8, 3)) * 300).astype(np.float32)
        if extra is None:
            ies_bake.write_exr(out / f"{name}.exr", rgb, np.ones((6, 8), np.float32), half=half)
        else:
            dtype = np.float16 if half else np.float32
            chans = {c: rgb[..., i] for i, c in enumerate("RGB")}
            for prefix, scale in extra.items():
                for i, c in enumerate("RGB"):
                    chans[f"{prefix}.{c}"] = scale * rgb[..., i]
            chans = {k: np.ascontiguousarray(v, dtype) for k, v in chans.items()}
            with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                              chans) as f:
                f.write(str(out / f"{name}.exr"))
        instances.append({"name": name, "node": node, "exr": f"{name}.exr", "width": 8, "height": 6,
                          "lux_min": float(rgb.mean(-1).min()), "lux_max": float(rgb.mean(-1).max())})
    return {"instances": instances, "outputs": {"gltf": str(out / "room.baked.gltf")}}


def _importmap(out: Path) -> dict:
    html = (out / "index.html").read_text()
    m = re.search(r'<script type="importmap">(.*?)</script>', html, re.S)
    return json.loads(m.group(1))["imports"]


def test_write_viewer_writes_the_page_assets_and_manifest(tmp_path):
    out = tmp_path / "out"
    report = _fake_bake(out)
    written = write_viewer(out, report)
    expected = {out / dst for _, dst in ASSETS} | {out / "viewer/manifest.json"}
    assert set(written) == expected and len(written) == len(expected)
    assert all(p.is_file() and p.stat().st_size > 0 for p in written)
    assert not [p for p in out.rglob(".*")], "temporary files left behind"
    m = json.loads((out / "viewer/manifest.json").read_text())
    assert m["format"] == "ies_bake viewer manifest" and m["version"] == 1 and m["three"] == THREE_VERSION
    assert m["gltf"] == "room.baked.gltf" and m["scene_name"] == "room"
    assert [i["node"] for i in m["instances"]] == [0, 1]
    assert [i["exr"] for i in m["instances"]] == ["floor.exr", "wall%201.exr"]      # URLs, encoded
    assert m["layers"] == [] and m["light_groups"] == [] and all(not i["groups"] for i in m["instances"])
    top = max(i["lux_max"] for i in report["instances"])
    assert m["lux_scale"]["kind"] == "log10"
    assert top <= m["lux_scale"]["max"] <= 5 * top / 2 + 1e-6
    assert m["lux_scale"]["min"] == pytest.approx(m["lux_scale"]["max"] / 1e4)
    stops = np.asarray(m["colormap"]["srgb"])
    luma = stops @ [0.2126, 0.7152, 0.0722]
    assert stops.shape == (17, 3) and np.all(np.diff(luma) > 0)    # brighter colour = more lux
    # a second write replaces everything in place
    assert set(write_viewer(out, report)) == expected


def test_vendored_three_resolves_every_import(tmp_path):
    out = tmp_path / "out"
    write_viewer(out, _fake_bake(out))
    imports = _importmap(out)
    assert set(imports) == {"three", "three/addons/"}

    def resolve(spec: str, base: Path) -> Path:
        if spec == "three":
            return out / imports["three"]
        if spec.startswith("three/addons/"):
            return out / imports["three/addons/"] / spec[len("three/addons/"):]
        assert spec.startswith("."), spec
        return (base.parent / spec).resolve()

    seen = set()
    todo = [out / "viewer/viewer.js"]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        assert f.is_file(), f"{f} is imported but not written"
        for spec in re.findall(r"""(?:^|\n)\s*(?:import|export)\s[^'"]*?\sfrom\s*['"]([^'"]+)['"]""", f.read_text()):
            todo.append(resolve(spec, f))
    names = {p.relative_to(out).as_posix() for p in seen}
    assert names == {"viewer/viewer.js", "viewer/three/three.module.min.js", "viewer/three/jsm/loaders/GLTFLoader.js",
                     "viewer/three/jsm/loaders/EXRLoader.js", "viewer/three/jsm/controls/OrbitControls.js",
                     "viewer/three/jsm/utils/BufferGeometryUtils.js", "viewer/three/jsm/libs/fflate.module.js"}
    # one pinned version, named in the README, small
    rev = re.search(r'const t="(\d+)"', (out / "viewer/three/three.module.min.js").read_text()[:2000]).group(1)
    assert THREE_VERSION == f"0.{rev}.0"
    assert f"three@{THREE_VERSION}" in (out / "viewer/three/README.md").read_text()
    assert "MIT License" in (out / "viewer/three/LICENSE").read_text()
    size = sum(p.stat().st_size for p in (out / "viewer/three").rglob("*") if p.is_file())
    assert size < 1_200_000


def test_layers_and_groups_become_rgb_exrs(tmp_path):
    out = tmp_path / "out"
    report = _fake_bake(out, extra={"direct": 0.75, "indirect": 0.25, "group.west side": 0.4, "group.b": 0.6},
                        half=True)
    report = {**report, "layers": ["direct", "indirect"], "light_groups": ["west side", "b"]}
    written = write_viewer(out, report)
    m = json.loads((out / "viewer/manifest.json").read_text())
    assert m["layers"] == ["direct", "indirect"] and m["light_groups"] == ["west side", "b"]
    wall = m["instances"][1]
    assert wall["layers"] == {"direct": "viewer/layers/wall%201.direct.exr",
                              "indirect": "viewer/layers/wall%201.indirect.exr"}
    assert wall["groups"] == ["viewer/layers/wall%201.group0.exr", "viewer/layers/wall%201.group1.exr"]
    total = ies_bake.read_exr(out / "wall 1.exr")
    for name, scale in (("direct", 0.75), ("indirect", 0.25), ("group0", 0.4), ("group1", 0.6)):
        path = out / f"viewer/layers/wall 1.{name}.exr"
        assert path in written
        img = ies_bake.read_exr(path)
        assert viewer._read_channels(path)["R"].dtype == np.float16      # the source's pixel type
        np.testing.assert_allclose(img.rgb, (scale * total.rgb.astype(np.float16)).astype(np.float16), rtol=2e-3)
    # a later bake without layers leaves no stale layer files
    plain = {k: v for k, v in report.items() if k not in ("layers", "light_groups")}
    write_viewer(out, plain)
    assert not list((out / "viewer/layers").glob("*.exr"))


@pytest.mark.parametrize("change, where", [
    (lambda r, out: r.update(layers=["direct"]), "direct.R"),
    (lambda r, out: r.update(outputs={"gltf": None}), "outputs.gltf"),
    (lambda r, out: r.update(outputs={"gltf": str(out.parent / "elsewhere.gltf")}), "outputs.gltf"),
    (lambda r, out: r.update(instances=[]), "instances"),
    (lambda r, out: r["instances"][0].update(exr="../floor.exr"), "instances[0].exr"),
    (lambda r, out: r["instances"][1].pop("node"), "instances[1]"),
    (lambda r, out: r.update(layers=["total"]), "layers"),
    (lambda r, out: r.update(light_groups=["a", "a"]), "light_groups"),
    (lambda r, out: r.update(light_groups=[f"g{i}" for i in range(16)]), "light_groups"),
])
def test_bad_reports_are_clean_errors(tmp_path, change, where):
    out = tmp_path / "out"
    report = _fake_bake(out)
    (out.parent / "elsewhere.gltf").write_text("{}")
    change(report, out)
    with pytest.raises(BakeError) as e:
        write_viewer(out, report)
    assert where in str(e.value) and "\n" not in str(e.value)
    assert not (out / "index.html").exists()               # nothing half-written


def test_write_viewer_needs_a_folder(tmp_path):
    with pytest.raises(BakeError, match="not a folder"):
        write_viewer(tmp_path / "missing", {})


def test_lux_scale():
    assert lux_scale({"instances": [{"lux_max": 159.0}, {"lux_max": 2193.8}]}) == (0.5, 5000.0)
    assert lux_scale({"instances": [{"lux_max": 100.0}]}) == (0.01, 100.0)
    assert lux_scale({"instances": [{"lux_max": 0.0}, {"lux_max": float("nan")}]}) == (1e-4, 1.0)
    lo, hi = lux_scale({"instances": [{"lux_max": 101.0}]})
    assert hi == 200.0


# ---- the server --------------------------------------------------------------------------------

@pytest.fixture
def served(tmp_path):
    out = tmp_path / "out"
    write_viewer(out, _fake_bake(out))
    (out / "room.baked.bin").write_bytes(b"\0" * 16)
    (tmp_path / "secret.txt").write_text("SECRET-CONTENT")
    os.symlink(tmp_path / "secret.txt", out / "link.txt")
    url, stop = start_server(out)
    yield out, url
    stop()
    stop()   # idempotent


def _get(url: str, path: str, method="GET"):
    host, port = url.removeprefix("http://").rstrip("/").split(":")
    c = http.client.HTTPConnection(host, int(port), timeout=10)
    c.request(method, path)   # the raw path: no client-side normalisation of ".."
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, r.headers, body


def test_server_mime_types_and_no_cache(served):
    out, url = served
    assert url.startswith("http://127.0.0.1:") and url.endswith("/")
    for path, mime in [("/", "text/html"), ("/index.html", "text/html"), ("/viewer/viewer.js", "text/javascript"),
                       ("/viewer/three/jsm/loaders/EXRLoader.js", "text/javascript"),
                       ("/floor.exr", "image/x-exr"), ("/wall%201.exr", "image/x-exr"),
                       ("/room.baked.gltf", "model/gltf+json"), ("/room.baked.bin", "application/octet-stream"),
                       ("/viewer/manifest.json", "application/json"), ("/viewer/viewer.css", "text/css")]:
        status, headers, body = _get(url, path)
        assert status == 200, path
        assert headers["Content-Type"].split(";")[0] == mime, (path, headers["Content-Type"])
        assert headers["Cache-Control"] == "no-store"
    assert _get(url, "/floor.exr")[2] == (out / "floor.exr").read_bytes()


def test_server_stays_inside_its_folder(served):
    out, url = served
    for path in ["/../secret.txt", "/viewer/../../secret.txt", "/%2e%2e/secret.txt", "/link.txt", "/viewer/",
                 "/nothing.exr"]:
        status, _, body = _get(url, path)
        assert status == 404, path
        assert b"SECRET-CONTENT" not in body
    assert _get(url, "/index.html", method="POST")[0] == 501


def test_view_main_bad_folders(tmp_path, capsys):
    assert view_main(tmp_path / "missing", 0, True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a folder" in err and err.startswith("ies-bake: error:")
    assert view_main(tmp_path, 0, True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no index.html" in err


def test_view_main_busy_port(tmp_path, capsys):
    out = tmp_path / "out"
    write_viewer(out, _fake_bake(out))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        assert view_main(out, s.getsockname()[1], True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot listen on 127.0.0.1:" in err
    assert view_main(out, 70000, True) == 2
    assert "--port" in capsys.readouterr().err


def test_serve_opens_the_browser_unless_told_not_to(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    write_viewer(out, _fake_bake(out))
    opened = []
    monkeypatch.setattr(serve.webbrowser, "open", lambda u: opened.append(u))

    def interrupted(self, poll_interval=0.5):
        raise KeyboardInterrupt
    monkeypatch.setattr(serve.ViewerServer, "serve_forever", interrupted)
    assert view_main(out, 0, False) == 0
    text = capsys.readouterr().out
    url = re.search(r"(http://127\.0\.0\.1:\d+/)", text).group(1)
    assert opened == [url] and "stopped" in text
    assert view_main(out, 0, True) == 0
    assert len(opened) == 1


def test_ctrl_c_stops_the_server_cleanly(tmp_path):
    out = tmp_path / "out"
    write_viewer(out, _fake_bake(out))
    code = ("import sys; from ies_bake.outputs.viewer import view_main; "
            f"sys.exit(view_main({str(out)!r}, 0, True))")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        url = re.search(r"(http://127\.0\.0\.1:\d+/)", line).group(1)
        with urllib.request.urlopen(url + "index.html", timeout=10) as r:
            assert r.status == 200 and b"importmap" in r.read()
        p.send_signal(signal.SIGINT)
        rest, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert "Traceback" not in err and "stopped" in rest


def test_cli_bake_with_bounces_offers_its_layers(tmp_path):
    """The CLI streams each lightmap to disk during the bake (outputs.write.LightmapWriter), so the
    results write_outputs sees hold no arrays: the viewer must still get the EXRs' direct and
    indirect layers, each equal to the EXR's own channels."""
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "demo", "-o", str(out), "--texel-density", "4",
                        "--samples", "1", "--bounces", "1", "--indirect-rays", "16", "--no-previews"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "viewer/manifest.json").read_text())
    assert m["layers"] == ["direct", "indirect"]
    for inst in m["instances"]:
        assert set(inst["layers"]) == {"direct", "indirect"}
        exr = viewer._read_channels(out / urllib.request.url2pathname(inst["exr"]))
        for layer, url in inst["layers"].items():
            img = ies_bake.read_exr(out / urllib.request.url2pathname(url))
            for i, c in enumerate("RGB"):
                assert np.array_equal(img.rgb[..., i], exr[f"{layer}.{c}"]), (inst["name"], layer, c)


def test_a_bake_with_no_lightmap_writes_no_viewer_and_says_why(tmp_path):
    """Every mesh node skipped (a zero scale): the bake succeeds with the scene's warning and
    says no viewer is written; it once failed naming a deleted staging folder's report.json."""
    from ies_bake import GltfBuilder
    from ies_bake.photometry import isotropic_profile

    b = GltfBuilder()
    b.add_node(translation=(0, 2, 0), light=b.add_ies_profile(isotropic_profile(100.0)))
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1]], np.float32)
    b.add_node(b.add_mesh(quad, np.tile([0, 1, 0], (3, 1)).astype(np.float32),
                          uv1=np.array([[0, 0], [1, 0], [1, 1]], np.float32)), scale=(0, 0, 0))
    scene = tmp_path / "s.gltf"
    b.write(scene)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(scene), "-o", str(out), "--resolution", "16"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "singular transform" in r.stderr and "no viewer is written" in r.stderr and "Traceback" not in r.stderr
    assert (out / "report.json").is_file() and not (out / "index.html").exists()
