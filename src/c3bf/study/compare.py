"""Monte-Carlo comparison of barriers on the same random encounters (``c3bf compare``).

For ``samples`` encounters of :mod:`c3bf.study.generators` (seeded) and each
barrier, the encounter is simulated by the lockstep batch simulator
(:class:`c3bf.sim.batch.BatchSimulator`: the reference laws of
:mod:`c3bf.control`, the batched CBF-QP :class:`c3bf.batch.BatchSafetyFilter`
with ``W = I``, control period 0.05 s held over two RK4 steps of the plant,
the sample's own horizon, obstacle lists padded with masked entries, a run
stopped at a crash), plus once without obstacles to get the obstacle-free
reference path.  Outputs in ``out_dir``:

``runs.csv``
    one row per (sample, barrier), sorted by sample then barrier order:
    ``sample, barrier, collided`` (true clearance < 0 at some instant),
    ``crashed`` (< -1 mm: the run stops there), ``infeasible_steps, steps, infeasible_step_frac,
    any_infeasible, reached_goal, time_to_goal_s, min_clearance_m,
    path_length_m, ref_path_length_m, path_length_ratio, max_speed_mps``
    (largest speed of the reference point, m/s) and the sample's
    features (``n_obstacles, max_obstacle_speed_mps, speed_ratio, approach,
    start_clearance_m, start_safe_all, start_safe_<barrier>``).
    ``path_length_ratio`` = path length to the goal over the obstacle-free
    reference run's; ``time_to_goal_s`` and the ratio are empty when the goal
    was not reached.  Floats are rounded to 9 significant digits.
``summary.json`` / ``summary.md``
    rates with Wilson intervals, means and clearance quantiles with seeded
    bootstrap intervals (:mod:`c3bf.study.stats`), overall and split by
    ``start_safe_all``.
``*.png``
    rates against obstacle speed and count, clearance histograms (if
    matplotlib is installed).

Work is cut into chunks of ``chunk_size`` consecutive samples (default
:func:`auto_chunk`: a worker's share in one lockstep batch, so the per-step cost
of the batch is spread over as many rows as possible); chunks run in a
``ProcessPoolExecutor`` (``executor="local"``) or as Ray tasks
(``executor="ray"``).  Each row of the batch simulator is computed as if it were
alone (absent obstacles masked, its own horizon and stop), and rows are sorted
afterwards, so the same seed gives the same ``runs.csv`` for any chunking, any
executor and any number of jobs.
"""

from __future__ import annotations

import csv
import math
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Collection, Iterable, Sequence

import numpy as np

from c3bf import _io
from c3bf.barriers.base import available_barriers
from c3bf.errors import C3BFInputError
from c3bf.sim.batch import BatchResult, BatchSimulator
from c3bf.study.generators import MODEL_SPECS, Sample, generate_sample
from c3bf.study.stats import RATE_METRICS, format_summary, summarize, wilson_interval

__all__ = ["run_compare", "run_chunk", "simulate_samples", "run_rows", "write_rows", "read_rows", "RUN_COLUMNS",
           "plot_compare", "filter_options", "effective_margin", "auto_chunk", "index_chunks",
           "progress_callback", "csv_cell", "round9", "check_run_options", "read_csv_rows",
           "finish_figure"]

#: outcome columns of runs.csv (the sample's features follow)
RUN_COLUMNS = (
    "sample",
    "barrier",
    "collided",
    "crashed",
    "infeasible_steps",
    "steps",
    "infeasible_step_frac",
    "any_infeasible",
    "reached_goal",
    "time_to_goal_s",
    "min_clearance_m",
    "path_length_m",
    "ref_path_length_m",
    "path_length_ratio",
    "max_speed_mps",
)
DEFAULT_BARRIERS = ("c3bf", "hocbf", "ho-sqrt", "ellipse")
#: smallest and largest default number of samples per task (:func:`auto_chunk`), and tasks per worker
DEFAULT_CHUNK = 50
MAX_CHUNK = 1000
TASKS_PER_JOB = 4
#: a run with true clearance below this is a crash (and stops), m; any clearance < 0 is a collision
CRASH_CLEARANCE = -1e-3
#: control period (s) and RK4 steps per period of the simulated encounters
CONTROL_DT = 0.05
SUBSTEPS = 2


