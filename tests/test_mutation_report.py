"""The `make mutants` table: mutmut's per-module results and the explained survivors."""

from __future__ import annotations

import json

import pytest

from activeteleop.tools.dev import mutation_report


def _meta(root, module: str, codes: dict) -> None:
    path = root / (module + ".meta")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"exit_code_by_key": codes}))


def test_counts_per_module_and_unexplained_survivors(tmp_path, capsys):
    mutants = tmp_path / "mutants"
    _meta(mutants, "pkg/a.py", {"pkg.a.x_f__mutmut_1": 1, "pkg.a.x_f__mutmut_2": 0,
                                "pkg.a.x_f__mutmut_3": 36, "pkg.a.x_g__mutmut_1": 33})
    _meta(mutants, "pkg/b.py", {"pkg.b.x_h__mutmut_1": 1, "pkg.b.x_h__mutmut_2": None})
    results = {r.module: r for r in mutation_report.collect(mutants)}
    a, b = results["pkg/a.py"], results["pkg/b.py"]
    assert (a.tried, a.killed, a.timeout, a.survived, a.no_tests) == (4, 1, 1, 1, 1)
    assert a.survival == pytest.approx(0.5)
    assert a.survivors == ["pkg.a.x_f__mutmut_2", "pkg.a.x_g__mutmut_1"]
    assert (b.tried, b.not_checked, b.survival) == (1, 1, 0.0)

    survivors = tmp_path / "survivors.toml"
    survivors.write_text('[survivors]\n"pkg.a.x_f__mutmut_2" = "equivalent: same result"\n')
    out = tmp_path / "m.json"
    code = mutation_report.main(["--mutants", str(mutants), "--survivors", str(survivors),
                                 "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 1 and "unexplained: pkg.a.x_g__mutmut_1" in printed
    assert f"2 survivors, 1 explained in {survivors} (1 equivalent, 0 kept)" in printed
    assert "total" in printed and "50.0 %" in printed
    assert json.loads(out.read_text())["unexplained"] == ["pkg.a.x_g__mutmut_1"]

    survivors.write_text('[survivors]\n"pkg.a.x_f__mutmut_2" = "equivalent: same"\n'
                         '"pkg.a.x_g__mutmut_1" = "kept: a log line"\n'
                         '"pkg.b.x_h__mutmut_1" = "kept: it was killed since"\n')
    assert mutation_report.main(["--mutants", str(mutants), "--survivors", str(survivors),
                                 "--markdown"]) == 0  # every survivor explained; one stale entry
    printed = capsys.readouterr().out
    assert "stale explanation (it no longer survives; remove it if it stays so): " \
           "pkg.b.x_h__mutmut_1" in printed
    assert "2 survivors, 2 explained" in printed and "(1 equivalent, 1 kept)" in printed
    assert "| pkg/a.py | 4 | 1 | 1 | 1 | 1 | 50.0 % |" in printed


def test_a_reason_must_say_equivalent_or_kept(tmp_path, capsys):
    survivors = tmp_path / "s.toml"
    survivors.write_text('[survivors]\n"m" = "because"\n')
    with pytest.raises(ValueError, match="must start with equivalent: or kept:"):
        mutation_report.load_explanations(survivors)
    _meta(tmp_path / "mutants", "pkg/a.py", {"pkg.a.x_f__mutmut_1": 1})
    with pytest.raises(SystemExit):
        mutation_report.main(["--mutants", str(tmp_path / "mutants"), "--survivors",
                              str(survivors)])
    assert "survivors.'m': the reason must start with" in capsys.readouterr().err


def test_no_results_is_an_error_not_an_empty_table(tmp_path, capsys):
    with pytest.raises(SystemExit):
        mutation_report.main(["--mutants", str(tmp_path / "nowhere")])
    assert "make mutants" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        mutation_report.main(["--mutants", str(tmp_path / "empty")])
