"""issue 10: the library's run_compare and sweep lock their output folder themselves (not only the CLI)."""

from __future__ import annotations

import pytest

from c3bf import _io
from c3bf.study import compare, sweep
from test_io import _hold


def _no_work(*args, **kwargs):
    raise AssertionError("the work started although the output folder is locked by another run")


@pytest.mark.parametrize("run", ["compare", "sweep"])
def test_a_locked_folder_is_refused_before_any_work(tmp_path, monkeypatch, run):
    proc = _hold(tmp_path)
    try:
        if run == "compare":
            monkeypatch.setattr(compare, "run_rows", _no_work)
            call = lambda: compare.run_compare(samples=2, out_dir=tmp_path, progress=False, plots=False)  # noqa: E731
        else:
            monkeypatch.setattr(sweep, "run_rows", _no_work)
            call = lambda: sweep.sweep(samples=2, gammas=(1.0,), margins=(0.0,), out_dir=tmp_path, plot=False)  # noqa: E731
        with pytest.raises(_io.OutputBusyError, match=f"pid {proc.pid}"):
            call()
    finally:
        proc.kill()
        proc.wait()


def test_the_lock_is_held_during_the_run_and_nested_under_run_output(tmp_path, monkeypatch):
    seen = []

    def fake_rows(*args, **kwargs):
        seen.append((tmp_path / _io.LOCK_NAME).exists())
        with pytest.raises(_io.OutputBusyError):  # another taker is refused while the run works
            _io.OutputLock(tmp_path).acquire()
        return []

    monkeypatch.setattr(sweep, "run_rows", fake_rows)
    monkeypatch.setattr(sweep, "wilson_interval", lambda k, n: (0.0, 0.0, 0.0))
    monkeypatch.setattr(sweep, "bootstrap_interval", lambda *a, **k: (0.0, 0.0, 0.0))
    with _io.RunOutput(tmp_path, ["c3bf", "sweep"]):  # the CLI's lock: the library's is then no second lock
        sweep.sweep(samples=2, gammas=(1.0,), margins=(0.0,), barriers=(), out_dir=tmp_path, plot=False)
    sweep.sweep(samples=2, gammas=(1.0,), margins=(0.0,), barriers=(), out_dir=tmp_path, plot=False)
    assert seen == [True, True]
    assert not (tmp_path / _io.LOCK_NAME).exists()  # released after the run
