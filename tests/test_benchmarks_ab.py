"""benchmarks/ab.py, the interleaved A/B of one ``ies-bake`` command under two checkouts: both
sides run the same number of real processes, and the ratios are the medians' quotients."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _ab():
    spec = importlib.util.spec_from_file_location("ies_bake_benchmarks_ab", REPO / "benchmarks" / "ab.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_ab_runs_both_sides_and_reports_median_quotients(tmp_path, capsys):
    ab = _ab()
    out = tmp_path / "ab.json"
    assert ab.main(["--base", str(REPO), "--head", str(REPO), "-n", "2", "--json", str(out), "--", "--version"]) == 0
    res = json.loads(out.read_text())
    for side in ("base", "head"):
        assert len(res[side]["wall_seconds"]) == 2 and len(res[side]["cpu_seconds"]) == 2
        assert all(w > 0 for w in res[side]["wall_seconds"])
    assert res["head_over_base_wall"] == res["head"]["wall_median"] / res["base"]["wall_median"]
    assert res["head_over_base_cpu"] == res["head"]["cpu_median"] / max(res["base"]["cpu_median"], 1e-9)
    assert "head / base" in capsys.readouterr().out


def test_ab_refuses_a_folder_that_is_not_a_checkout(tmp_path, capsys):
    ab = _ab()
    assert ab.main(["--base", str(tmp_path), "--", "--version"]) == 2
    assert "not an ies_bake checkout" in capsys.readouterr().err
    assert ab.main(["--base", str(REPO)]) == 2          # no "--": nothing to run
    assert "usage" in capsys.readouterr().err
    # a command that fails is one line naming the side and the command's own error, exit 2
    missing = tmp_path / "missing.gltf"
    assert ab.main(["--base", str(REPO), "-n", "1", "--", "bake", str(missing), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exited 2 under" in err[0] and "missing.gltf" in err[0]
