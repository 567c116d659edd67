"""Output files that are never half written, and never outside the output folder.

One mechanism for every file the package writes (metrics, CSV tables, JSON
summaries, reports, pictures):

* :func:`atomic_path` / :func:`atomic_open` / :func:`write_text` /
  :func:`write_json` / :func:`write_csv`: the content goes to a temporary file
  in the destination's folder, is flushed and ``fsync``-ed, then
  ``os.replace``-d over the destination.  An interrupt (Ctrl-C, ``SIGKILL``,
  power loss after the rename is durable) leaves either the old file or the
  complete new one, never a truncated new one.  A killed writer may leave a
  hidden ``.NAME.XXXX.tmp.EXT`` file beside the destination; it is never read.
* :func:`dumps_strict`: strict JSON (``allow_nan=False``).  NaN and +-inf become
  ``null`` and the enclosing object gets a ``"nulls"`` list saying which key
  held which non-finite value.
* :class:`OutputLock`: an exclusive lock of an output folder for one run (a
  ``.c3bf.lock`` file holding the pid, locked with ``fcntl.flock``); a second
  run into the same folder is refused with one line naming the holder.  The
  kernel releases the lock when its holder dies, so a stale lock file (dead pid)
  is simply taken over.
* :class:`RunOutput`: a run's output folder: checked before any work
  (:func:`prepare_out_dir`), locked, a ``manifest.json`` with status
  ``"running"`` written first (replacing any previous manifest) and rewritten
  LAST with status ``"complete"``, the files written (size, sha256) and the
  command.  A folder whose manifest is missing or not ``"complete"`` is
  recognisably incomplete.
* :func:`safe_name`: a single safe path component from a free-form name (a
  scenario's ``name``), so derived paths stay inside the output root.
"""

from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import json
import math
import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from c3bf.errors import C3BFInputError

try:  # POSIX; elsewhere the lock falls back to an O_EXCL lock file
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "OutputError",
    "OutputBusyError",
    "LOCK_NAME",
    "MANIFEST_NAME",
    "atomic_path",
    "atomic_open",
    "write_text",
    "write_bytes",
    "write_json",
    "write_csv",
    "write_figure",
    "strict_json",
    "dumps_strict",
    "safe_name",
    "inside",
    "prepare_out_dir",
    "OutputLock",
    "RunOutput",
    "read_manifest",
    "is_complete",
]

#: lock file of an output folder
LOCK_NAME = ".c3bf.lock"
#: run manifest of an output folder (written last)
MANIFEST_NAME = "manifest.json"
_TMP_RE = re.compile(r"^\..+\.tmp(\.[^.]*)?$")


class OutputError(C3BFInputError):
    """An output folder or file that cannot be used (checked before any work)."""


class OutputBusyError(OutputError):
    """The output folder is locked by another live run."""


# ------------------------------------------------------------ atomic writes
def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - filesystems without directory fsync
        pass
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary name ends in the destination's suffix (``.png``, ``.gif``,
    ``.mp4``), so writers that pick a format from the name (matplotlib, Pillow,
    imageio) can write to it directly.  On an exception (including
    ``KeyboardInterrupt``) the temporary file is removed and ``path`` is left as
    it was.

    Examples
    --------
    >>> with atomic_path(out / "trajectory.png") as tmp:   # doctest: +SKIP
    ...     fig.savefig(tmp)
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp" + dest.suffix, dir=dest.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        with open(tmp, "rb+") as fh:  # the writer may have closed its own handle without fsync
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(dest.parent)


@contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "w", *, encoding: str | None = "utf-8", newline: str | None = None
) -> Iterator[IO[Any]]:
    """``open`` for writing whose result appears at ``path`` only when the block completes."""
    if not any(c in mode for c in "wx") or "+" in mode:
        raise C3BFInputError(f"atomic_open mode: expected 'w', 'wb', 'x' or 'xb', got {mode!r}")
    binary = "b" in mode
    with atomic_path(path) as tmp:
        with open(tmp, "wb" if binary else "w", encoding=None if binary else encoding,
                  newline=None if binary else newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return ``Path(path)``."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return ``Path(path)``."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_figure(path: str | os.PathLike, fig: Any, *, dpi: float | None = None) -> Path:
    """Lay out the matplotlib figure ``fig`` (``tight_layout``), save it to ``path`` atomically, close it.

    ``dpi`` (dots per inch) defaults to matplotlib's ``savefig.dpi``; returns ``Path(path)``.
    """
    import matplotlib.pyplot as plt

    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:  # the picture appears whole or not at all
            if dpi is None:
                fig.savefig(tmp)
            else:
                fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
    return Path(path)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON (:func:`dumps_strict`) to ``path`` atomically."""
    return write_text(path, dumps_strict(obj, indent=indent) + "\n")


def write_csv(
    path: str | os.PathLike, columns: Sequence[str], rows: Iterable[Mapping[str, Any]], cell: Any = None
) -> Path:
    """Write a CSV table (header ``columns``, one line per row) to ``path`` atomically.

    ``cell(value) -> str`` formats each value (default ``str``; ``None`` -> empty).
    """
    fmt = cell or (lambda v: "" if v is None else v)
    with atomic_open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt(r.get(k)) for k in columns})
    return Path(path)


# ------------------------------------------------------------ strict JSON
def _nonfinite(v: float) -> str:
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _clean(obj: Any, where: str, pending: list[dict]) -> Any:
    """JSON-ready copy of ``obj``; non-finite floats -> None, noted in ``pending`` (key relative to ``where``)."""
    if isinstance(obj, dict):
        out: dict[str, Any] = {}
        mine: list[dict] = []
        for k, v in obj.items():
            out[str(k)] = _clean(v, str(k), mine)
        if mine:
            out["nulls" if "nulls" not in out else "null_reasons"] = mine
        return out
    if isinstance(obj, (list, tuple)):
        inner: list[dict] = []
        res = [_clean(v, f"[{i}]", inner) for i, v in enumerate(obj)]
        pending.extend({"key": where + n["key"], "value": n["value"]} for n in inner)
        return res
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist(), where, pending)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if math.isfinite(v):
            return v
        pending.append({"key": where, "value": _nonfinite(v)})
        return None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    return str(obj)


def strict_json(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` accepts with ``allow_nan=False``.

    NumPy scalars and arrays become Python numbers and lists, paths and other
    objects their ``str``; a NaN or +-inf becomes ``None`` and the nearest
    enclosing dict gets ``"nulls": [{"key": "a.b[2]", "value": "nan"}, ...]``
    (``"null_reasons"`` if it already has a ``"nulls"`` key).  Non-finite
    values outside any dict become ``None`` without a note.
    """
    return _clean(obj, "", [])


def dumps_strict(obj: Any, *, indent: int | None = 2) -> str:
    """``json.dumps(strict_json(obj), allow_nan=False)``: never ``NaN`` / ``Infinity`` in the text."""
    return json.dumps(strict_json(obj), indent=indent, allow_nan=False)


# ------------------------------------------------------------ paths
_UNSAFE = re.compile(r"[^A-Za-z0-9._+\-=@]+")


def safe_name(name: Any, default: str = "run") -> str:
    """A single, safe path component made from ``name``.

    Separators (``/``, ``\\``), ``.``/``..`` components, drive colons, control
    characters and spaces are replaced, so ``"/abs/dir"`` -> ``"abs_dir"`` and
    ``"../../x"`` -> ``"x"``; no leading dot; at most 100 characters; ``default``
    when nothing but separators and replacement characters is left.
    """
    parts = [p for p in re.split(r"[\\/]+", str(name)) if p not in ("", ".", "..")]
    s = _UNSAFE.sub("_", "_".join(parts)).lstrip(".")
    s = s[:100].rstrip(".")
    return s if s.strip("_") else default


def inside(root: str | os.PathLike, name: Any) -> Path:
    """``root / safe_name(name)``, checked to lie inside ``root``."""
    r = Path(root)
    p = r / safe_name(name)
    if os.path.commonpath([os.path.abspath(p), os.path.abspath(r)]) != os.path.abspath(r):  # pragma: no cover
        raise OutputError(f"output name {name!r}: expected a path inside {str(r)!r}")
    return p


def prepare_out_dir(path: str | os.PathLike, outputs: Sequence[str] = (), *, what: str = "--out") -> Path:
    """Check (and create) an output folder BEFORE any work; return it as a Path.

    Refused with one line (:class:`OutputError`): an existing non-folder at
    ``path``; a folder that cannot be created or written; an entry of
    ``outputs`` (file names the run will write, e.g. ``"metrics.json"``) that
    exists inside it as a folder.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what} {str(p)!r}: expected a folder (or a new name), got an existing file")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{what} {str(p)!r}: cannot create the output folder ({exc.strerror})") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".c3bf-write-test.", suffix=".tmp", dir=p)
    except OSError as exc:
        raise OutputError(f"{what} {str(p)!r}: cannot write into the output folder ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)
    for name in outputs:
        q = p / name
        if q.is_dir():
            raise OutputError(f"{what} {str(p)!r}: {name!r} inside it is a folder; expected a file name to write")
    return p


# ------------------------------------------------------------ lock
def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:  # pragma: no cover
        return False
    return True


def _read_pid(path: Path) -> int | None:
    try:
        text = path.read_text().split()
        return int(text[0]) if text else None
    except (OSError, ValueError):
        return None


class OutputLock:
    """Exclusive lock of an output folder, held for one run.

    Parameters
    ----------
    folder : path
        The output folder (must exist).
    what : str
        How the folder is named in the refusal (``"--out"``).

    The lock file ``folder/.c3bf.lock`` holds the pid of the holder.  With
    ``fcntl`` (POSIX) the lock is ``flock(LOCK_EX | LOCK_NB)``, released by the
    kernel when the holder exits or dies; otherwise the file is created with
    ``O_EXCL`` and a file whose pid is no longer running is taken over.
    """

    #: folders (resolved) whose lock this process holds: a nested :func:`folder_lock` on one of them is a no-op
    _held: set = set()

    def __init__(self, folder: str | os.PathLike, what: str = "--out") -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.what = what
        self._fd: int | None = None

    def _busy(self, pid: int | None) -> OutputBusyError:
        who = f"pid {pid}" if pid is not None else "an unknown process"
        return OutputBusyError(
            f"{self.what} {str(self.folder)!r} is in use by another c3bf run ({who}); "
            "wait for it to finish or choose another output folder"
        )

    def acquire(self) -> "OutputLock":
        """Take the lock or raise :class:`OutputBusyError` naming the holder."""
        if self._fd is not None:
            return self
        if fcntl is None:  # pragma: no cover - Windows
            return self._acquire_excl()
        for _ in range(10):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise self._busy(_read_pid(self.path)) from None
            try:  # the file may have been removed by the previous holder between open and flock
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                os.fsync(fd)
                self._fd = fd
                OutputLock._held.add(str(self.folder.resolve()))
                return self
            os.close(fd)
        raise self._busy(_read_pid(self.path))  # pragma: no cover - extreme contention

    def _acquire_excl(self) -> "OutputLock":  # pragma: no cover - Windows
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                pid = _read_pid(self.path)
                if pid is not None and _pid_alive(pid):
                    raise self._busy(pid) from None
                self.path.unlink(missing_ok=True)  # stale: its holder is gone
                continue
            os.write(fd, f"{os.getpid()}\n".encode())
            self._fd = fd
            return self
        raise self._busy(_read_pid(self.path))

    def release(self) -> None:
        """Release the lock and remove the lock file."""
        if self._fd is None:
            return
        OutputLock._held.discard(str(self.folder.resolve()))
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)  # closing releases the flock
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


@contextmanager
def folder_lock(folder: str | os.PathLike, what: str = "out_dir") -> Iterator[Path]:
    """Check and create ``folder`` (:func:`prepare_out_dir`) and hold its :class:`OutputLock` for the ``with`` block (the library functions'
    lock; re-entrant: a folder this process already locks, e.g. through :class:`RunOutput`, is not locked
    twice).  Raises :class:`OutputBusyError` when another run holds it."""
    folder = prepare_out_dir(folder, what=what)  # checked (and created) before the work
    if str(folder.resolve()) in OutputLock._held:
        yield folder
        return
    with OutputLock(folder, what):
        yield folder


# ------------------------------------------------------------ manifest
def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(folder: str | os.PathLike) -> dict | None:
    """The manifest of an output folder, or ``None`` when it has none (or an unreadable one)."""
    try:
        data = json.loads((Path(folder) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_complete(folder: str | os.PathLike, *, verify: bool = False) -> bool:
    """Whether ``folder`` holds a complete run: manifest status ``"complete"``
    (and, with ``verify``, every listed file present with its size and sha256)."""
    m = read_manifest(folder)
    if not m or m.get("status") != "complete":
        return False
    if verify:
        for f in m.get("files", []):
            p = Path(folder) / f["path"]
            if not p.is_file() or p.stat().st_size != f["bytes"] or _sha256(p) != f["sha256"]:
                return False
    return True


class RunOutput:
    """The output folder of one run: checked, locked, written atomically, manifest last.

    Parameters
    ----------
    folder : path
        Output folder (created).
    command : sequence of str, optional
        The command line recorded in the manifest (default ``sys.argv``).
    outputs : sequence of str
        File names the run will write directly in ``folder`` (checked by
        :func:`prepare_out_dir` before any work).
    what : str
        How the folder is named in error messages.

    Use as a context manager around the whole run.  On entry: the folder is
    checked, the lock taken, and ``manifest.json`` is replaced by one with
    status ``"running"``.  :meth:`write_text`, :meth:`write_json`,
    :meth:`write_csv` and :meth:`path` (for pictures) write atomically and
    record the file; :meth:`record` records a file written by other code.  On a
    normal exit the manifest is rewritten LAST with status ``"complete"`` and
    every recorded file's size and sha256 (with ``scan=True`` also every file
    modified in the folder during the run); on an exception it says
    ``"interrupted"`` or ``"failed"``.  The lock is released in every case.
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        command: Sequence[str] | None = None,
        outputs: Sequence[str] = (),
        *,
        what: str = "--out",
        scan: bool = False,
    ) -> None:
        self.folder = Path(folder)
        self.command = list(sys.argv if command is None else command)
        self.outputs = tuple(outputs)
        self.what = what
        self.scan = scan
        self.files: list[Path] = []
        self.lock = OutputLock(self.folder, what)
        self.started = ""
        self._t0 = 0.0

    # -- files
    def record(self, path: str | os.PathLike) -> Path:
        """Record a written file for the manifest (a path as written, or relative to the folder); return it."""
        full = Path(path)
        if not full.exists() and (self.folder / full).exists():
            full = self.folder / full
        if full not in self.files:
            self.files.append(full)
        return full

    @contextmanager
    def path(self, name: str | os.PathLike) -> Iterator[Path]:
        """``atomic_path(folder / name)``, recorded on success (for pictures and other writers)."""
        dest = self.folder / name
        with atomic_path(dest) as tmp:
            yield tmp
        self.record(dest)

    def write_text(self, name: str | os.PathLike, text: str) -> Path:
        """Atomic :func:`write_text` of ``folder / name``, recorded."""
        return self.record(write_text(self.folder / name, text))

    def write_json(self, name: str | os.PathLike, obj: Any) -> Path:
        """Atomic strict :func:`write_json` of ``folder / name``, recorded."""
        return self.record(write_json(self.folder / name, obj))

    def write_csv(self, name: str | os.PathLike, columns: Sequence[str], rows: Iterable[Mapping[str, Any]],
                  cell: Any = None) -> Path:
        """Atomic :func:`write_csv` of ``folder / name``, recorded."""
        return self.record(write_csv(self.folder / name, columns, rows, cell))

    # -- manifest
    def _manifest(self, status: str, error: str | None = None) -> dict:
        files = list(self.files)
        if self.scan and status == "complete":
            for p in sorted(self.folder.rglob("*")):
                if (p.is_file() and p.name not in (LOCK_NAME, MANIFEST_NAME) and not _TMP_RE.match(p.name)
                        and p.stat().st_mtime >= self._t0 - 1.0 and p not in files):
                    files.append(p)
        listed = []
        for p in files:
            if p.is_file():
                listed.append({"path": Path(os.path.relpath(p, self.folder)).as_posix(),
                               "bytes": p.stat().st_size, "sha256": _sha256(p)})
        out: dict[str, Any] = {
            "status": status,
            "command": self.command,
            "pid": os.getpid(),
            "started": self.started,
        }
        if status != "running":
            out["finished"] = _now()
        if error:
            out["error"] = error
        out["files"] = listed
        return out

    def _write_manifest(self, status: str, error: str | None = None) -> None:
        write_json(self.folder / MANIFEST_NAME, self._manifest(status, error))

    def __enter__(self) -> "RunOutput":
        prepare_out_dir(self.folder, (*self.outputs, MANIFEST_NAME), what=self.what)
        self.lock.acquire()
        try:
            import time

            self._t0 = time.time()
            self.started = _now()
            self._write_manifest("running")
        except BaseException:
            self.lock.release()
            raise
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if exc_type is None:
                self._write_manifest("complete")
            else:
                status = "interrupted" if issubclass(exc_type, KeyboardInterrupt) else "failed"
                try:
                    self._write_manifest(status, f"{exc_type.__name__}: {exc}"[:500])
                except Exception:  # pragma: no cover - keep the original error
                    pass
        finally:
            self.lock.release()
