"""Benchmarks of the safety filter: single call, peers (cvxpy, OSQP), batched, closed loop, growth.

Run ``python -m c3bf.bench [--quick] [--json] [--plot growth.png]``.  Each
record is a dict with at least ``case``, ``impl``, ``median_us``, ``p95_us``,
``per_second`` (and ``note``, ``ratio`` where they apply):

* ``impl = "c3bf"``: one :class:`c3bf.SafetyFilter` call (barrier + QP +
  diagnostics) per problem, timed call by call with ``perf_counter_ns`` over
  a fixed set of seeded problems (obstacles 0.8-4 m around the robot, some
  approaching; input bounds on);
* ``"cvxpy"``: the same QP as a cvxpy problem with Parameters, compiled once
  (the common peer formulation), timed for the parameter update + solve only
  (the barrier rows come from c3bf and are not timed); ``ratio`` = its median
  over c3bf's median in the same run;
* ``"osqp"``: the same QP through ``qpsolvers.solve_qp(..., solver="osqp")``;
* ``"c3bf-batched"``: :class:`c3bf.batch.BatchSafetyFilter` on B states at
  once (``median_us`` per state), on states taken from a closed-loop run
  ("closed-loop states") and on random states ("random states", many active
  and infeasible rows), once per backend (field ``backend`` and ``[numpy]`` /
  ``[numba]`` in the case: the NumPy backend is the baseline of the compiled
  one, both timed in the same run; ``[numba, parallel]`` is the compiled
  kernel with ``parallel=True``, rows spread over all cores); the ``first
  call`` rows give the one-off JIT cost (compilation, or loading numba's cache);
* closed loop: ``c3bf`` (Python loop, one scenario, SafetyFilter + RK4),
  ``c3bf-batched`` (:class:`c3bf.sim.batch.BatchSimulator`, per backend) and
  ``c3bf compare`` (:func:`c3bf.study.compare.run_rows` on that simulator, in
  the same run, ``ratio`` = simulator over compare), ``per_second`` in
  scenario-steps per second;
* growth with the number of obstacles (single) and of agents (batched).

cvxpy/qpsolvers are optional (extra ``baselines``): without them those rows
are skipped and a record with ``impl = "skipped"`` says why.  Timings depend
on the machine and its load; tests never assert them.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any, Callable

import numpy as np

from c3bf.filter import SafetyFilter
from c3bf.geometry import Obstacle
from c3bf.models import make_model

__all__ = ["run_benchmarks", "format_table", "plot_growth", "main"]

MODELS = ("unicycle", "bicycle", "point2d", "point3d", "quadrotor")
#: closed-loop workload: 10 obstacles in an 8 m x 6 m field (the 4 m x 2 m default corridor with 10
#: obstacles blocks the C3BF robot at the start, every cone covering the way ahead)
SPARSE = {"length": 8.0, "half_width": 3.0}


def _problems(model_name: str, n_obs: int, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, list[Obstacle]]]:
    """Seeded filter problems: state near rest, reference toward +x, obstacles 0.8-4 m around, some approaching."""
    model = make_model(model_name)
    rng = np.random.default_rng(seed)
    d = model.dim
    out = []
    for _ in range(count):
        x = np.zeros(model.n)
        if model_name in ("unicycle", "bicycle"):
            x[2] = rng.uniform(-0.3, 0.3)
            x[3] = rng.uniform(0.05, 0.2)
        elif model_name.startswith("point"):
            x[d] = rng.uniform(0.05, 0.3)
        else:  # quadrotor: hovering, moving forward
            x[3] = rng.uniform(0.05, 0.3)
        pos = model.position(x)
        obs = []
        for _j in range(n_obs):
            direction = rng.normal(size=d)
            direction /= np.linalg.norm(direction)
            c = pos + direction * rng.uniform(0.8, 4.0)
            v = -direction * rng.uniform(0.0, 0.2) if rng.random() < 0.5 else rng.normal(size=d) * 0.05
            obs.append(Obstacle(c, velocity=v, radius=float(rng.uniform(0.1, 0.3))))
        if model_name == "quadrotor":
            u_ref = np.full(4, model.hover_thrust) * rng.uniform(0.9, 1.1, 4)
        else:
            u_ref = rng.uniform(model.u_min, model.u_max) * 0.5
        out.append((x, u_ref, obs))
    return out


def _time_calls(fn: Callable[[Any], Any], problems: list, reps: int) -> np.ndarray:
    """Per-call wall times in microseconds, cycling through ``problems``."""
    for p in problems[: min(len(problems), 8)]:  # warm-up
        fn(p)
    pc = time.perf_counter_ns
    out = np.empty(reps)
    n = len(problems)
    for i in range(reps):
        p = problems[i % n]
        t0 = pc()
        fn(p)
        out[i] = (pc() - t0) * 1e-3
    return out


def _record(case: str, impl: str, times_us: np.ndarray, **extra: Any) -> dict[str, Any]:
    med = float(np.median(times_us))
    rec = {
        "case": case,
        "impl": impl,
        "median_us": med,
        "p95_us": float(np.percentile(times_us, 95)),
        "per_second": 1e6 / med if med > 0 else math.inf,
    }
    rec.update(extra)
    return rec


def _cvxpy_solver(model, filt: SafetyFilter, n_obs: int):
    import cvxpy as cp

    m = model.m
    u = cp.Variable(m)
    A = cp.Parameter((n_obs, m))
    b = cp.Parameter(n_obs)
    ur = cp.Parameter(m)
    sw = np.sqrt(np.diag(filt.W))
    cons = [A @ u >= b, u >= filt.u_min, u <= filt.u_max]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(sw, u - ur))), cons)

    def solve(Ab_ur):
        A.value, b.value, ur.value = Ab_ur
        prob.solve()
        return u.value

    return solve, prob


def _single_rows(quick: bool, records: list, peers: dict) -> None:
    reps = 400 if quick else 4000
    counts = (1, 10) if quick else (1, 10, 50)
    for model_name in MODELS:
        model = make_model(model_name)
        filt = SafetyFilter(model, "c3bf")
        for n_obs in counts:
            probs = _problems(model_name, n_obs, 64, seed=n_obs)
            times = _time_calls(lambda p: filt(*p), probs, reps)
            statuses = {filt(*p)[1].status for p in probs}
            rec = _record(f"{model_name}/{n_obs}obs", "c3bf", times, model=model_name, n_obstacles=n_obs,
                          note="statuses: " + ",".join(sorted(statuses)))
            records.append(rec)
            if model_name not in ("unicycle", "quadrotor") or (quick and n_obs > 1 and model_name == "quadrotor"):
                continue
            rows = []
            for x, u_ref, obs in probs:
                A, bb, _ = filt.constraints(x, obs)
                rows.append((A, bb, u_ref))
            if peers.get("cvxpy"):
                solve, prob = _cvxpy_solver(model, filt, n_obs)
                t = _time_calls(solve, rows, 60 if quick else 300)
                name = prob.solver_stats.solver_name if prob.solver_stats is not None else "default"
                records.append(_record(rec["case"], "cvxpy", t, model=model_name, n_obstacles=n_obs,
                                       ratio=float(np.median(t)) / rec["median_us"],
                                       note=f"Parameters, compiled once; solver {name}; update+solve only"))
            if peers.get("qpsolvers"):
                import qpsolvers

                W = filt.W

                def osqp_solve(Ab_ur, W=W, lo=filt.u_min, hi=filt.u_max):
                    A, bb, ur = Ab_ur
                    return qpsolvers.solve_qp(2 * W, -2 * W @ ur, -A, -bb, lb=lo, ub=hi, solver="osqp",
                                              eps_abs=1e-9, eps_rel=1e-9)

                t = _time_calls(osqp_solve, rows, 100 if quick else 1000)
                records.append(_record(rec["case"], "osqp", t, model=model_name, n_obstacles=n_obs,
                                       ratio=float(np.median(t)) / rec["median_us"],
                                       note="qpsolvers.solve_qp(solver='osqp'), eps 1e-9, no warm start"))


def _closed_loop_states(B: int, n_obs: int, seconds: float, seed: int):
    """States, references and obstacles after ``seconds`` of a filtered closed loop (realistic workload)."""
    from c3bf.batch import BatchSafetyFilter
    from c3bf.sim.batch import BatchSimulator, goal_reference, random_scenarios

    model = make_model("unicycle")
    bf = BatchSafetyFilter(model, "c3bf")
    sc = random_scenarios(model, B, n_obs, seed=seed, **SPARSE)
    res = BatchSimulator(model, "c3bf", duration=seconds, substeps=5).run(**sc)
    X = res.final_state
    t = res.steps * 0.05  # rows that reached their goal stopped earlier
    U = goal_reference(model, sc["x0"], sc["goals"])(seconds, X)  # the goal laws do not depend on t
    C = sc["centers"] + sc["velocities"] * t[:, None, None]
    return bf, X, U, C, sc["velocities"], sc["radii"]


def _time_batch(bf, args, reps: int) -> np.ndarray:
    bf(*args)
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        bf(*args)
        out[i] = time.perf_counter() - t0
    return out


def _backends() -> tuple[tuple[str, dict], ...]:
    """Batched-filter configurations to time: (label, keyword arguments); numba ones when importable."""
    from c3bf.batch.filter import numba_available

    out: tuple[tuple[str, dict], ...] = (("numpy", {"backend": "numpy"}),)
    if numba_available():
        out += (("numba", {"backend": "numba"}), ("numba, parallel", {"backend": "numba", "parallel": True}))
    return out


def _jit_rows(records: list) -> None:
    """Time of the first numba call in this process (compilation, or loading the on-disk cache)."""
    from c3bf.batch import BatchSafetyFilter
    from c3bf.sim.batch import BatchSimulator, random_scenarios

    if len(_backends()) == 1:
        records.append({"case": "batched", "impl": "skipped", "median_us": math.nan, "p95_us": math.nan,
                        "per_second": math.nan, "note": "numba not installed (pip install 'c3bf[fast]'): numba rows skipped"})
        return
    model = make_model("unicycle")
    sc = random_scenarios(model, 4, 10, seed=0)
    t0 = time.perf_counter()
    BatchSafetyFilter(model, "c3bf", backend="numba")(sc["x0"], np.zeros((4, 2)), sc["centers"], sc["velocities"],
                                                      sc["radii"])
    t_filter = time.perf_counter() - t0
    t0 = time.perf_counter()
    BatchSimulator(model, "c3bf", duration=0.1, backend="numba").run(**sc)
    t_sim = time.perf_counter() - t0
    for case, t in (("first call: BatchSafetyFilter", t_filter), ("first call: BatchSimulator", t_sim)):
        records.append({"case": case, "impl": "c3bf-batched", "backend": "numba", "median_us": t * 1e6,
                        "p95_us": t * 1e6, "per_second": math.nan,
                        "note": "one-off JIT cost in a new process: compilation, or loading numba's on-disk cache"})


def _batched_rows(quick: bool, records: list) -> None:
    from c3bf.batch import BatchSafetyFilter

    B = 2000 if quick else 10000
    reps = 3 if quick else 7
    _jit_rows(records)
    _, X, U, C, V, R = _closed_loop_states(B, 10, 2.0, seed=1)
    rng = np.random.default_rng(0)
    model = make_model("unicycle")
    Xr = np.zeros((B, 5))
    Xr[:, :2] = rng.uniform(-1, 1, (B, 2))
    Xr[:, 2] = rng.uniform(-np.pi, np.pi, B)
    Xr[:, 3] = rng.uniform(0, 0.22, B)
    Ur = np.stack([rng.uniform(-0.5, 0.5, B), rng.uniform(-2, 2, B)], 1)
    ang = rng.uniform(0, 2 * np.pi, (B, 10))
    dist = rng.uniform(0.6, 3, (B, 10))
    Cr = Xr[:, None, :2] + np.stack([np.cos(ang), np.sin(ang)], -1) * dist[..., None]
    Vr = rng.normal(size=(B, 10, 2)) * 0.05
    Rr = np.full((B, 10), 0.2)
    workloads = (
        ("closed-loop states", (X, U, C, V, R), "states after 2 s of the filtered loop (8 x 6 m field)"),
        ("random states", (Xr, Ur, Cr, Vr, Rr), "random states/inputs"),
    )
    for workload, args, what in workloads:
        for backend, kw in _backends():
            bf = BatchSafetyFilter(model, "c3bf", **kw)
            t = _time_batch(bf, args, reps)
            _, info = bf(*args)
            records.append(_record(f"unicycle/10obs [{backend}]", "c3bf-batched", t / B * 1e6, batch=B, backend=backend,
                                   per_second=B / float(np.median(t)), workload=workload,
                                   note=f"B={B}, {what}; modified {info.modified.mean():.0%}, "
                                        f"infeasible {np.mean(info.status != 'optimal'):.1%}"))


def _closed_loop_rows(quick: bool, records: list) -> None:
    from c3bf.sim.batch import BatchSimulator, goal_reference, random_scenarios
    from c3bf.sim.integrate import hold
    from c3bf.study.compare import run_rows

    model = make_model("unicycle")
    plant = model.plant()
    filt = SafetyFilter(model, "c3bf")
    sc = random_scenarios(model, 4, 10, seed=2, **SPARSE)
    refs = [goal_reference(model, x, g) for x, g in zip(sc["x0"], sc["goals"])]
    steps_done = 0
    t0 = time.perf_counter()
    per_step = []
    for b in range(sc["x0"].shape[0] if not quick else 2):
        x = sc["x0"][b].copy()
        for k in range(100 if quick else 400):
            ts = time.perf_counter_ns()
            t = k * 0.05
            C = sc["centers"][b] + sc["velocities"][b] * t
            obs = [Obstacle(C[j], velocity=sc["velocities"][b][j], radius=sc["radii"][b][j]) for j in range(10)]
            u, _ = filt(x, refs[b](t, x), obs)
            x = hold(plant.dynamics, x, u, 0.05, 5)
            per_step.append((time.perf_counter_ns() - ts) * 1e-3)
            steps_done += 1
    wall = time.perf_counter() - t0
    records.append(_record("closed-loop unicycle/10obs", "c3bf", np.array(per_step), per_second=steps_done / wall,
                           note="one scenario at a time: SafetyFilter + c3bf.control PD + 5 RK4 substeps per control step"))
    B = 1000 if quick else 5000
    duration = 2.0 if quick else 5.0
    sc = random_scenarios("unicycle", B, 10, seed=3, **SPARSE)
    sim_rate = {}
    for backend, kw in _backends():
        sim = BatchSimulator("unicycle", "c3bf", duration=duration, substeps=5, **kw)
        res = sim.run(**sc)
        steps = int(res.steps.sum())
        per = res.wall_time_s / steps * 1e6
        sim_rate[backend] = res.scenario_steps_per_second
        records.append({"case": f"closed-loop unicycle/10obs [{backend}]", "impl": "c3bf-batched", "backend": backend,
                        "median_us": per, "p95_us": per, "per_second": res.scenario_steps_per_second, "batch": B,
                        "note": f"BatchSimulator, B={B}, {steps} scenario-steps (<= {int(res.steps.max())} control "
                                f"steps x 5 RK4 substeps each); collided {res.collided.mean():.1%}, infeasible steps "
                                f"{res.infeasible_steps.sum()}, 8 x 6 m field"})
    # c3bf compare (one process, one barrier) on the same simulator, measured in this run
    samples = 50 if quick else 200
    t0 = time.perf_counter()
    rows = run_rows("unicycle", ("c3bf",), samples=samples, seed=0, jobs=1)
    wall = time.perf_counter() - t0
    steps = sum(int(r["steps"]) for r in rows)
    rate = steps / wall
    best = max(sim_rate.values())
    records.append({"case": "closed-loop compare unicycle/c3bf", "impl": "c3bf compare", "median_us": wall / steps * 1e6,
                    "p95_us": wall / steps * 1e6, "per_second": rate, "ratio": best / rate,
                    "note": f"run_rows, {samples} samples, jobs=1, chunks of 50: scenario-steps of the c3bf runs "
                            f"({steps}) over the whole wall time (sample generation and the obstacle-free reference "
                            f"runs included); ratio = fastest BatchSimulator row above / this (target <= 2)"})


def _growth_rows(quick: bool, records: list) -> None:
    from c3bf.batch import BatchSafetyFilter

    model = make_model("unicycle")
    filt = SafetyFilter(model, "c3bf")
    for n_obs in (1, 2, 5, 10, 20, 50):
        probs = _problems("unicycle", n_obs, 32, seed=100 + n_obs)
        t = _time_calls(lambda p: filt(*p), probs, 300 if quick else 2000)
        records.append(_record(f"growth/obstacles={n_obs}", "c3bf", t, n_obstacles=n_obs, group="growth-obstacles"))
    sizes = (1, 10, 100, 1000) if quick else (1, 10, 100, 1000, 10000)
    _, X, U, C, V, R = _closed_loop_states(max(sizes), 10, 2.0, seed=4)
    for backend, kw in _backends():
        bf = BatchSafetyFilter(model, "c3bf", **kw)
        for B in sizes:
            t = _time_batch(bf, (X[:B], U[:B], C[:B], V[:B], R[:B]), 3 if quick else 7)
            records.append(_record(f"growth/agents={B} [{backend}]", "c3bf-batched", t / B * 1e6, batch=B,
                                   backend=backend, per_second=B / float(np.median(t)), group="growth-agents"))


def _peers() -> tuple[dict[str, bool], list[dict[str, Any]]]:
    found, notes = {}, []
    for name in ("cvxpy", "qpsolvers"):
        try:
            __import__(name)
            found[name] = True
        except ImportError:
            found[name] = False
            notes.append({"case": "peers", "impl": "skipped", "median_us": math.nan, "p95_us": math.nan,
                          "per_second": math.nan,
                          "note": f"{name} not installed (pip install 'c3bf[baselines]'): its rows are skipped"})
    return found, notes


def run_benchmarks(quick: bool = False) -> list[dict[str, Any]]:
    """Run every benchmark and return the records (see module docstring).

    Parameters
    ----------
    quick : bool
        Fewer repetitions and cases (about a minute instead of several).
    """
    peers, records = _peers()
    _single_rows(quick, records, peers)
    _batched_rows(quick, records)
    _closed_loop_rows(quick, records)
    _growth_rows(quick, records)
    return records


def format_table(records: list[dict[str, Any]]) -> str:
    """A plain-text table of the records (Markdown-compatible)."""
    head = ["case", "impl", "median_us", "p95_us", "per_second", "ratio", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            if math.isnan(v):
                return "-"
            if abs(v) >= 1e5:
                return f"{v:,.0f}"
            return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
        return "" if v is None else str(v)

    for r in records:
        note = r.get("note", "")
        if r.get("workload"):
            note = f"{r['workload']}; {note}"
        row = [r.get("case"), r.get("impl"), r.get("median_us"), r.get("p95_us"), r.get("per_second"),
               r.get("ratio"), note]
        lines.append("| " + " | ".join(fmt(v) for v in row) + " |")
    return "\n".join(lines)


def plot_growth(records: list[dict[str, Any]], path: str) -> str:
    """Plot median time against obstacles (single call) and per-state time against agents (batched); write a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    obs = [r for r in records if r.get("group") == "growth-obstacles"]
    ag = [r for r in records if r.get("group") == "growth-agents"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
    if obs:
        a1.plot([r["n_obstacles"] for r in obs], [r["median_us"] for r in obs], "o-", label="c3bf single call")
        a1.fill_between([r["n_obstacles"] for r in obs], [r["median_us"] for r in obs], [r["p95_us"] for r in obs],
                        alpha=0.2, label="median-p95")
    a1.set_xlabel("obstacles")
    a1.set_ylabel("time per call (us)")
    a1.set_title("unicycle, input bounds")
    a1.legend()
    for backend in sorted({r.get("backend", "numpy") for r in ag}):
        rows = [r for r in ag if r.get("backend", "numpy") == backend]
        a2.loglog([r["batch"] for r in rows], [r["median_us"] for r in rows], "s-", label=f"batched ({backend}), per state")
    a2.set_xlabel("agents filtered per call (B)")
    a2.set_ylabel("time per state (us)")
    a2.set_title("unicycle, 10 obstacles")
    a2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line: print the table (or JSON); optionally write the growth plot."""
    ap = argparse.ArgumentParser(prog="python -m c3bf.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions and cases")
    ap.add_argument("--json", action="store_true", help="print the records as JSON")
    ap.add_argument("--plot", metavar="PNG", help="write the growth plot here")
    args = ap.parse_args(argv)
    records = run_benchmarks(quick=args.quick)
    if args.json:  # strict JSON: NaN/inf (skipped rows) as null
        clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in records]
        print(json.dumps(clean, indent=1))
    else:
        print(format_table(records))
    if args.plot:
        plot_growth(records, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
