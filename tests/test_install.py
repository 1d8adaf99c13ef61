"""A plain (non-editable) install into a fresh virtualenv finds its kernels and profiles: the demo
runs from an unrelated folder and writes sensible lightmaps."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_install_runs_demo_from_another_folder(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    # the running environment's site-packages provide the (large) dependencies through a .pth
    # file; ies_bake itself is built and installed fresh, exactly as `pip install .` does
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(site, "_ies_bake_test_deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    # build from a copy so the checkout gets no build/ or egg-info left behind
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "dist")
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for name in ("ies_bake", "kernels"):
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    r = subprocess.run([py, "-m", "pip", "install", "--no-deps", "--quiet", str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    # the installed package, not the checkout, must be what runs
    r = subprocess.run([py, "-c", "import ies_bake, ies_bake.device.runner as r; print(ies_bake.__file__); print(r.kernel_dir())"],
                       capture_output=True, text=True, cwd=work, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    mod_file, kdir = r.stdout.split()
    assert str(REPO) not in mod_file and str(REPO) not in kdir and str(src) not in kdir
    exe = env_dir / "bin" / "ies-bake"
    r = subprocess.run([exe, "demo", "-o", "out", "--texel-density", "8", "--samples", "1", "--json"],
                       capture_output=True, text=True, cwd=work, env=env, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    report = json.loads(r.stdout)
    out = work / "out"
    stats = {i["name"]: i for i in report["instances"]}
    for inst in report["instances"]:
        assert (out / inst["exr"]).stat().st_size > 1000
    assert stats["floor"]["lux_mean"] > 20                                   # a lit floor
    walls = {n: s["lux_mean"] for n, s in stats.items() if n.startswith("wall_")}
    assert max(walls, key=walls.get) == "wall_east"                        # the washed wall
    # the floor under the table, read back from the EXR with the installed package
    probe = (
        "import numpy as np, ies_bake\n"
        "from ies_bake.demo import TABLE_CENTER\n"
        "sc = ies_bake.load_scene('out/demo_room.glb')\n"
        "f = next(i for i in sc.instances if i.name == 'floor')\n"
        "p = sc.origin + f.positions.astype(float)\n"
        "A = np.c_[p[:, [0, 2]], np.ones(len(p))]\n"
        "coef = np.linalg.lstsq(A, f.uvs.astype(float), rcond=None)[0]\n"
        "u, v = np.array([TABLE_CENTER[0], TABLE_CENTER[2], 1.0]) @ coef\n"
        "img = ies_bake.read_exr('out/floor.exr').layers['direct']  # the demo bakes 3 bounces\n"
        "print(img[int(v * img.shape[0]), int(u * img.shape[1])].mean())\n")
    r = subprocess.run([py, "-c", probe], capture_output=True, text=True, cwd=work, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert float(r.stdout) < 0.3 * stats["floor"]["lux_mean"]               # the table's shadow
