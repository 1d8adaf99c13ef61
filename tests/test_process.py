"""ies_bake.process: the ``ies-bake`` process runs OpenBLAS on one thread and keeps numpy's arrays
off transparent huge pages, unless the user chose otherwise, and a library import never touches
the environment; the process ends through exit_now, which keeps what a normal exit does (the exit
handlers, the buffered output, the exit code)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

PROBE = ("import json, os, sys\n"
         "{before}\n"
         "import ies_bake.process as p\n"
         "set_here = p.single_thread_blas()\n"
         "print(json.dumps([set_here, os.environ.get('OPENBLAS_NUM_THREADS')]))\n")


def _run(code: str, **env_changes) -> list:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMPY_MADVISE_HUGEPAGE")}
    env.update(env_changes)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_one_blas_thread_is_set_before_numpy_and_only_then():
    assert _run(PROBE.format(before="")) == [True, "1"]
    # numpy already loaded: OpenBLAS has read its setting, so nothing is changed
    assert _run(PROBE.format(before="import numpy")) == [False, None]


def test_the_users_own_thread_settings_are_kept():
    assert _run(PROBE.format(before=""), OPENBLAS_NUM_THREADS="3") == [False, "3"]
    assert _run(PROBE.format(before=""), OMP_NUM_THREADS="2") == [False, None]


def test_importing_the_package_leaves_the_environment_alone():
    code = ("import json, os\nimport ies_bake\nfrom ies_bake import BakeSettings\n"
            "print(json.dumps([os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('NUMPY_MADVISE_HUGEPAGE')]))\n")
    assert _run(code) == [None, None]


def test_the_cli_sets_it_for_its_own_process():
    code = ("import json, os, sys\nimport ies_bake.cli as cli\n"
            "rc = cli.main(['devices'])\n"
            "print(json.dumps([rc, os.environ.get('OPENBLAS_NUM_THREADS')]))\n")
    _rc, value = _run(code)
    assert value == "1"


HUGE_PROBE = ("import json, os\n"
              "{before}\n"
              "import ies_bake.process as p\n"
              "set_here = p.no_numpy_hugepages()\n"
              "import numpy\n"
              "get = getattr(numpy._core.multiarray, '_get_madvise_hugepage', None)\n"
              "print(json.dumps([set_here, os.environ.get('NUMPY_MADVISE_HUGEPAGE'), get() if get else None]))\n")


def _run_huge(before: str, **env_changes) -> list:
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    env.update(env_changes)
    out = subprocess.run([sys.executable, "-c", HUGE_PROBE.format(before=before)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_numpy_huge_pages_are_turned_off_before_numpy_and_only_then():
    set_here, value, numpy_uses = _run_huge("")
    assert (set_here, value) == (True, "0")
    if numpy_uses is not None:        # numpy read the switch: its arrays get no MADV_HUGEPAGE
        assert numpy_uses is False
    # numpy already imported: it has read its setting, so nothing is changed
    assert _run_huge("import numpy")[:2] == [False, None]


def test_the_users_own_huge_page_setting_is_kept():
    set_here, value, numpy_uses = _run_huge("", NUMPY_MADVISE_HUGEPAGE="1")
    assert (set_here, value) == (False, "1")
    if numpy_uses is not None:
        assert numpy_uses is True


def test_the_cli_turns_huge_pages_off_for_its_own_process():
    code = ("import json, os\nimport ies_bake.cli as cli\n"
            "rc = cli.main(['devices'])\n"
            "print(json.dumps([os.environ.get('NUMPY_MADVISE_HUGEPAGE')]))\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["0"]


def test_exit_now_runs_the_exit_handlers_flushes_and_keeps_the_code(tmp_path):
    marker, kept = tmp_path / "atexit.txt", tmp_path / "finalized"
    kept.mkdir()
    code = ("import atexit, pathlib, shutil, sys, tempfile, weakref\n"
            "import ies_bake.process as p\n"
            f"atexit.register(lambda: pathlib.Path({str(marker)!r}).write_text('ran'))\n"
            # a weakref finalizer (what tempfile.TemporaryDirectory uses) runs at exit too
            "class Holder: pass\n"
            "h = Holder()\n"
            f"weakref.finalize(h, shutil.rmtree, {str(kept)!r})\n"
            "sys.stdout.write('no newline, still buffered')\n"
            "sys.stderr.write('to stderr')\n"
            "p.exit_now(3)\n"
            "print('never reached')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 3
    assert out.stdout == "no newline, still buffered"
    assert out.stderr == "to stderr"
    assert marker.read_text() == "ran"
    assert not kept.exists()


def test_the_cli_module_exits_with_mains_code(tmp_path):
    # python -m ies_bake.cli goes through run() -> exit_now: the error line and code 2 survive
    out = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(tmp_path / "missing.gltf"),
                          "-o", str(tmp_path / "out")], capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.startswith("ies-bake: error:") and "missing.gltf" in out.stderr
    assert "Traceback" not in out.stderr
    out = subprocess.run([sys.executable, "-m", "ies_bake.cli", "devices"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.rstrip().endswith("numpy (reference twin, always available)")


def test_a_huge_page_value_numpy_cannot_read_is_one_line_and_exit_2(tmp_path):
    # numpy would fail to import on it; the CLI names the variable instead, before any work
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    env["NUMPY_MADVISE_HUGEPAGE"] = "abc"
    out = subprocess.run([sys.executable, "-m", "ies_bake.cli", "bake", str(tmp_path / "x.gltf"),
                          "-o", str(tmp_path / "out")], env=env, capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip() == ("ies-bake: error: NUMPY_MADVISE_HUGEPAGE: must be an integer, numpy's "
                                  "huge-page switch (0 off, 1 on), got 'abc'")
    assert not (tmp_path / "out").exists()
