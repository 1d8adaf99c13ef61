"""The README's Babylon.js recipe in a real browser: headless Chromium loads a fresh direct-only demo
bake through exactly the README's code (its ```js block under "Babylon.js, by hand", written as
``recipe.js`` beside ``tests/web/babylon/index.html``) with the vendored Babylon.js 9.28.0, and the
pictures are checked against the EXRs and against the three.js viewer's picture of the same view.

``tests/web/babylon/page.js`` only places the camera (the three.js viewer's ?camera=&target=&fov=),
turns the tone map off for exact checks (``tonemap=linear``) and reads the Babylon objects back;
``set({flip: false})`` undoes the recipe's vertical flip so the orientation check is shown to notice one.
Skips when no Chromium is installed, except under CI (``.ci/run`` installs it), where it fails.
"""
from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ies_bake import BakeSettings
from ies_bake.outputs.viewer import start_server, write_viewer

from cdp_browser import Chromium, chromium_or_skip

CHROMIUM = chromium_or_skip(module=True)

from test_browser import Surface, ceiling_y  # noqa: E402  (after the skip: test_browser skips the same way)

ROOT = Path(__file__).resolve().parents[1]
WEB = Path(__file__).resolve().parent / "web" / "babylon"
BABYLON_VERSION = "9.28.0"
# the three.js browser test's view: the room's south-west corner looking north-north-east
POSE = "camera=-2.6,1.4,2.3&target=0.0,1.3,-1.8&fov=85"
W, H = 960, 640
EV = 1.0
K = 2 ** EV * 0.18 / 200.0          # pixel (linear) = albedo * E / pi * exposure = albedo * E * K