def filter_options(bare: bool = False) -> dict[str, Any]:
    """The study's filter options: the model's limits and the sampled-data margin for :data:`CONTROL_DT`.

    ``bare=True``: neither (the paper's setting: no limit rows, no sampled-data margin).
    """
    return {"limits": False, "sample_period": None} if bare else {"limits": True, "sample_period": CONTROL_DT}


def effective_margin(model: str, margin: float = 0.0, bare: bool = False) -> float:
    """``margin`` plus the sampled-data margin the study's filters add (none when ``bare``), m."""
    if bare:
        return float(margin)
    from c3bf.filter.config import sampled_margin
    from c3bf.models.base import make_model

    return float(margin) + sampled_margin(make_model(model), CONTROL_DT)


def study_barrier(model: str, barrier: str, margin: float = 0.0, bare: bool = False) -> Any:
    """The barrier the study runs for ``barrier``: the name, except ``c3bf-horizon``, whose horizon is
    the scene's (:meth:`~c3bf.barriers.horizon.HorizonC3BF.for_scene`: the model's speed limit and
    ``a_max``, the generator's fastest obstacle ``SPEED_RATIO_MAX v_r`` and its largest enclosing radius, the same
    for every chunk)."""
    if barrier != "c3bf-horizon":
        return barrier
    from c3bf.barriers.horizon import HorizonC3BF
    from c3bf.models.base import make_model
    from c3bf.study.generators import SPEED_RATIO_MAX

    mdl = make_model(model)
    r_max = MODEL_SPECS[model].obstacle_radius[1] + mdl.default_radius + effective_margin(model, margin, bare)
    return HorizonC3BF.for_scene(mdl, SPEED_RATIO_MAX * float(mdl.params.v_max), r_max)


def simulate_samples(
    model: str, barrier: str | None, samples: Sequence[Sample], gamma: float = 1.0, margin: float = 0.0,
    with_obstacles: bool = True, backend: str = "auto", bare: bool = False, parallel: bool = False,
) -> BatchResult:
    """Simulate ``samples`` with one barrier (``None``/``"none"``: unfiltered) in one lockstep batch.

    Obstacle lists are padded to the batch's largest count with masked entries
    (absent: they neither constrain nor collide); each sample runs for its own
    ``horizon_s`` and stops at a crash (clearance < :data:`CRASH_CLEARANCE`) or
    at its goal (``MODEL_SPECS[model].goal_tol``).  ``with_obstacles=False``
    gives the obstacle-free reference runs.  The filter enforces the model's
    limits and adds the sampled-data margin for :data:`CONTROL_DT`
    (:func:`filter_options`) unless ``bare``.  ``parallel``: the compiled filter's rows on all cores
    (:class:`~c3bf.sim.batch.BatchSimulator`'s option; the rows do not change).
    """
    B = len(samples)
    d = 2
    K = max((s.n_obstacles for s in samples), default=0) if with_obstacles else 0
    C = np.zeros((B, K, d))
    V = np.zeros((B, K, d))
    R = np.ones((B, K))
    M = np.zeros((B, K), dtype=bool)
    for i, s in enumerate(samples[:B] if K else ()):
        k = s.n_obstacles
        C[i, :k], V[i, :k], R[i, :k], M[i, :k] = s.centers, s.velocities, s.radii, True
    sim = BatchSimulator(
        model, None if barrier in (None, "none") else study_barrier(model, barrier, margin, bare), gamma, margin,
        control_dt=CONTROL_DT,
        substeps=SUBSTEPS, stop_clearance=CRASH_CLEARANCE, goal_tol=MODEL_SPECS[model].goal_tol, backend=backend,
        filter_options=filter_options(bare), parallel=parallel,
    )
    return sim.run(
        np.stack([s.x0 for s in samples]).astype(float), np.stack([s.goal for s in samples]).astype(float), C, V, R,
        mask=M, horizon=np.array([s.horizon_s for s in samples], dtype=float),
    )


