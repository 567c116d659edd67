"""`c3bf paper`: the report pipeline end to end on a subset of the scenarios.

The full run (every scenario, every barrier, animations) is timed by hand, not here:
tests never assert wall-clock times.  The pipeline tests are marked ``slow``.
"""

from __future__ import annotations

import re

import pytest

from c3bf.errors import C3BFInputError
from c3bf.paper import PAPER_BASELINES, run_paper

SUBSET = ["unicycle_turning", "quadrotor_pole"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return run_paper(out, jobs=1, animate=True, quick=True, progress=False, scenarios=SUBSET)


@pytest.mark.slow  # the report pipeline
def test_report_has_every_run_and_sections(report):
    md = report.read_text()
    html = report.with_suffix(".html").read_text()
    for name in SUBSET:
        assert name in md and name in html
    for barrier in PAPER_BASELINES:
        assert f"| {barrier} |" in md
    assert "c3bf-projection" in md  # the pole scenario runs with its own barrier
    for section in ("Validity", "Monte-Carlo comparison", "Run time"):
        assert section in md


@pytest.mark.slow  # the report pipeline
def test_every_picture_referenced_exists_and_is_not_empty(report):
    html = report.with_suffix(".html").read_text()
    refs = re.findall(r'src="([^"]+\.(?:png|gif|mp4))"', html)
    assert len(refs) >= 2 * (len(PAPER_BASELINES) + 1)
    for ref in refs:
        path = report.parent / ref
        assert path.exists(), ref
        assert path.stat().st_size > 5_000, ref
    assert any(r.endswith(".gif") for r in refs)  # the own-barrier run is animated
    assert any(r.endswith("3d.png") for r in refs)  # and the quadrotor has its 3D view


@pytest.mark.slow  # the report pipeline
def test_metrics_json_per_run(report):
    runs = list(report.parent.glob("*/*/metrics.json"))
    assert len(runs) == len(SUBSET) * (len(PAPER_BASELINES) + 1)


def test_unknown_scenario_rejected(tmp_path):
    with pytest.raises(C3BFInputError, match="no_such"):
        run_paper(tmp_path, jobs=1, progress=False, scenarios=["no_such"])


def test_progress_bar_on_stderr_only_for_a_terminal_unless_asked(capsys, monkeypatch):
    from c3bf.paper import _progress

    for enabled in (None, False):  # capsys' stderr is not a terminal
        step = _progress(2, "runs", enabled)
        step("a/b")
        step("c/d")
        assert capsys.readouterr() == ("", "")
    step = _progress(2, "runs", True)
    step("a/b")
    step("c/d")
    out, err = capsys.readouterr()
    assert out == "" and "runs" in err and "2/2" in err and "c/d" in err
    monkeypatch.setattr("sys.stderr.isatty", lambda: True)
    step = _progress(1, "tty", None)
    step()
    assert "1/1" in capsys.readouterr().err
