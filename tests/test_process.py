"""ies_bake.process: the ``ies-bake`` process runs OpenBLAS on one thread, unless the user chose,
and a library import never touches the environment."""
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
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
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
            "print(json.dumps([os.environ.get('OPENBLAS_NUM_THREADS')]))\n")
    assert _run(code) == [None]


def test_the_cli_sets_it_for_its_own_process():
    code = ("import json, os, sys\nimport ies_bake.cli as cli\n"
            "rc = cli.main(['devices'])\n"
            "print(json.dumps([rc, os.environ.get('OPENBLAS_NUM_THREADS')]))\n")
    _rc, value = _run(code)
    assert value == "1"