def round9(x: float) -> float:
    """Round to 9 significant digits (stable CSV text of the studies' rows); NaN and inf pass through."""
    x = float(x)
    if not math.isfinite(x) or x == 0.0:
        return x
    return float(f"{x:.9g}")


def run_chunk(
    model: str,
    barriers: Sequence[str],
    seed: int,
    indices: Sequence[int],
    gamma: float = 1.0,
    margin: float = 0.0,
    sample_options: dict | None = None,
    bare: bool = False,
) -> list[dict[str, Any]]:
    """Rows of ``runs.csv`` for samples ``indices`` and every barrier (one worker's task).

    Start safety is judged with the radius the filter enforces (``margin`` plus the sampled-data
    margin unless ``bare``, :func:`effective_margin`).
    """
    warnings.simplefilter("ignore")  # relative-degree warnings of the ellipse barrier: reported in the docs
    opts = dict(sample_options or {})
    samples = [generate_sample(model, seed, int(i), margin=effective_margin(model, margin, bare), **opts)
               for i in indices]
    ref = simulate_samples(model, None, samples, gamma, margin, with_obstacles=False, bare=bare)
    rows: list[dict[str, Any]] = []
    per_barrier = {b: simulate_samples(model, b, samples, gamma, margin, bare=bare) for b in barriers}
    for i, s in enumerate(samples):
        feats = s.features()
        for b in barriers:
            r = per_barrier[b]
            reached = bool(r.reached_goal[i])
            steps = int(r.steps[i])
            ref_len = float(ref.path_length[i]) if ref.reached_goal[i] else math.nan
            ratio = float(r.path_length[i]) / ref_len if reached and ref_len > 0 else math.nan
            row = {
                "sample": s.index,
                "barrier": b,
                "collided": bool(r.collided[i]),
                "crashed": bool(r.crashed[i]),
                "infeasible_steps": int(r.infeasible_steps[i]),
                "steps": steps,
                "infeasible_step_frac": round9(r.infeasible_steps[i] / steps) if steps else 0.0,
                "any_infeasible": bool(r.infeasible_steps[i] > 0),
                "reached_goal": reached,
                "time_to_goal_s": round9(r.time_to_goal[i]) if reached else math.nan,
                "min_clearance_m": round9(r.min_clearance[i]),
                "path_length_m": round9(r.path_length[i]),
                "ref_path_length_m": round9(ref_len),
                "path_length_ratio": round9(ratio),
                "max_speed_mps": round9(r.peak_speed[i]),
            }
            row.update(feats)
            rows.append(row)
    return rows


def index_chunks(samples: int, size: int) -> list[list[int]]:
    """Consecutive index chunks ``[0, size), [size, 2 size), ...`` covering ``range(samples)``."""
    return [list(range(a, min(a + size, samples))) for a in range(0, samples, size)]


def auto_chunk(samples: int, jobs: int) -> int:
    """Default samples per task: every sample of a worker's share in one lockstep batch.

    ``ceil(samples / (jobs * TASKS_PER_JOB))`` (one task per process when ``jobs = 1``; a few per worker
    otherwise, so a slow chunk does not leave the others idle), clipped to ``[DEFAULT_CHUNK, MAX_CHUNK]``.
    The chunking never changes a row (each row of the batch simulator is computed as if alone, obstacle
    padding masked): only the wall time depends on it.
    """
    share = -(-int(samples) // (int(jobs) * (1 if jobs <= 1 else TASKS_PER_JOB)))
    return max(DEFAULT_CHUNK, min(MAX_CHUNK, share))


def progress_callback(total: int, enabled: bool, desc: str, unit: str = "sample") -> Callable[[int], None]:
    """``update(n)``: a tqdm bar on stderr advanced by ``n`` (closed at ``total``); a no-op when not ``enabled``."""
    if not enabled:
        return lambda n: None
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)

    def upd(n: int) -> None:
        bar.update(n)
        if bar.n >= total:
            bar.close()

    return upd


