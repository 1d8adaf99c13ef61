"""Every command in README.md runs (so the README cannot go stale).

The install and test lines (`python -m pip ...`, `python -m pytest`) are what `.ci/run` runs; every
other `sh` line and every `python` block is run here, in order, in one scratch folder. Benchmark
lines run with `--smoke` in place of their mode (the smallest sizes), since real runs take minutes.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def _env() -> dict:
    """The subprocesses import the same ies_bake as this test process."""
    import ies_bake

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(ies_bake.__file__).resolve().parents[1]),
                                         env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("ies-bake")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "ies_bake.cli"]


def test_readme_first_lines_are_install_demo_test():
    first = _blocks("sh")[0].strip().splitlines()
    assert first == ['python -m pip install .', 'ies-bake demo -o demo_out',
                     'python -m pip install ".[test]" && python -m pytest']
    ci = (REPO / ".ci" / "run").read_text()
    for line in ("python -m pip install .", "ies-bake demo -o demo_out",
                 'python -m pip install ".[test]" && python -m pytest'):
        assert line in ci


def test_every_readme_command_runs(tmp_path):
    ran = 0
    for block in _blocks("sh"):
        for line in block.strip().splitlines():
            if not line.strip() or line.startswith("python -m pip") or line.startswith("python -m pytest"):
                continue
            args = shlex.split(line)
            if args[0] == "ies-bake":
                cmd = _cli() + args[1:]
            elif args[:2] == ["python", "benchmarks/run.py"]:
                rest = [a for a in args[2:] if a != "--quick"]     # --smoke replaces the mode
                cmd = [sys.executable, str(REPO / "benchmarks" / "run.py"), *rest, "--smoke"]
            else:
                raise AssertionError(f"README command of unknown kind: {line}")
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=900, env=_env())
            assert r.returncode == 0, f"{line}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
            if "--json" in args and args[0] == "ies-bake":
                json.loads(r.stdout)
            ran += 1
    assert ran >= 6
    # what the commands promise exists
    assert (tmp_path / "demo_out" / "demo_room.glb").is_file()
    assert (tmp_path / "baked" / "floor.exr").is_file()
    assert (tmp_path / "wallwasher.png").read_bytes()[:4] == b"\x89PNG"
    for block in _blocks("python"):
        r = subprocess.run([sys.executable, "-c", block], capture_output=True, text=True, cwd=tmp_path, timeout=600, env=_env())
        assert r.returncode == 0, r.stderr[-3000:]
        assert "lux" in r.stdout and "(" in r.stdout
    assert (tmp_path / "api_out" / "report.json").is_file()
    assert json.loads((tmp_path / "bench.json").read_text())["summary"]["pairs_per_second"] > 0
