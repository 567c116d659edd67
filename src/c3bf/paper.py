"""``c3bf paper``: reproduce the paper's experiments with pictures.

Runs every built-in scenario with the scenario's own barrier (C3BF, or the
projection C3BF for long obstacles) and with the baselines (HOCBF, HO-sqrt,
ellipse CBF) and the unfiltered reference, writes per-run ``metrics.json``
and pictures, then a report (``report.md`` and ``report.html``) with the
metrics table, the pictures side by side, the Table I validity check and a
quick Monte-Carlo comparison.

Every file is written atomically and the output folder is locked for the run;
``manifest.json`` is written last (:class:`c3bf._io.RunOutput`).
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable, Sequence

from tqdm import tqdm

from c3bf import _io
from c3bf._checks import boolean, integer_at_least
from c3bf.errors import C3BFInputError

__all__ = ["run_paper", "PAPER_BASELINES"]

#: barriers every scenario is also run with
PAPER_BASELINES = ("hocbf", "ho-sqrt", "ellipse", "none")


def _one_run(task: tuple[str, str, str, bool]) -> dict:
    """Simulate one (scenario, barrier), write metrics and pictures; runs in a worker process."""
    name, barrier, out_root, animate = task
    from c3bf.scenarios import load_scenario
    from c3bf.sim import simulate
    from c3bf.sim.metrics import compute_metrics

    scenario = load_scenario(name)
    out = _io.inside(_io.inside(out_root, name), barrier)
    out.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = simulate(scenario, barrier=barrier)
    metrics = compute_metrics(result)
    metrics["warnings"] = sorted({str(w.message) for w in caught})
    _io.write_json(out / "metrics.json", metrics)
    images: list[str] = []
    try:
        from c3bf.viz import plot_run

        images = [str(Path(p).relative_to(out_root)) for p in plot_run(result, out, animate=animate)]
    except ImportError:
        pass
    return {
        "scenario": name,
        "description": scenario.description,
        "barrier": barrier,
        "metrics": metrics,
        "images": images,
        "expect": getattr(scenario, "expect", None),
    }


def _tasks(out_root: Path, animate: bool, names: Sequence[str] | None) -> list[tuple[str, str, str, bool]]:
    from c3bf.scenarios import load_scenario
    from c3bf.scenarios.loader import scenario_names

    known = scenario_names()
    if names is not None:
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise C3BFInputError(f"paper: unknown scenario(s) {unknown}; expected some of {known}")
        known = [n for n in known if n in set(names)]
    tasks = []
    for name in known:
        own = load_scenario(name).barrier
        for barrier in (own, *[b for b in PAPER_BASELINES if b != own]):
            tasks.append((name, barrier, str(out_root), animate and barrier == own))
    return tasks


def run_paper(
    out_dir: Path | str = "out/paper",
    jobs: int | None = None,
    animate: bool = True,
    quick: bool = False,
    progress: bool | None = None,
    scenarios: Sequence[str] | None = None,
    command: Sequence[str] | None = None,
) -> Path:
    """Run the whole reproduction; return the path of ``report.md`` (``report.html`` is beside it).

    Parameters
    ----------
    out_dir : path
        Output directory (created).
    jobs : int, optional
        Worker processes (default: number of cores).
    animate : bool
        Write an animation for each scenario's own-barrier run.
    quick : bool
        Smaller validity and comparison samples.
    progress : bool, optional
        Show a progress bar (tqdm, on stderr); ``None``: only when stderr is a terminal.
    scenarios : sequence of str, optional
        Only these built-in scenarios (default: all; an empty list is an error).
    command : sequence of str, optional
        The command line recorded in ``manifest.json`` (default ``sys.argv``).

    Raises
    ------
    C3BFInputError
        Bad arguments, unknown scenario names, or an unusable output folder
        (an existing file, not writable, or in use by another run), all before
        any simulation.
    """
    jobs = (os.cpu_count() or 1) if jobs is None else integer_at_least(jobs, 1, "run_paper jobs")
    animate = boolean(animate, "run_paper animate")
    quick = boolean(quick, "run_paper quick")
    progress = None if progress is None else boolean(progress, "run_paper progress")
    if scenarios is not None and (isinstance(scenarios, str) or not all(isinstance(n, str) for n in scenarios)):
        raise C3BFInputError(f"run_paper scenarios: expected a list of scenario names, got {scenarios!r}")
    if scenarios is not None and not scenarios:
        raise C3BFInputError("run_paper scenarios: expected at least one scenario name, got none")
    out = Path(out_dir)
    tasks = _tasks(out, animate, scenarios)  # unknown names are refused before the folder is touched
    _physics_render_env()
    with _io.RunOutput(out, command, ("report.md", "report.html", "runs.json"), scan=True):
        return _run(out, tasks, jobs, quick, progress)


def _run(out: Path, tasks: list[tuple[str, str, str, bool]], jobs: int, quick: bool, progress: bool | None) -> Path:
    """The body of :func:`run_paper` (its folder checked and locked)."""
    t0 = time.perf_counter()
    entries: list[dict] = []
    bar = _progress(len(tasks), "scenarios", progress)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for entry in pool.map(_one_run, tasks):
                entries.append(entry)
                bar(entry["scenario"] + "/" + entry["barrier"])
    else:
        for task in tasks:
            entries.append(_one_run(task))
            bar(task[0] + "/" + task[1])
    intro = [("Summary", _summary(entries))]
    sections: list[tuple[str, str]] = []
    sections.append(("Validity (paper Table I, checked numerically)", _validity_section(quick)))
    compare_md = _compare_section(out, quick, jobs, progress)
    if compare_md:
        sections.append(("Monte-Carlo comparison (quick)", compare_md))
    physics_md = _physics_section(out, quick, [t[0] for t in tasks])
    if physics_md:
        sections.append(("Physics plant (MuJoCo)", physics_md))
    sections.append(("Run time", f"Whole run: {time.perf_counter() - t0:.1f} s on {jobs} worker(s)."))
    _io.write_json(out / "runs.json", entries)
    from c3bf.viz.report import write_report

    return write_report(
        entries,
        out,
        title="C3BF: reproduction of the paper's experiments",
        extra_sections=sections,
        intro_sections=intro,
    )


def _progress(total: int, what: str, enabled: bool | None) -> Callable[[str], None]:
    """A tqdm bar on stderr; ``enabled=None``: only when stderr is a terminal."""
    bar = tqdm(total=total, desc=what, unit="run", file=sys.stderr, disable=None if enabled is None else not enabled)

    def step(label: str = "") -> None:
        bar.set_postfix_str(label[-40:], refresh=False)
        bar.update(1)
        if bar.n >= total:
            bar.close()

    return step


def _summary(entries: list[dict]) -> str:
    """One line per barrier: scenarios run, collisions, infeasible steps."""
    by: dict[str, list[dict]] = {}
    for e in entries:
        by.setdefault(e["barrier"], []).append(e["metrics"])
    lines = ["| barrier | runs | collisions | runs with infeasible steps |", "|---|---|---|---|"]
    for b, ms in by.items():
        coll = sum(bool(m.get("collided")) for m in ms)
        inf = sum(int(m.get("infeasible_steps", 0)) > 0 for m in ms)
        lines.append(f"| {b} | {len(ms)} | {coll} | {inf} |")
    return "\n".join(lines)


def _validity_section(quick: bool) -> str:
    try:
        from c3bf.study.validity import format_validity, validity_table
    except ImportError as exc:  # pragma: no cover - study is part of the package
        return f"(validity check unavailable: {exc})"
    rows = validity_table(samples=300 if quick else 1000, seed=0)
    return "```\n" + format_validity(rows) + "\n```"


def _compare_section(out: Path, quick: bool, jobs: int, progress: bool | None) -> str | None:
    try:
        from c3bf.study.compare import run_compare
    except ImportError:
        return None
    summary = run_compare(
        model="unicycle",
        barriers=("c3bf", "hocbf", "ho-sqrt", "ellipse"),
        samples=40 if quick else 150,
        seed=0,
        jobs=jobs,
        executor="local",
        address=None,
        out_dir=out / "compare",
        progress=sys.stderr.isatty() if progress is None else progress,
    )
    md = out / "compare" / "summary.md"
    return md.read_text() if md.exists() else str(summary)


#: scenarios of the physics section (those among the selected ones), one per MuJoCo robot
PHYSICS_SCENARIOS = ("unicycle_crossing", "bicycle_crossing", "quadrotor_pole")
#: simulated time of a physics run with --quick, s
PHYSICS_QUICK_DURATION = 10.0


def _physics_render_env() -> None:
    """Pick the offscreen OpenGL backend before anything imports mujoco (``MUJOCO_GL=egl`` unless set)."""
    os.environ.setdefault("MUJOCO_GL", "egl")


def _physics_section(out: Path, quick: bool, names: Sequence[str]) -> str | None:
    """The scenario's own barrier on the MuJoCo plant: metrics, trajectory plot and (with offscreen GL) an MP4.

    ``None`` when none of :data:`PHYSICS_SCENARIOS` is selected; a one-line
    note when MuJoCo is not installed.
    """
    chosen = [n for n in PHYSICS_SCENARIOS if n in set(names)]
    if not chosen:
        return None
    import importlib.util

    if importlib.util.find_spec("mujoco") is None:
        return "(skipped: MuJoCo is not installed; pip install 'c3bf[physics]')"
    from c3bf.scenarios import load_scenario
    from c3bf.sim import simulate
    from c3bf.sim.metrics import compute_metrics

    try:
        from c3bf.viz.physics_video import record_mp4
        from c3bf.viz.plots import plot_trajectory
    except ImportError:  # no matplotlib / imageio: metrics only
        record_mp4 = plot_trajectory = None  # type: ignore[assignment]
    rows = ["| scenario | barrier | collided | min clearance m | reached goal | engine contacts | contacts agree "
            "with clearance |", "|---|---|---|---|---|---|---|"]
    media: list[str] = []
    notes: set[str] = set()
    for name in chosen:
        sc = load_scenario(name)
        T = min(sc.duration, PHYSICS_QUICK_DURATION) if quick else sc.duration
        folder = _io.inside(out / "physics", name)
        folder.mkdir(parents=True, exist_ok=True)
        video = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if record_mp4 is not None:
                res, video, msg = record_mp4(sc, folder / "mujoco.mp4", duration=T, max_frames=120 if quick else 300)
                if video is None:
                    notes.add(msg)
            else:
                res = simulate(sc, duration=T, plant="mujoco")
        m = compute_metrics(res)
        _io.write_json(folder / "physics_metrics.json", m)
        c = (m.get("contacts") or {}).get(res.agents[0].name, {})
        goal = m.get("reached_goal")
        rows.append(f"| {name} | {m['barrier']} | {'yes' if m['collided'] else 'no'} | {m['min_clearance_m']:.4f} | "
                    f"{'-' if goal is None else ('yes' if goal else 'no')} | {c.get('count', 0)} | "
                    f"{'yes' if c.get('agree', True) else 'no'} |")
        if plot_trajectory is not None:
            plot_trajectory(res, folder / "trajectory.png")
            media.append(f"![{name} on MuJoCo](physics/{name}/trajectory.png)")
        if video is not None:
            media.append(f"![{name} on MuJoCo, video](physics/{name}/mujoco.mp4)")
    text = ("Each scenario's own barrier with the robot simulated in MuJoCo (`simulate(name, plant=\"mujoco\")`, "
            "docs/physics.md)" + (f", first {PHYSICS_QUICK_DURATION:g} s (--quick)" if quick else "") + ".\n\n")
    text += "\n".join(rows) + "\n\n" + "\n\n".join(media)
    if notes:
        text += "\n\nNo video: " + "; ".join(sorted(notes)) + " (the trajectory plots above instead)."
    return text