def execute(
    fn: Callable[..., Any],
    tasks: list[tuple],
    jobs: int,
    executor: str,
    address: str | None,
    progress: Callable[[int], None] | None = None,
    size: Callable[[tuple], int] | None = None,
) -> list[Any]:
    """Run ``fn(*task)`` for every task, serially, in a process pool (``"local"``, ``jobs`` workers) or as Ray
    tasks (``"ray"``, at ``address`` or a local Ray of ``jobs`` CPUs); results in task order.

    ``progress(size(task))`` is called as each task finishes (``size`` defaults to 1 per task).
    """
    results: list[Any] = [None] * len(tasks)
    size = (lambda t: 1) if size is None else size

    def done(k: int) -> None:
        if progress is not None:
            progress(size(tasks[k]))

    if executor == "ray":
        try:
            import ray
        except ImportError:
            raise C3BFInputError(
                "executor 'ray': expected the optional dependency ray to be installed "
                "(pip install 'c3bf[ray]' or pip install ray); it is not"
            ) from None
        started = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
            if address:
                kw["address"] = address
            else:
                kw["num_cpus"] = jobs
            ray.init(**kw)
            started = True
        try:
            remote = ray.remote(fn)
            refs = [remote.remote(*t) for t in tasks]
            pending = {ref: k for k, ref in enumerate(refs)}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    k = pending.pop(ref)
                    results[k] = ray.get(ref)
                    done(k)
        finally:
            if started:
                ray.shutdown()
        return results
    if jobs <= 1 or len(tasks) == 1:
        for k, t in enumerate(tasks):
            results[k] = fn(*t)
            done(k)
        return results
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futs = {pool.submit(fn, *t): k for k, t in enumerate(tasks)}
        for fut in as_completed(futs):
            k = futs[fut]
            results[k] = fut.result()
            done(k)
    return results


