"""The viewer in a real browser: headless Chromium (SwiftShader WebGL) loads index.html from
``ies_bake.outputs.viewer.start_server`` and the pictures are checked against the EXRs.

World points are projected to pixels by the page itself (``window.iesbake.project``), lux are read
back from the false-colour view through the manifest's colour map, and the EXR value under each
world point comes from the floor/ceiling UVs (planar single-chart quads: an exact affine map).
Skips when no Chromium is installed, except under CI (``.ci/run`` installs it), where it fails.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import ies_bake
from ies_bake import BakeSettings
from ies_bake.outputs.viewer import start_server, write_viewer

from cdp_browser import Chromium, chromium_or_skip

CHROMIUM = chromium_or_skip(module=True)

# inside the demo room (metres, +Y up), in the south-west corner looking north-north-east: floor,
# ceiling, the table, box_1 and the north and east walls are in view
POSE = "camera=-2.6,1.4,2.3&target=0.0,1.3,-1.8&fov=85"
W, H = 960, 640


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from ies_bake.demo import LUMINAIRES, run_demo

    out = tmp_path_factory.mktemp("viewer_demo")
    report = run_demo(out, BakeSettings(texel_density=12, samples=1, previews=False))
    write_viewer(out, report)
    return out, report, LUMINAIRES


@pytest.fixture(scope="module")
def browser():
    with Chromium(CHROMIUM, width=W, height=H) as b:
        yield b


class Surface:
    """A planar single-chart instance: world (x, z) -> lightmap (u, v) affine, and its EXR."""

    def __init__(self, out: Path, scene, name: str):
        inst = next(i for i in scene.instances if i.name == name)
        world = inst.positions.astype(np.float64) + scene.origin        # scene frame -> world
        A = np.c_[world[:, [0, 2]], np.ones(len(world))]
        self.coef = np.linalg.lstsq(A, inst.uvs.astype(np.float64), rcond=None)[0]
        assert np.abs(A @ self.coef - inst.uvs).max() < 1e-5
        self.lux = ies_bake.read_exr(out / f"{name}.exr").rgb.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])     # photopic lux, as the viewer

    def uv(self, p):
        return np.array([p[0], p[2], 1.0]) @ self.coef

    def sample(self, u, v):
        """Bilinear at (u, v) with texel centres at ((c + .5) / W, (r + .5) / H), row 0 = v 0 (the
        README's convention, which is what GL sampling of a correctly oriented texture gives),
        and the (min, max) of the 2 x 2 texels used."""
        h, w = self.lux.shape
        x, y = u * w - 0.5, v * h - 0.5
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        xs, ys = np.clip([x0, x0 + 1], 0, w - 1), np.clip([y0, y0 + 1], 0, h - 1)
        q = self.lux[np.ix_(ys, xs)]
        val = (q[0, 0] * (1 - fx) + q[0, 1] * fx) * (1 - fy) + (q[1, 0] * (1 - fx) + q[1, 1] * fx) * fy
        return float(val), float(q.min()), float(q.max())

    def at(self, p, flipped=False):
        u, v = self.uv(p)
        return self.sample(u, 1.0 - v if flipped else v)


def _pixel(browser, img, p, panel) -> np.ndarray:
    """Median RGB (0..255) of the 3 x 3 pixels around world point p, which must be on screen,
    visible (no other surface in front) and clear of the control panel."""
    xy = browser.evaluate(f"window.iesbake.project({json.dumps(list(map(float, p)))})")
    assert xy is not None, f"{p} is behind the camera"
    x, y = int(xy[0]), int(xy[1])
    assert 2 <= x < W - 2 and 2 <= y < H - 2, f"{p} projects off screen at {xy}"
    assert browser.evaluate(f"window.iesbake.visible({json.dumps(list(map(float, p)))})"), f"{p} is hidden"
    assert not (panel["left"] - 3 <= x <= panel["right"] + 3 and panel["top"] - 3 <= y <= panel["bottom"] + 3), \
        f"{p} is under the control panel"
    return np.median(img[y - 1:y + 2, x - 1:x + 2].reshape(-1, 3), axis=0)


def _panel(browser) -> dict:
    return browser.evaluate("(() => { const r = document.getElementById('panel').getBoundingClientRect();"
                            " return {left: r.left, right: r.right, top: r.top, bottom: r.bottom}; })()")


def _decoder(manifest):
    """sRGB 0..255 pixel -> lux, by the nearest colour of the manifest's map (1024 steps)."""
    stops = np.asarray(manifest["colormap"]["srgb"], np.float64)
    t = np.linspace(0.0, 1.0, 1024)
    x = t * (len(stops) - 1)
    i = np.minimum(np.floor(x).astype(int), len(stops) - 2)
    f = (x - i)[:, None]
    lut = (stops[i] * (1 - f) + stops[i + 1] * f) * 255.0
    lo, hi = np.log10(manifest["lux_scale"]["min"]), np.log10(manifest["lux_scale"]["max"])

    def decode(rgb):
        k = int(np.argmin(((lut - rgb) ** 2).sum(axis=1)))
        return float(10 ** (lo + t[k] * (hi - lo))), float(np.sqrt(((lut[k] - rgb) ** 2).sum()))
    return decode


def _luminance(img):
    return img @ np.array([0.2126, 0.7152, 0.0722])


def _floor_points(luminaires):
    x2, _, z2 = luminaires["downlight_2"][1]
    return {   # (lux at texel density 12; the test checks the orders it relies on from the EXR)
        "under_downlight": (x2 + 0.2, 0.0, z2),  # ~155 (0.2 m off box_1's corner); flipped: off the chart, 0
        "table_shadow": (-0.4, 0.0, 0.5),        # ~21, by the table's south edge; flipped: ~90
        "west": (-2.2, 0.0, 0.2),                # ~90
        "centre_east": (1.0, 0.0, 0.6),          # ~115
    }


def test_lux_view_matches_the_exr_and_is_not_upside_down(baked, browser):
    out, report, luminaires = baked
    url, stop = start_server(out)
    try:
        img = browser.load(f"{url}index.html?{POSE}&view=lux")
        manifest = browser.evaluate("window.iesbake.manifest")
        maps = browser.evaluate("window.iesbake.lightmaps()")
        panel = _panel(browser)
        # the recipe: TEXCOORD_1 (three's channel 1), flipped on upload, MeshBasicMaterial
        assert len(maps) == len(report["instances"])
        assert all(m["channel"] == 1 and m["flipY"] is True and m["material"] == "MeshBasicMaterial" for m in maps)
        sizes = {(i["node"]): (i["width"], i["height"]) for i in report["instances"]}
        assert all((m["width"], m["height"]) == sizes[m["node"]] for m in maps)

        # not black, and many distinct values
        lum = _luminance(img)
        assert lum.mean() > 40, lum.mean()
        assert len(np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0)) > 2000

        scene = ies_bake.load_scene(report["outputs"]["scene"])
        floor, ceiling = Surface(out, scene, "floor"), Surface(out, scene, "ceiling")
        decode = _decoder(manifest)
        pts = _floor_points(luminaires)

        # rendered lux agree with the EXR under each floor point (colour map decoding, 8-bit pixels)
        for name, p in pts.items():
            rgb = _pixel(browser, img, p, panel)
            lux, dist = decode(rgb)
            val, lo, hi = floor.at(p)
            assert dist < 12, f"{name}: pixel {rgb} is not a colour of the map"
            assert 0.85 * lo <= lux <= 1.15 * hi, f"{name} {p}: rendered {lux:.1f} lux, EXR {val:.1f} ({lo:.1f}..{hi:.1f})"

        # the floor under a downlight is brighter than the ceiling right above it
        spot = pts["under_downlight"]
        above = (spot[0], ceiling_y(scene), spot[2])
        assert floor.at(spot)[0] > 20 * max(ceiling.at(above)[0], 1.0)          # the EXRs agree
        assert decode(_pixel(browser, img, spot, panel))[0] > 10 * decode(_pixel(browser, img, above, panel))[0]

        # orientation: two floor points whose order swaps if the lightmap were flipped vertically
        a, b = pts["under_downlight"], pts["table_shadow"]
        assert floor.at(a)[0] > 2 * floor.at(b)[0] and floor.at(a, flipped=True)[0] < 0.5 * floor.at(b, flipped=True)[0]
        assert decode(_pixel(browser, img, a, panel))[0] > 2 * decode(_pixel(browser, img, b, panel))[0]
        assert _luminance(_pixel(browser, img, a, panel)) > _luminance(_pixel(browser, img, b, panel)) + 20

        # ... and the same check does notice a flip: ?flipy=0 renders them upside down
        bad = browser.load(f"{url}index.html?{POSE}&view=lux&flipy=0")
        assert browser.evaluate("window.iesbake.lightmaps()[0].flipY") is False
        assert decode(_pixel(browser, bad, a, panel))[0] < 0.5 * decode(_pixel(browser, bad, b, panel))[0]
    finally:
        stop()


