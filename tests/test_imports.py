"""Import hygiene: heavy packages are imported only by the stage that uses them, so ``ies-bake
--help`` and argument errors answer at once and a bake never loads what it does not use. These are
properties of the module graph (which modules a fresh interpreter holds), never timings."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Heavy or optional packages; none belongs in the package's import graph before it is needed.
HEAVY = ("matplotlib", "pyopencl", "embreex", "OpenEXR", "tqdm", "xatlas", "trimesh", "PIL")


def _modules_after(code: str) -> set[str]:
    """Top-level package names in sys.modules of a fresh interpreter after running ``code``
    (stdin/stderr are pipes, not a terminal, as under CI or a script)."""
    probe = code + "\nimport sys, json\nprint('MODULES ' + json.dumps(sorted(sys.modules)))\n"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("MODULES ")][-1]
    return {m.split(".")[0] for m in json.loads(line[len("MODULES "):])}


def test_cli_import_loads_no_numpy_and_nothing_heavy():
    mods = _modules_after("import ies_bake.cli")
    assert "ies_bake" in mods
    assert not (set(HEAVY) | {"numpy"}) & mods, sorted((set(HEAVY) | {"numpy"}) & mods)


def test_cli_help_and_bad_options_load_nothing_heavy():
    code = ("import ies_bake.cli, contextlib, io\n"
            "for argv in (['--help'], ['bake', '--help'], ['bake', 'x.gltf']):\n"
            "    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
            "        try:\n"
            "            ies_bake.cli.main(argv)\n"
            "        except SystemExit:\n"
            "            pass\n")
    mods = _modules_after(code)
    assert not (set(HEAVY) | {"numpy"}) & mods, sorted((set(HEAVY) | {"numpy"}) & mods)


@pytest.mark.parametrize("module", ["ies_bake", "ies_bake.bake", "ies_bake.scene", "ies_bake.photometry",
                                    "ies_bake.outputs.write", "ies_bake.device.runner"])
def test_stage_modules_import_nothing_heavy(module):
    mods = _modules_after(f"import {module}")
    assert not set(HEAVY) & mods, sorted(set(HEAVY) & mods)


def test_package_attribute_bake_stays_the_function():
    """``bake`` is both a function and the module holding it; importing the module by any route
    must leave ``ies_bake.bake`` the function."""
    code = ("import ies_bake\n"
            "from ies_bake.bake import BakeResult\n"          # binds the submodule on the package
            "assert callable(ies_bake.bake) and ies_bake.bake.__name__ == 'bake', ies_bake.bake\n"
            "from ies_bake import bake\n"
            "assert bake is sys.modules['ies_bake.bake'].bake and ies_bake.BakeResult is BakeResult\n")
    _modules_after("import sys\n" + code)
    _modules_after("import sys, ies_bake\nassert callable(ies_bake.bake)\n" + code)


def test_bake_without_previews_loads_only_what_it_uses(tmp_path):
    """A whole CLI bake (no previews, stderr not a terminal): the OpenCL, Embree and EXR packages
    are loaded because they are used; the progress bar, previews and UV generator are not."""
    from ies_bake.demo import build_demo_scene

    scene = build_demo_scene(tmp_path / "demo.glb")
    out = tmp_path / "out"
    code = ("import ies_bake.cli\n"
            f"rc = ies_bake.cli.main(['bake', {str(scene)!r}, '-o', {str(out)!r}, '--resolution', '16',"
            " '--samples', '1', '--no-previews'])\n"
            "assert rc == 0, rc\n")
    mods = _modules_after(code)
    assert (out / "report.json").is_file()
    assert {"numpy", "pyopencl", "embreex", "OpenEXR"} <= mods
    assert not {"matplotlib", "tqdm", "xatlas", "trimesh", "PIL"} & mods


def _full_modules_after(code: str) -> set[str]:
    """Every module name in sys.modules of a fresh interpreter after running ``code``."""
    probe = code + "\nimport sys, json\nprint('MODULES ' + json.dumps(sorted(sys.modules)))\n"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("MODULES ")][-1]
    return set(json.loads(line[len("MODULES "):]))


def test_default_bake_skips_the_server_the_bounces_and_the_uv_generator(tmp_path):
    """A CLI bake with the default outputs (previews, viewer page, report.html) and no bounces:
    the viewer's server (http.server, webbrowser), the bounce gathers, the UV generator, the
    HMAC machinery behind ``secrets`` and numpy.ma (which np.unique and np.percentile import)
    are never imported."""
    from ies_bake.demo import build_demo_scene

    scene = build_demo_scene(tmp_path / "demo.glb")
    out = tmp_path / "out"
    code = ("import ies_bake.cli\n"
            f"rc = ies_bake.cli.main(['bake', {str(scene)!r}, '-o', {str(out)!r}, '--resolution', '16',"
            " '--samples', '1'])\n"
            "assert rc == 0, rc\n")
    mods = _full_modules_after(code)
    assert (out / "index.html").is_file() and (out / "report.html").is_file()
    assert {"ies_bake.outputs.viewer", "ies_bake.outputs.preview", "PIL"} <= mods
    unused = {"http.server", "webbrowser", "secrets", "hmac", "ies_bake.indirect.maps", "ies_bake.indirect.gather",
              "ies_bake.scene.uvgen", "ies_bake.outputs.serve", "xatlas", "numpy.ma"}
    assert not unused & mods, sorted(unused & mods)