def check_run_options(command: str, samples: int, jobs: int | None, executor: str) -> int:
    """Validate a study's ``--samples``, ``--jobs`` and ``--executor``; return the number of workers.

    ``jobs = None`` means every core (``os.cpu_count()``).  Errors name ``command`` and the option, e.g.
    ``compare --jobs: expected an integer >= 1, got 0``.

    Raises
    ------
    C3BFInputError
        ``samples`` or ``jobs`` not an integer >= 1 (booleans refused), or ``executor`` not ``"local"`` or
        ``"ray"``.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise C3BFInputError(f"{command} --samples: expected an integer >= 1, got {samples!r}")
    if jobs is None:
        jobs = os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise C3BFInputError(f"{command} --jobs: expected an integer >= 1, got {jobs!r}")
    if executor not in ("local", "ray"):
        raise C3BFInputError(f"{command} --executor: expected 'local' or 'ray', got {executor!r}")
    return int(jobs)


def _check_common(model: str, samples: int, jobs: int | None, executor: str, barriers: Iterable[str]) -> tuple[int, tuple[str, ...]]:
    if model not in MODEL_SPECS:
        raise C3BFInputError(f"compare --model: expected one of {sorted(MODEL_SPECS)}, got {model!r}")
    jobs = check_run_options("compare", samples, jobs, executor)
    bars = tuple(barriers)
    known = set(available_barriers()) | {"none"}
    if not bars:
        raise C3BFInputError("compare --barriers: expected at least one barrier, got none")
    for b in bars:
        if b not in known:
            raise C3BFInputError(f"compare --barriers: unknown barrier {b!r}; expected some of {sorted(known)}")
    if len(set(bars)) != len(bars):
        raise C3BFInputError(f"compare --barriers: expected distinct names, got {list(bars)}")
    return int(jobs), bars


def run_rows(
    model: str = "unicycle",
    barriers: Sequence[str] = DEFAULT_BARRIERS,
    samples: int = 200,
    seed: int = 0,
    jobs: int | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: bool = False,
    gamma: float = 1.0,
    margin: float = 0.0,
    chunk_size: int | None = None,
    sample_options: dict | None = None,
    bare: bool = False,
) -> list[dict[str, Any]]:
    """Simulate and return the rows of ``runs.csv`` (sorted by sample, then barrier order).

    ``bare``: the paper's filter (no limit rows, no sampled-data margin); default: both on.
    ``chunk_size``: samples per task (default :func:`auto_chunk`); it does not change the rows.
    """
    jobs, bars = _check_common(model, samples, jobs, executor, barriers)
    if chunk_size is None:
        chunk_size = auto_chunk(int(samples), jobs)
    elif isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise C3BFInputError(f"chunk_size: expected an integer >= 1 (or None), got {chunk_size!r}")
    tasks = [
        (model, bars, int(seed), idx, float(gamma), float(margin), sample_options, bool(bare))
        for idx in index_chunks(int(samples), int(chunk_size))
    ]
    upd = progress_callback(int(samples), progress, f"compare {model}")
    chunks = execute(run_chunk, tasks, jobs, executor, address, upd, size=lambda t: len(t[3]))
    order = {b: k for k, b in enumerate(bars)}
    rows = [r for ch in chunks for r in ch]
    rows.sort(key=lambda r: (r["sample"], order[r["barrier"]]))
    return rows


def csv_cell(v: Any) -> Any:
    """A CSV cell of a study's rows: booleans as 0/1, NaN as empty, anything else as it is."""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, float) and math.isnan(v):
        return ""
    return v


def write_rows(rows: Sequence[dict[str, Any]], path: Path | str) -> Path:
    """Write rows as CSV (booleans as 0/1, NaN as empty), atomically (a temporary file renamed at the end)."""
    path = Path(path)
    cols = list(RUN_COLUMNS) + [k for k in rows[0] if k not in RUN_COLUMNS] if rows else list(RUN_COLUMNS)
    with _io.atomic_open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: csv_cell(r[k]) for k in cols})
    return path


def read_csv_rows(path: Path | str, text: Collection[str], number: Callable[[str, str], Any]) -> list[dict[str, Any]]:
    """Read a study's CSV back: the ``text`` columns as read, empty cells as NaN, any other cell
    ``number(key, cell)``."""
    out = []
    with Path(path).open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.append({k: v if k in text else math.nan if v == "" else number(k, v) for k, v in r.items()})
    return out


def _run_number(key: str, cell: str) -> float | int:
    """A number cell of ``runs.csv``: integral values as int, except the clearance (always float)."""
    f = float(cell)
    return int(f) if f.is_integer() and key not in ("min_clearance_m",) else f


def read_rows(path: Path | str) -> list[dict[str, Any]]:
    """Read ``runs.csv`` back (numbers as float/int, empty cells as NaN)."""
    return read_csv_rows(path, ("barrier", "approach"), _run_number)


# --------------------------------------------------------------------- plots
def _bins(values: np.ndarray, edges: Sequence[float]) -> np.ndarray:
    return np.clip(np.digitize(values, edges[1:-1]), 0, len(edges) - 2)


