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


def test_ab_gap_idles_before_every_timed_process_only(tmp_path, monkeypatch):
    ab = _ab()
    events = []
    real_run = ab.run_once
    monkeypatch.setattr(ab, "run_once", lambda checkout, args: (events.append("run"), real_run(checkout, args))[1])
    res = ab.ab(REPO, REPO, ["--version"], 2, gap=0.25, sleep=lambda s: events.append(s))
    # two untimed warm-ups, then (idle, run) for each of the 2 x 2 timed processes
    assert events == ["run", "run"] + [0.25, "run"] * 4
    assert res["gap_seconds"] == 0.25 and len(res["base"]["wall_seconds"]) == 2
    events.clear()
    ab.ab(REPO, REPO, ["--version"], 1, sleep=lambda s: events.append(s))
    assert events == ["run"] * 4            # no gap: nothing idles


def _fake_checkout(root: Path, answer: str) -> Path:
    """A folder laid out as a checkout whose ``ies_bake.cli`` prints ``answer`` to stderr and
    exits 3: which package a child imported shows in the error ab.py reports."""
    pkg = root / "ies_bake"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "cli.py").write_text(f"import sys\nprint({answer!r}, file=sys.stderr)\nsys.exit(3)\n")
    return root


def test_each_side_runs_its_own_checkout_even_from_inside_another(tmp_path, monkeypatch, capsys):
    # run from inside this checkout (where `python -m` would import it first): the fake base's own
    # cli must be the one that runs, and its failure is reported as that side's
    ab = _ab()
    fake = _fake_checkout(tmp_path / "fake", "fake checkout's cli ran")
    monkeypatch.chdir(REPO)
    assert ab.main(["--base", str(fake), "--head", str(REPO), "-n", "1", "--", "--version"]) == 2
    err = capsys.readouterr().err
    assert "fake checkout's cli ran" in err and f"under {fake}" in err
    ab.check_side(REPO)                       # this checkout resolves to itself


def test_a_side_whose_package_is_shadowed_is_refused(tmp_path, monkeypatch):
    # a folder with ies_bake/__init__.py whose children would import another copy (here: the
    # probe sees a different file) is refused before anything is timed
    ab = _ab()
    fake = _fake_checkout(tmp_path / "fake", "x")
    monkeypatch.setattr(ab, "PROBE", "print('/elsewhere/ies_bake/__init__.py')")
    import pytest
    with pytest.raises(ab.CommandFailed, match="imports ies_bake from /elsewhere"):
        ab.check_side(fake)


def test_a_gap_that_is_not_a_sane_number_of_seconds_is_one_line_and_exit_2(capsys):
    ab = _ab()
    for bad in ("nan", "inf", "-1", "1e300", str(ab.MAX_GAP_S + 1)):
        assert ab.main(["--base", str(REPO), "-n", "1", "--gap", bad, "--", "--version"]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("ab.py: --gap must be between 0 and"), (bad, err)
