"""Stiff and extreme cases: every check of ``lift check-stability`` as a test."""
import pytest

from lift_dl import cli, stability

CASES = [pytest.param(c, id=c.case, marks=[pytest.mark.slow] if c.slow else [])
         for c in stability.CHECKS]


@pytest.mark.parametrize("check", CASES)
def test_stability_case(check):
    passed, figure = check.run()
    assert passed, f"{check.case}: {figure}"


def test_cases_cover_the_brief():
    names = " ".join(c.case for c in stability.CHECKS)
    for word in ("COS_MIN", "1 view", "2 views", "128 views", "N=16", "N=512", "all-zero", "constant",
                 "1e-8", "1e8", "negative", "NaN", "weight 0", "huge weight", "float32", "conditioning"):
        assert word in names


def test_command_prints_the_table(capsys):
    assert cli.COMMANDS["check-stability"][0] == "lift_dl.stability:main"
    assert stability.main(["--only", "COS_MIN"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split("|")[0].strip() == "case"
    assert "| pass   |" in out and "2 of 2 cases pass" in out


def test_failures_are_reported_not_raised(monkeypatch):
    def broken():
        raise RuntimeError("boom")
    monkeypatch.setattr(stability, "CHECKS", [stability.Check("broken case", broken),
                                              stability.Check("false case", lambda: (False, "x=1"))])
    results = stability.run_checks()
    assert [(r.passed, r.figure) for r in results] == [(False, "RuntimeError: boom"), (False, "x=1")]
    assert stability.main([]) == 1
