"""c3bf._io: atomic writes under interrupts, strict JSON, safe names, the output lock and the manifest."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from c3bf import _io
from c3bf.errors import C3BFInputError

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _python(code: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC}
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"writer ended early: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("writer never reached the middle of its file")
        time.sleep(0.02)


def _strict_loads(text: str):
    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


# ------------------------------------------------------------------ interrupts
WRITER = """
    import sys, time
    from pathlib import Path
    from c3bf._io import write_csv
    dest, flag = Path(sys.argv[1]), Path(sys.argv[2])

    def rows():
        for i in range(400):
            if i == 240:               # the issue's case: cut at 240 of 400 rows
                flag.write_text("mid")
                time.sleep(60)
            yield {"i": i, "x": i * 0.5}

    write_csv(dest, ["i", "x"], rows())
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
@pytest.mark.parametrize("existing", [True, False])
def test_interrupted_csv_writer_leaves_old_file_or_nothing(tmp_path, sig, existing):
    dest, flag = tmp_path / "runs.csv", tmp_path / "flag"
    old = "i,x\n0,0.0\n"
    if existing:
        dest.write_text(old)
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(WRITER), str(dest), str(flag)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for(flag, proc)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    assert proc.returncode != 0
    if existing:
        assert dest.read_text() == old  # never the 240-row cut of the new table
    else:
        assert not dest.exists()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name not in ("runs.csv", "flag")]
    if sig == signal.SIGINT:  # KeyboardInterrupt: the temporary file is removed
        assert leftovers == []
    else:  # SIGKILL may leave a hidden temporary, never the destination
        assert all(n.startswith(".runs.csv.") and ".tmp" in n for n in leftovers), leftovers


def test_atomic_path_keeps_the_suffix_and_cleans_up_on_error(tmp_path):
    dest = tmp_path / "pic.png"
    dest.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with _io.atomic_path(dest) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp != dest
            tmp.write_bytes(b"half")
            raise RuntimeError("plotting failed")
    assert dest.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [dest]
    with _io.atomic_path(dest) as tmp:
        tmp.write_bytes(b"new")
    assert dest.read_bytes() == b"new" and sorted(tmp_path.iterdir()) == [dest]
    mask = os.umask(0)
    os.umask(mask)
    assert dest.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's private 0600


# ------------------------------------------------------------------ strict JSON
def test_strict_json_turns_nonfinite_into_null_with_the_reason(tmp_path):
    obj = {"a": math.nan, "b": [1.0, np.inf], "c": {"d": -np.inf, "e": np.float32(2)}, "f": np.arange(2),
           "g": np.bool_(True), "h": tmp_path}
    text = _io.dumps_strict(obj)
    data = _strict_loads(text)
    assert data["a"] is None and data["b"] == [1.0, None] and data["c"]["d"] is None
    assert data["nulls"] == [{"key": "a", "value": "nan"}, {"key": "b[1]", "value": "inf"}]
    assert data["c"]["nulls"] == [{"key": "d", "value": "-inf"}] and data["c"]["e"] == 2.0
    assert data["f"] == [0, 1] and data["g"] is True and data["h"] == str(tmp_path)
    p = _io.write_json(tmp_path / "m.json", [{"t": math.nan}])
    assert _strict_loads(p.read_text()) == [{"t": None, "nulls": [{"key": "t", "value": "nan"}]}]


# ------------------------------------------------------------------ names
@pytest.mark.parametrize("name, expected", [
    ("/abs/dir", "abs_dir"), ("../../x", "x"), ("..", "run"), ("", "run"), (".hidden", "hidden"),
    ("a b/c", "a_b_c"), ("C:\\x\\..\\y", "C__x_y"), ("ok_name-1.2", "ok_name-1.2"), ("\x00\n", "run"),
])
def test_safe_name_is_one_component_inside_the_root(tmp_path, name, expected):
    s = _io.safe_name(name)
    assert s == expected
    p = _io.inside(tmp_path / "out", name)
    assert p.parent == tmp_path / "out" and p.name == s and os.sep not in s and s not in (".", "..")