def ceiling_y(scene) -> float:
    inst = next(i for i in scene.instances if i.name == "ceiling")
    return float(inst.positions[:, 1].astype(np.float64).mean() + scene.origin[1])


def test_lit_view_is_albedo_times_irradiance_over_pi(baked, browser):
    out, report, luminaires = baked
    url, stop = start_server(out)
    try:
        img = browser.load(f"{url}index.html?{POSE}&view=lit")
        lum = _luminance(img)
        # not black: the demo's surfaces have albedos 0.3 (floor) to 0.8 (ceiling), about half of
        # the white the threshold was first set for (25)
        assert lum.mean() > 12 and lum.std() > 5, (lum.mean(), lum.std())
        assert browser.evaluate("window.iesbake.state().view") == "lit"
        # with the clipping tone map the pixel is sRGB(E / pi * exposure), exposure = 2^ev 0.18 pi / 200
        ev = 1.0
        state = browser.evaluate(f"window.iesbake.set({{tonemap: 'linear', ev: {ev}}})")
        assert abs(state["exposure"] - 2 ** ev * 0.18 * np.pi / 200.0) < 1e-9
        img = browser.pixels()
        panel = _panel(browser)
        scene = ies_bake.load_scene(report["outputs"]["scene"])
        floor = Surface(out, scene, "floor")

        def srgb(x):
            x = np.clip(x, 0.0, 1.0)
            return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)

        # the floor's albedo from its glTF material (baseColorFactor, no texture in the demo)
        doc = json.loads((out / Path(report["outputs"]["gltf"]).name).read_text())
        node = next(n for n in doc["nodes"] if n.get("name") == "floor")
        prim = doc["meshes"][node["mesh"]]["primitives"][0]
        albedo = np.array(doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorFactor"][:3])
        for name, p in _floor_points(luminaires).items():
            rgb = _pixel(browser, img, p, panel)
            val, lo, hi = floor.at(p)
            k = 2 ** ev * 0.18 / 200.0           # L = albedo E / pi; times exposure
            for c in range(3):
                assert srgb(lo * k * albedo[c]) - 6 <= rgb[c] <= srgb(hi * k * albedo[c]) + 6, \
                    f"{name} channel {c}: {rgb} vs E {lo:.1f}..{hi:.1f}, albedo {albedo}"
    finally:
        stop()


def _add_layers(out: Path, report: dict, floor_split_u: float) -> dict:
    """Rewrite every instance EXR with synthetic layers: direct = total, indirect = total / 4, and
    two light groups splitting the total at lightmap u = ``floor_split_u`` (west: u below)."""
    import OpenEXR

    for inst in report["instances"]:
        img = ies_bake.read_exr(out / inst["exr"])
        rgb = img.rgb
        w = rgb.shape[1]
        west = (np.arange(w) + 0.5) / w < floor_split_u
        g_west = rgb * west[None, :, None]
        chans = {c: rgb[..., i] for i, c in enumerate("RGB")}
        for i, c in enumerate("RGB"):
            chans[f"direct.{c}"] = rgb[..., i]
            chans[f"indirect.{c}"] = 0.25 * rgb[..., i]
            chans[f"group.west lights.{c}"] = g_west[..., i]
            chans[f"group.east.{c}"] = rgb[..., i] - g_west[..., i]
        chans = {k: np.ascontiguousarray(v, np.float32) for k, v in chans.items()}
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        with OpenEXR.File(header, chans) as f:
            f.write(str(out / inst["exr"]))
    return {**report, "layers": ["direct", "indirect"], "light_groups": ["west lights", "east"]}


def test_layers_and_light_group_sliders(baked, browser, tmp_path):
    src, report, luminaires = baked
    out = tmp_path / "layers"
    shutil.copytree(src, out)
    report = json.loads(json.dumps(report).replace(str(src), str(out)))
    scene = ies_bake.load_scene(report["outputs"]["scene"])
    floor = Surface(out, scene, "floor")
    pts = _floor_points(luminaires)
    east, west = pts["centre_east"], pts["west"]
    split = 0.5 * (floor.uv(east)[0] + floor.uv(west)[0])
    assert floor.uv(west)[0] < split < floor.uv(east)[0]
    report = _add_layers(out, report, split)
    written = write_viewer(out, report)
    assert (out / "viewer/layers/floor.indirect.exr") in written
    url, stop = start_server(out)
    try:
        browser.load(f"{url}index.html?{POSE}&view=lux")
        manifest = browser.evaluate("window.iesbake.manifest")
        decode = _decoder(manifest)
        panel = _panel(browser)
        assert browser.evaluate("document.querySelectorAll('#groups input[type=range]').length") == 2
        assert browser.evaluate("[...document.getElementById('layer').options].map(o => o.value)") == \
            ["total", "direct", "indirect"]

        def lux_at(p):
            return decode(_pixel(browser, browser.pixels(), p, panel))[0]

        e_east, e_west = floor.at(east)[0], floor.at(west)[0]
        assert lux_at(east) == pytest.approx(e_east, rel=0.15) and lux_at(west) == pytest.approx(e_west, rel=0.15)
        browser.evaluate("window.iesbake.set({layer: 'indirect'})")
        assert lux_at(east) == pytest.approx(0.25 * e_east, rel=0.15)
        browser.evaluate("window.iesbake.set({layer: 'total', groups: {'west lights': 0}})")
        assert browser.evaluate("window.iesbake.state().mixing") is True
        assert lux_at(east) == pytest.approx(e_east, rel=0.15)                    # east untouched
        assert lux_at(west) < 0.05 * e_west                                        # west off
        browser.evaluate("window.iesbake.set({groups: {'west lights': 0.5, east: 2}})")
        assert lux_at(west) == pytest.approx(0.5 * e_west, rel=0.15)
        assert lux_at(east) == pytest.approx(2 * e_east, rel=0.15)
        # the slider state survives in the query string form too
        browser.load(f"{url}index.html?{POSE}&view=lux&g.west%20lights=0.5")
        assert lux_at(west) == pytest.approx(0.5 * e_west, rel=0.15)
    finally:
        stop()


def test_failures_show_on_the_page(baked, browser, tmp_path):
    src, report, _ = baked
    out = tmp_path / "broken"
    shutil.copytree(src, out)
    (out / "table.exr").unlink()
    url, stop = start_server(out)
    try:
        browser.navigate(f"{url}index.html")
        status = browser.wait_status()
        assert status.startswith("error: ") and "table.exr" in status, status
        assert browser.evaluate("document.getElementById('message').textContent") == status
        browser.navigate(f"{url}index.html?view=nonsense")
        assert "?view=" in browser.wait_status()
        shutil.copy2(src / "table.exr", out / "table.exr")
        (out / "box_2.exr").write_bytes(b"v/1\x01" + b"0" * 200)     # EXR magic, then a header with no end
        browser.navigate(f"{url}index.html")
        status = browser.wait_status()
        assert status == "error: box_2.exr: truncated or corrupt EXR header", status
        (out / "box_2.exr").write_bytes((src / "box_2.exr").read_bytes()[:-300])   # pixel data cut short
        browser.navigate(f"{url}index.html")
        status = browser.wait_status()
        assert status.startswith("error: box_2.exr: "), status
        (out / "viewer/three/three.module.min.js").unlink()
        browser.navigate(f"{url}index.html")
        assert browser.wait_status().startswith("error: cannot load viewer/viewer.js")
    finally:
        stop()


def test_no_webgl_is_reported(baked):
    out, _, _ = baked
    url, stop = start_server(out)
    try:
        with Chromium(CHROMIUM, width=W, height=H, extra_flags=("--disable-3d-apis",)) as b:
            b.navigate(f"{url}index.html")
            status = b.wait_status()
            assert status.startswith("error: WebGL 2 is not available"), status
    finally:
        stop()


def test_lit_view_uses_the_gltf_base_colour(baked, browser, tmp_path):
    """albedo = baseColorFactor (linear) for a primitive with a material; white without one."""
    src, report, luminaires = baked
    out = tmp_path / "coloured"
    shutil.copytree(src, out)
    gpath = out / Path(report["outputs"]["gltf"]).name
    g = json.loads(gpath.read_text())
    albedo = [0.6, 0.3, 0.1]
    # a new material for the floor only (the demo's other surfaces keep theirs)
    g.setdefault("materials", []).append({"name": "floor paint", "pbrMetallicRoughness": {"baseColorFactor": albedo + [1.0]}})
    floor_node = next(n for n in g["nodes"] if n.get("name") == "floor")
    for prim in g["meshes"][floor_node["mesh"]]["primitives"]:
        prim["material"] = len(g["materials"]) - 1
    gpath.write_text(json.dumps(g))
    scene = ies_bake.load_scene(report["outputs"]["scene"])
    floor = Surface(out, scene, "floor")
    url, stop = start_server(out)
    try:
        browser.load(f"{url}index.html?{POSE}&view=lit&tonemap=linear&ev=1")
        img, panel = browser.pixels(), _panel(browser)
        k = 2 * 0.18 / 200.0
        for name in ("centre_east", "west"):
            p = _floor_points(luminaires)[name]
            rgb = _pixel(browser, img, p, panel) / 255.0
            linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
            val, lo, hi = floor.at(p)
            np.testing.assert_allclose(linear, np.array(albedo) * val * k, rtol=0.12, atol=0.004,
                                       err_msg=f"{name}: E {lo:.1f}..{hi:.1f}")
    finally:
        stop()


def test_baked_light_groups_get_one_dimmer_each(browser, tmp_path):
    """A real bake by profile: one slider per group from report.json, and the group of the
    downlights at 0 takes the light under downlight_2 away (its EXR layer, not a synthetic one)."""
    from ies_bake.demo import LUMINAIRES, run_demo

    out = tmp_path / "groups"
    report = run_demo(out, BakeSettings(texel_density=12, samples=1, previews=False, report_html=False,
                                        light_groups="by-profile"))
    names = [g["name"] for g in report["light_groups"]]
    down = next(g["name"] for g in report["light_groups"] if "downlight_2" in g["lights"])
    scene = ies_bake.load_scene(report["outputs"]["scene"])
    floor = Surface(out, scene, "floor")
    p = _floor_points(LUMINAIRES)["under_downlight"]
    url, stop = start_server(out)
    try:
        browser.load(f"{url}index.html?{POSE}&view=lux")
        assert browser.evaluate("document.querySelectorAll('#groups input[type=range]').length") == len(names)
        decode = _decoder(browser.evaluate("window.iesbake.manifest"))
        panel = _panel(browser)
        full = decode(_pixel(browser, browser.pixels(), p, panel))[0]
        assert full == pytest.approx(floor.at(p)[0], rel=0.15)
        browser.evaluate(f"window.iesbake.set({{groups: {{{json.dumps(down)}: 0}}}})")
        off = decode(_pixel(browser, browser.pixels(), p, panel))[0]
        rest = Surface(out, scene, "floor")          # the total less the group's layer, from the EXR
        rest.lux = rest.lux - ies_bake.read_exr(out / "floor.exr").layers[f"group.{down}"] @ np.array([0.2126, 0.7152, 0.0722])
        assert rest.at(p)[0] < 0.5 * floor.at(p)[0]                  # the downlights are most of it
        assert off == pytest.approx(rest.at(p)[0], rel=0.15)
    finally:
        stop()