def readme_recipe() -> str:
    """The README's ```js block that follows the "Babylon.js, by hand" bullet."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index("**Babylon.js, by hand**")
    m = re.search(r"```js\n(.*?)```", text[start:], flags=re.S)
    assert m, "README: no ```js block after 'Babylon.js, by hand'"
    return m.group(1)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from ies_bake.demo import LUMINAIRES, run_demo

    out = tmp_path_factory.mktemp("babylon_demo")
    report = run_demo(out, BakeSettings(texel_density=12, samples=1, previews=False))   # direct only
    write_viewer(out, report)                       # the three.js picture to compare with
    shutil.copytree(WEB, out / "babylon")
    (out / "babylon" / "recipe.js").write_text(readme_recipe(), encoding="utf-8")
    return out, report, LUMINAIRES


@pytest.fixture(scope="module")
def browser():
    with Chromium(CHROMIUM, width=W, height=H, timeout=60.0) as b:
        yield b


def _babylon_url(url: str, extra: str = "", gltf: str = "demo_room.baked.gltf") -> str:
    return f"{url}babylon/index.html?gltf=../{gltf}&{POSE}&ev={EV}{extra}"


def _pixel(browser, img, p) -> np.ndarray:
    """Median RGB (0..255) of the 3 x 3 pixels around world point p, which must be on screen and
    not hidden by another surface (the page's own projection and picking)."""
    xy = browser.evaluate(f"window.babylonTest.project({json.dumps(list(map(float, p)))})")
    assert xy is not None, f"{p} is behind the camera"
    x, y = int(xy[0]), int(xy[1])
    assert 2 <= x < W - 2 and 2 <= y < H - 2, f"{p} projects off screen at {xy}"
    assert browser.evaluate(f"window.babylonTest.visible({json.dumps(list(map(float, p)))})"), f"{p} is hidden"
    return np.median(img[y - 1:y + 2, x - 1:x + 2].reshape(-1, 3), axis=0)


def _srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return 255.0 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def _linear(rgb255):
    c = np.asarray(rgb255, np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _luminance(img):
    return img @ np.array([0.2126, 0.7152, 0.0722])


def _floor_points(luminaires):
    x2, _, z2 = luminaires["downlight_2"][1]
    return {   # the three.js test's floor points (lux at texel density 12)
        "under_downlight": (x2 + 0.2, 0.0, z2),  # ~155; flipped: off the chart, 0
        "table_shadow": (-0.4, 0.0, 0.5),        # ~21; flipped: ~90
        "west": (-2.2, 0.0, 0.2),                # ~90
        "centre_east": (1.0, 0.0, 0.6),          # ~115
    }


def _albedo(doc: dict, node_name: str) -> np.ndarray:
    node = next(n for n in doc["nodes"] if n.get("name") == node_name)
    prim = doc["meshes"][node["mesh"]]["primitives"][0]
    if "material" not in prim:
        return np.ones(3)
    return np.array(doc["materials"][prim["material"]]["pbrMetallicRoughness"]["baseColorFactor"][:3])


def test_recipe_renders_albedo_times_irradiance_over_pi(baked, browser):
    """Every lightmap on its mesh with the recipe's settings; pixels = sRGB(albedo E / pi x
    exposure) per channel at floor points; the floor under a downlight outshines the ceiling
    above it; the page is not black; nothing is upside down, and undoing the flip is caught; and
    Babylon's EXR loader still has the two quirks the recipe works around."""
    import ies_bake

    out, report, luminaires = baked
    url, stop = start_server(out)
    try:
        img = browser.load(_babylon_url(url, "&tonemap=linear"))
        assert browser.evaluate("window.babylonTest.version") == BABYLON_VERSION
        maps = browser.evaluate("window.babylonTest.lightmaps()")
        sizes = {i["name"]: (i["width"], i["height"]) for i in report["instances"]}
        assert sorted(m["mesh"] for m in maps) == sorted(sizes)
        for m in maps:
            assert (m["width"], m["height"]) == sizes[m["mesh"]], m
            assert m["coordinatesIndex"] == 1 and m["vScale"] == -1 and m["vOffset"] == 1, m
            assert m["unlit"] is True and m["useLightmapAsShadowmap"] is True, m
            assert m["level"] == pytest.approx(1 / math.pi) and m["material"] == "PBRMaterial", m
            assert m["exposure"] == pytest.approx(2 ** EV * 0.18 * math.pi / 200) and m["toneMapping"] is False

        lum = _luminance(img)
        assert lum.mean() > 12 and lum.std() > 5, (lum.mean(), lum.std())
        assert len(np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0)) > 400     # smooth shading, not flat

        scene = ies_bake.load_scene(report["outputs"]["scene"])
        floor, ceiling = Surface(out, scene, "floor"), Surface(out, scene, "ceiling")
        doc = json.loads((out / Path(report["outputs"]["gltf"]).name).read_text())
        a_floor, a_ceiling = _albedo(doc, "floor"), _albedo(doc, "ceiling")
        pts = _floor_points(luminaires)
        for name, p in pts.items():
            rgb = _pixel(browser, img, p)
            val, lo, hi = floor.at(p)
            for c in range(3):
                assert _srgb(lo * K * a_floor[c]) - 6 <= rgb[c] <= _srgb(hi * K * a_floor[c]) + 6, \
                    f"{name} channel {c}: {rgb} vs E {lo:.1f}..{hi:.1f}, albedo {a_floor}"

        # the floor under a downlight is brighter than the ceiling right above it (radiance / albedo)
        spot = pts["under_downlight"]
        above = (spot[0], ceiling_y(scene), spot[2])
        assert floor.at(spot)[0] > 20 * max(ceiling.at(above)[0], 1.0)          # the EXRs agree
        e_spot = _luminance(_linear(_pixel(browser, img, spot))) / _luminance(a_floor)
        e_above = _luminance(_linear(_pixel(browser, img, above))) / _luminance(a_ceiling)
        assert e_spot > 10 * max(e_above, 1.0 * K), (e_spot / K, e_above / K)

        # orientation: two floor points whose order swaps if the lightmap were flipped vertically
        a, b = pts["under_downlight"], pts["table_shadow"]
        assert floor.at(a)[0] > 2 * floor.at(b)[0] and floor.at(a, flipped=True)[0] < 0.5 * floor.at(b, flipped=True)[0]
        la, lb = (_luminance(_linear(_pixel(browser, img, p))) for p in (a, b))
        assert la > 2 * lb, (la / K, lb / K)

        # ... and the same check notices a flip: without vScale = -1 the floor is upside down
        browser.evaluate("window.babylonTest.set({flip: false})")
        assert {m["vScale"] for m in browser.evaluate("window.babylonTest.lightmaps()")} == {1}
        bad = browser.pixels()
        la, lb = (_luminance(_linear(_pixel(browser, bad, p))) for p in (a, b))
        assert la < 0.5 * lb, (la / K, lb / K)

        # why the recipe flips with vScale and sets gammaSpace: Babylon's EXR loader stores the
        # rows bottom-up whatever invertY says, and marks the texture sRGB-encoded
        exr = ies_bake.read_exr(out / "floor.exr").rgb
        for invert in (True, False):
            got = browser.evaluate(_READ_EXR % json.dumps(invert))
            assert got["gammaSpace"] is True
            px = np.asarray(got["pixels"], np.float64).reshape(exr.shape[0], exr.shape[1], 4)[..., :3]
            np.testing.assert_allclose(px, exr[::-1], rtol=1e-3, atol=1e-3, err_msg=f"invertY {invert}")
    finally:
        stop()


# loads floor.exr with Babylon's EXR loader (invertY = %s) and reads the texture back (row 0 first)
_READ_EXR = """(async () => {
  const scene = BABYLON.EngineStore.LastCreatedScene;
  const tex = await new Promise((resolve, reject) => { const t = new BABYLON.Texture('../floor.exr', scene,
    {noMipmap: true, invertY: %s, onLoad: () => resolve(t), onError: (m) => reject(new Error(m))}); });
  const pixels = Array.from(await tex.readPixels());
  const gammaSpace = tex.gammaSpace;
  tex.dispose();
  return {pixels, gammaSpace};
})()"""


def test_babylon_and_three_agree(baked, browser):
    """The recipe's picture and the three.js viewer's (lit view, same pose, same exposure, tone map
    off) agree pixel by pixel, so they light the same regions; the tone-mapped recipe (the
    README's default) keeps the same order of brightness."""
    out, _, luminaires = baked
    url, stop = start_server(out)
    try:
        three = browser.load(f"{url}index.html?{POSE}&view=lit&tonemap=linear&ev={EV}")
        r = browser.evaluate("(() => { const r = document.getElementById('panel').getBoundingClientRect();"
                             " return [r.left, r.right, r.top, r.bottom]; })()")
        babylon = browser.load(_babylon_url(url, "&tonemap=linear"))
        keep = np.ones((H, W), bool)
        keep[max(0, int(r[2]) - 3):int(r[3]) + 4, max(0, int(r[0]) - 3):int(r[1]) + 4] = False   # three's panel
        lt, lb = _luminance(three)[keep], _luminance(babylon)[keep]
        diff = np.abs(lt - lb)
        # (SwiftShader in Chromium 156: identical at the 99th percentile; the slack is for edges and
        # other builds)
        assert np.median(diff) <= 1.0 and np.percentile(diff, 99) <= 8.0, \
            (np.median(diff), np.percentile(diff, 95), np.percentile(diff, 99))
        for q in (50, 75, 90):                       # the same regions are lit at every level
            t = np.percentile(lt, q)
            assert np.mean((lt > t) == (lb > t)) > 0.99, q

        browser.evaluate("window.babylonTest.set({tonemap: 'neutral'})")    # the README's default
        assert browser.evaluate("window.babylonTest.lightmaps()[0].toneMapping") is True
        tone = browser.pixels()
        pts = _floor_points(luminaires)
        order = sorted(pts, key=lambda n: _luminance(_pixel(browser, babylon, pts[n])))
        assert order == sorted(pts, key=lambda n: _luminance(_pixel(browser, tone, pts[n])))
        assert _luminance(tone).mean() > 12
    finally:
        stop()


def test_primitive_without_material_is_unlit_white(baked, browser, tmp_path):
    """glTF's default material is fully metallic (a lit lightmap on it is black); the recipe shows
    a primitive without a material as white: pixel = sRGB(E / pi x exposure) in every channel."""
    import ies_bake

    src, report, luminaires = baked
    out = tmp_path / "no_material"
    shutil.copytree(src, out)
    gpath = out / Path(report["outputs"]["gltf"]).name
    g = json.loads(gpath.read_text())
    floor_node = next(n for n in g["nodes"] if n.get("name") == "floor")
    for prim in g["meshes"][floor_node["mesh"]]["primitives"]:
        prim.pop("material", None)
    gpath.write_text(json.dumps(g))
    floor = Surface(out, ies_bake.load_scene(str(out / Path(report["outputs"]["scene"]).name)), "floor")
    url, stop = start_server(out)
    try:
        img = browser.load(_babylon_url(url, "&tonemap=linear"))
        m = next(m for m in browser.evaluate("window.babylonTest.lightmaps()") if m["mesh"] == "floor")
        assert m["albedo"] == [1, 1, 1] and m["unlit"] is True
        for name in ("centre_east", "west", "table_shadow"):
            p = _floor_points(luminaires)[name]
            rgb = _pixel(browser, img, p)
            val, lo, hi = floor.at(p)
            for c in range(3):
                assert _srgb(lo * K) - 6 <= rgb[c] <= _srgb(hi * K) + 6, f"{name} channel {c}: {rgb} vs E {lo:.1f}..{hi:.1f}"
    finally:
        stop()