# ------------------------------------------------------------------ out folder
def test_prepare_out_dir_refuses_before_any_work(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(C3BFInputError, match="existing file"):
        _io.prepare_out_dir(f)
    (tmp_path / "d" / "metrics.json").mkdir(parents=True)
    with pytest.raises(C3BFInputError, match="'metrics.json' inside it is a folder"):
        _io.prepare_out_dir(tmp_path / "d", ["metrics.json"])
    ok = tmp_path / "metrics.json"  # a folder named like an output is fine when it is a writable folder
    assert _io.prepare_out_dir(ok, ["metrics.json"]) == ok and ok.is_dir()
    assert _io.prepare_out_dir(tmp_path / "new" / "deep").is_dir()
    with pytest.raises(C3BFInputError, match="cannot create"):
        _io.prepare_out_dir(f / "below-a-file")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc (a folder no one can write)")
def test_prepare_out_dir_refuses_an_unwritable_folder():
    with pytest.raises(C3BFInputError, match="cannot write into"):
        _io.prepare_out_dir("/proc")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_prepare_out_dir_refuses_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(C3BFInputError, match="cannot write into"):
            _io.prepare_out_dir(ro)
    finally:
        ro.chmod(0o700)


# ------------------------------------------------------------------ lock
HOLDER = """
    import sys, time
    from c3bf._io import OutputLock
    lock = OutputLock(sys.argv[1]).acquire()
    print("held", flush=True)
    time.sleep(120)
"""


def _hold(folder: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC}
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(HOLDER), str(folder)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held", proc.stderr.read()
    return proc


def test_second_lock_is_refused_naming_the_holder_and_taken_over_when_it_dies(tmp_path):
    proc = _hold(tmp_path)
    try:
        with pytest.raises(_io.OutputBusyError) as err:
            _io.OutputLock(tmp_path).acquire()
        msg = str(err.value)
        assert f"pid {proc.pid}" in msg and "\n" not in msg and "another c3bf run" in msg
    finally:
        proc.kill()
        proc.wait()
    # the holder died without releasing: its lock file (with its dead pid) is stale and taken over
    assert (tmp_path / _io.LOCK_NAME).read_text().split() == [str(proc.pid)]
    with _io.OutputLock(tmp_path) as lock:
        assert lock.held and (tmp_path / _io.LOCK_NAME).read_text().split() == [str(os.getpid())]
    assert not (tmp_path / _io.LOCK_NAME).exists()


def test_lock_is_exclusive_within_one_process_too(tmp_path):
    with _io.OutputLock(tmp_path):
        with pytest.raises(_io.OutputBusyError, match=f"pid {os.getpid()}"):
            _io.OutputLock(tmp_path).acquire()
    with _io.OutputLock(tmp_path):
        pass


# ------------------------------------------------------------------ manifest
def test_manifest_is_written_last_with_sizes_and_hashes(tmp_path):
    import hashlib

    with _io.RunOutput(tmp_path, ["c3bf", "test"], ["a.json"]) as run:
        assert _io.read_manifest(tmp_path)["status"] == "running" and not _io.is_complete(tmp_path)
        run.write_json("a.json", {"x": 1})
        run.write_text("sub/b.txt", "hello")
        with run.path("c.png") as tmp:
            tmp.write_bytes(b"\x89PNG")
    m = _io.read_manifest(tmp_path)
    assert m["status"] == "complete" and m["command"] == ["c3bf", "test"]
    files = {f["path"]: f for f in m["files"]}
    assert set(files) == {"a.json", "sub/b.txt", "c.png"}
    body = (tmp_path / "sub" / "b.txt").read_bytes()
    assert files["sub/b.txt"]["bytes"] == len(body) and files["sub/b.txt"]["sha256"] == hashlib.sha256(body).hexdigest()
    assert _io.is_complete(tmp_path, verify=True)
    (tmp_path / "a.json").write_text("tampered")
    assert _io.is_complete(tmp_path) and not _io.is_complete(tmp_path, verify=True)
    assert not (tmp_path / _io.LOCK_NAME).exists()


def test_failed_or_interrupted_run_is_recognisably_incomplete(tmp_path):
    with _io.RunOutput(tmp_path, ["first"]):
        pass
    assert _io.is_complete(tmp_path)
    for exc, status in ((RuntimeError("boom"), "failed"), (KeyboardInterrupt(), "interrupted")):
        with pytest.raises(type(exc)):
            with _io.RunOutput(tmp_path, ["second"]):
                raise exc
        m = _io.read_manifest(tmp_path)
        assert m["status"] == status and m["command"] == ["second"] and not _io.is_complete(tmp_path)
    # the lock was released each time
    with _io.OutputLock(tmp_path):
        pass


def test_killed_run_leaves_a_running_manifest_not_the_old_complete_one(tmp_path):
    with _io.RunOutput(tmp_path, ["old"]) as run:
        run.write_text("summary.json", "{}")
    proc = _python(f"""
        import time
        from c3bf._io import RunOutput
        with RunOutput({str(tmp_path)!r}, ["new"]) as run:
            run.write_text("runs.csv", "i\\n0\\n")
            print("writing", flush=True)
            time.sleep(120)
    """)
    assert proc.stdout.readline().strip() == "writing", proc.stderr.read()
    proc.kill()
    proc.wait()
    m = _io.read_manifest(tmp_path)
    assert m["status"] == "running" and m["command"] == ["new"] and not _io.is_complete(tmp_path)


def test_scan_records_files_written_by_other_code_during_the_run(tmp_path):
    old = tmp_path / "stale.png"
    old.write_bytes(b"old")
    past = time.time() - 3600
    os.utime(old, (past, past))
    with _io.RunOutput(tmp_path, ["x"], scan=True):
        (tmp_path / "runs.csv").write_text("i\n")
        (tmp_path / ".runs.csv.abc.tmp.csv").write_text("temp")
    names = [f["path"] for f in _io.read_manifest(tmp_path)["files"]]
    assert names == ["runs.csv"]  # not the stale picture, the temporary, the lock or the manifest


# ------------------------------------------------------------------ call sites in study/
def test_compare_rows_are_written_whole_or_not_at_all(tmp_path):
    from c3bf.study.compare import RUN_COLUMNS, read_rows, write_rows

    row = {k: 1.0 for k in RUN_COLUMNS} | {"barrier": "c3bf", "approach": "head-on"}
    dest = write_rows([row, row], tmp_path / "runs.csv")
    before = dest.read_text()
    broken = [row] * 240 + [{"barrier": "c3bf"}] + [row] * 159  # row 241 fails mid-table
    with pytest.raises(KeyError):
        write_rows(broken, dest)
    assert dest.read_text() == before and len(read_rows(dest)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.csv"]


# ------------------------------------------------------------------ limits
def test_filter_refuses_more_than_max_obstacles_per_call_at_once():
    from c3bf import SafetyFilter, make_model
    from c3bf._checks import MAX_OBSTACLES
    from c3bf.geometry import Obstacle

    f = SafetyFilter(make_model("unicycle"), "c3bf")
    x, u = np.array([0.0, 0.0, 0.0, 0.2, 0.0]), np.zeros(2)
    many = [Obstacle(center=[5.0 + 0.01 * i, 3.0], radius=0.1) for i in range(MAX_OBSTACLES + 1)]
    for call in (f, f.call_reference):
        t0 = time.monotonic()
        with pytest.raises(C3BFInputError, match="obstacles per call: expected at most 1,000, got 1,001"):
            call(x, u, many)
        assert time.monotonic() - t0 < 1.0  # refused before any barrier evaluation
    u_safe, info = f(x, u, many[:MAX_OBSTACLES])  # the limit itself is accepted
    assert np.all(np.isfinite(u_safe)) and len(info.h) == MAX_OBSTACLES


# ------------------------------------------------------------------ figures
def test_write_figure_saves_whole_png_and_closes_the_figure(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2), dpi=50)
    ax.plot([0, 1], [0, 1])
    dest = _io.write_figure(tmp_path / "sub" / "f.png", fig, dpi=40)
    assert dest == tmp_path / "sub" / "f.png"
    assert dest.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["f.png"]  # no temporary left beside it
    assert not plt.fignum_exists(fig.number)
    from PIL import Image

    assert Image.open(dest).size == (80, 80)  # 2 in x 40 dpi: the dpi given wins over the figure's