def finish_figure(fig: Any, legend_ax: Any, title: str, path: Path | str, legend_size: float = 8,
                  title_size: float = 9) -> str:
    """A study figure's end: the legend on ``legend_ax``, the suptitle (when ``title``), written to ``path``
    (:func:`c3bf._io.write_figure`, 110 dpi); returns ``str(Path(path))``."""
    legend_ax.legend(fontsize=legend_size)
    if title:
        fig.suptitle(title, fontsize=title_size)
    return str(_io.write_figure(path, fig, dpi=110))


def plot_compare(rows: Sequence[dict[str, Any]], barriers: Sequence[str], out_dir: Path | str, title: str = "") -> list[str]:
    """Rates against obstacle speed ratio and count (Wilson 95 % bars); clearance histograms.

    matplotlib is imported here only; raises ImportError if it is missing.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    paths: list[str] = []
    groups = [
        ("speed_ratio", [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0 + 1e-9], "largest obstacle speed / robot speed"),
        ("n_obstacles", [1, 4, 7, 10, 13, 16, 21], "number of obstacles"),
    ]
    for feat, edges, xlabel in groups:
        fig, axs = plt.subplots(1, len(RATE_METRICS), figsize=(5 * len(RATE_METRICS), 3.8), sharex=True)
        centers = 0.5 * (np.array(edges[:-1]) + np.array(edges[1:]))
        for b in barriers:
            sel = [r for r in rows if r["barrier"] == b]
            x = np.array([float(r[feat]) for r in sel])
            bi = _bins(x, edges)
            for ax, (key, label) in zip(axs, RATE_METRICS):
                est, lo, hi = [], [], []
                for k in range(len(edges) - 1):
                    vals = [bool(r[key]) for r, bb in zip(sel, bi) if bb == k]
                    p, l, h = wilson_interval(sum(vals), len(vals))
                    est.append(p)
                    lo.append(p - l if len(vals) else np.nan)
                    hi.append(h - p if len(vals) else np.nan)
                ax.errorbar(centers, est, yerr=[lo, hi], marker="o", ms=3, capsize=2, label=b)
                ax.set_title(label)
                ax.set_xlabel(xlabel)
                ax.set_ylim(-0.02, 1.02)
        axs[0].set_ylabel("rate (95 % Wilson interval)")
        paths.append(finish_figure(fig, axs[0], title, out / f"rates_vs_{feat}.png"))
    fig, axs = plt.subplots(1, 2, figsize=(12, 4))
    zoom = np.linspace(-0.01, 0.01, 41)
    for b in barriers:
        c = np.array([float(r["min_clearance_m"]) for r in rows if r["barrier"] == b])
        c = np.sort(c[np.isfinite(c)])
        if c.size == 0:
            continue
        axs[0].step(c, np.arange(1, c.size + 1) / c.size, where="post", label=b)
        axs[1].hist(np.clip(c, zoom[0], zoom[-1]), bins=zoom, histtype="step", label=b)
    axs[0].set_xscale("symlog", linthresh=1e-4)
    axs[0].set_xlabel("minimum true clearance over the run [m] (symlog; < 0: overlap)")
    axs[0].set_ylabel("fraction of runs (empirical CDF)")
    axs[1].set_xlabel("minimum true clearance [m], zoom on +-1 cm (ends clipped)")
    axs[1].set_ylabel("runs")
    for ax in axs:
        ax.axvline(0.0, color="k", lw=0.8)
    paths.append(finish_figure(fig, axs[0], title, out / "clearance_hist.png"))
    return paths


def run_compare(
    model: str = "unicycle",
    barriers: Sequence[str] = DEFAULT_BARRIERS,
    samples: int = 200,
    seed: int = 0,
    jobs: int | None = None,
    executor: str = "local",
    address: str | None = None,
    out_dir: Path | str = "out/compare",
    progress: bool = True,
    gamma: float = 1.0,
    margin: float = 0.0,
    chunk_size: int | None = None,
    plots: bool = True,
    sample_options: dict | None = None,
    bare: bool = False,
) -> str:
    """Compare barriers on the same seeded random encounters; write CSV, summary and plots.

    Parameters
    ----------
    model : {"unicycle", "bicycle", "point2d"}
    barriers : sequence of str
        Barrier names (``"none"`` = unfiltered reference).
    samples : int
        Number of random encounters (each run with every barrier).
    seed : int
    jobs : int, optional
        Worker processes (default: all cores). Does not change the results.
    executor : {"local", "ray"}
        ``"ray"`` runs the chunks as Ray tasks on the cluster at ``address``
        (or a local Ray instance without one).
    address : str, optional
    out_dir : path
    progress : bool
        Progress bar on stderr.
    gamma, margin : float
        Class-K gain and safety margin (m) of every barrier.
    chunk_size : int, optional
        Samples per task (default :func:`auto_chunk`: one lockstep batch per worker's share).  The rows
        do not depend on it, nor on ``jobs`` or the executor.
    plots : bool
    sample_options : dict, optional
        Keyword options of :func:`~c3bf.study.generators.generate_sample`.
    bare : bool
        The paper's filter: no speed/state limit rows and no sampled-data margin.  Default (False):
        the model's limits and the sampled-data margin for the control period (:func:`filter_options`).

    Returns
    -------
    str
        The summary table (Markdown) and the list of files written.
    """
    with _io.folder_lock(out_dir, "run_compare out_dir") as out:  # one run per folder (issue 10)
        return _run_compare(model, barriers, samples, seed, jobs, executor, address, out, progress, gamma, margin,
                            chunk_size, plots, sample_options, bare)


def _run_compare(model, barriers, samples, seed, jobs, executor, address, out, progress, gamma, margin, chunk_size,
                 plots, sample_options, bare) -> str:
    """:func:`run_compare` in the locked folder ``out``."""
    t0 = time.perf_counter()
    rows = run_rows(
        model, barriers, samples, seed, jobs, executor, address, progress, gamma, margin, chunk_size, sample_options,
        bare,
    )
    wall = time.perf_counter() - t0
    bars = tuple(barriers)
    files = [str(write_rows(rows, out / "runs.csv"))]
    summary = summarize(rows, bars, seed=seed)
    meta = {
        "model": model,
        "barriers": list(bars),
        "samples": int(samples),
        "seed": int(seed),
        "gamma": float(gamma),
        "margin_m": float(margin),
        "bare": bool(bare),
        "limits": not bare,
        "sampled_margin_m": effective_margin(model, 0.0, bare),
        "executor": executor,
        "jobs": int(jobs) if jobs else (os.cpu_count() or 1),
        "chunk_size": int(chunk_size) if chunk_size is not None else auto_chunk(
            int(samples), int(jobs) if jobs else (os.cpu_count() or 1)),
        "wall_time_s": round(wall, 2),
        "sample_options": sample_options or {},
    }
    title = (
        f"c3bf compare: model={model}, {samples} samples x {len(bars)} barriers, seed={seed}, "
        f"gamma={gamma}, margin={margin} m, "
        + ("bare (no limits, no sampled-data margin)" if bare
           else f"limits on, sampled-data margin {effective_margin(model, 0.0, bare) * 1e3:.2f} mm")
    )
    # strict JSON: undefined statistics (empty splits) become null, named in the object's "nulls"
    _io.write_json(out / "summary.json", {"meta": meta, "summary": summary})
    table = format_summary(summary, title="## " + title)
    _io.write_text(out / "summary.md", table + f"\nwall time {wall:.1f} s ({executor}, jobs={jobs})\n")
    files += [str(out / "summary.json"), str(out / "summary.md")]
    note = ""
    if plots:
        try:
            files += plot_compare(rows, bars, out, title)
        except ImportError:
            note = "\n(plots skipped: matplotlib is not installed; pip install 'c3bf[viz]')"
    return table + f"\nwall time {wall:.1f} s\nwritten: " + ", ".join(files) + note
