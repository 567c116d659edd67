"""Benchmarks of the safety filter: single call, peers (cvxpy, OSQP), batched, closed loop, growth, targets.

Run ``python -m c3bf.bench [--quick] [--json] [--plot growth.png]`` (or ``c3bf bench``).  Each
record is a dict with at least ``case``, ``impl``, ``median_us``, ``p95_us``, ``per_second`` (and
``p95_over_median``, ``infeasible_share``, ``speed_up_vs_cvxpy``, ``note`` where they apply):

* ``impl = "c3bf"``: one :class:`c3bf.SafetyFilter` call (barrier + QP +
  diagnostics) per problem, timed call by call with ``perf_counter_ns`` over
  a fixed set of 64 seeded problems (obstacles 0.8-4 m around the robot, some
  approaching; input bounds on), each timed equally often, infeasible ones
  included (``infeasible_share`` = share of calls with status ``"infeasible"``);
  case ``quadrotor/10cyl [c3bf-projection]``: the quadrotor with the projection
  barrier among 10 long cylinders;
* ``"cvxpy"``: the same QP as a cvxpy problem with Parameters, compiled once
  (the common peer formulation), timed for ``prob.solve()`` alone: the parameter
  values, and the constraint rows computed by c3bf, are set before the timer;
  ``speed_up_vs_cvxpy`` on each record of a case = cvxpy's median over its median;
* ``"osqp"``: the same QP through ``qpsolvers.solve_problem(..., solver="osqp")``,
  the problem matrices built before the timer (qpsolvers sets OSQP up inside
  each solve: that setup is timed);
* ``"c3bf-batched"``: :class:`c3bf.batch.BatchSafetyFilter` on B states at
  once (``median_us`` per state), on states taken from a closed-loop run
  ("closed-loop states") and on random states ("random states", many active
  and infeasible rows), once per backend (field ``backend`` and ``[numpy]`` /
  ``[numba]`` in the case: the NumPy backend is the baseline of the compiled
  one, both timed in the same run; ``[numba, parallel]`` is the compiled
  kernel with ``parallel=True``, rows spread over all cores); the ``first
  call`` rows give the one-off JIT cost (compilation, or loading numba's cache);
* closed loop: ``c3bf`` (Python loop, one scenario, SafetyFilter + RK4),
  ``c3bf-batched`` (:class:`c3bf.sim.batch.BatchSimulator`, per backend, on
  random corridor scenes without limit rows: the filter's closed-loop
  workload), and the comparison's workload twice in the same run
  (:func:`_compare_rows`): the simulator on the compare samples in one batch
  (``workload = "compare samples"``) and ``c3bf compare``
  (:func:`c3bf.study.compare.run_rows`, everything timed), ``ratio`` =
  simulator over compare; ``per_second`` in scenario-steps per second;
* growth with the number of obstacles (single) and of agents (batched);
* ``group = "physics"``: physics steps per second per model and plant (ideal
  RK4, MuJoCo, PyBullet), ``realtime_factor`` = simulated over wall seconds.

Also ``group = "batched-per-model"``: the batched filter on every model's
single-call problems (10 obstacles), per backend; a model the batched filter
rejects at run time is a record with ``median_us`` None and the error as
``reason``.  Last, ``impl = "target"``: the issue's speed targets computed from
the records of the same run (:func:`targets`), each ``pass``, ``FAIL`` or ``-``
(not measured, with the reason).

cvxpy/qpsolvers are optional (extra ``baselines``): without them those rows
are skipped and a record with ``impl = "skipped"`` says why.  The records are
strict JSON values (no NaN: None, and the reason in ``null_reason``).  Timings
depend on the machine and its load; tests never assert them.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import time
import warnings
from typing import Any, Callable

import numpy as np

from c3bf._io import write_figure
from c3bf.errors import C3BFInputError
from c3bf.filter import SafetyFilter
from c3bf.batch.filter import obstacle_arrays
from c3bf.geometry import Obstacle
from c3bf.models import make_model

__all__ = ["run_benchmarks", "finish_records", "format_table", "plot_growth", "targets", "strict_records", "to_json",
           "main"]

MODELS = ("unicycle", "bicycle", "point2d", "point3d", "quadrotor")
#: the projection-barrier case: quadrotor, ``c3bf-projection``, 10 long cylinders
PROJECTION_CASE = "quadrotor/10cyl [c3bf-projection]"
#: closed-loop workload: 10 obstacles in an 8 m x 6 m field (the 4 m x 2 m default corridor with 10
#: obstacles blocks the C3BF robot at the start, every cone covering the way ahead)
SPARSE = {"length": 8.0, "half_width": 3.0}


def _unit(v: np.ndarray) -> np.ndarray:
    """``v / |v|``: the direction of a random draw (obstacle bearings, cylinder axes)."""
    return v / np.linalg.norm(v)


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
            direction = _unit(rng.normal(size=d))
            c = pos + direction * rng.uniform(0.8, 4.0)
            v = -direction * rng.uniform(0.0, 0.2) if rng.random() < 0.5 else rng.normal(size=d) * 0.05
            obs.append(Obstacle(c, velocity=v, radius=float(rng.uniform(0.1, 0.3))))
        if model_name == "quadrotor":
            u_ref = np.full(4, model.hover_thrust) * rng.uniform(0.9, 1.1, 4)
        else:
            u_ref = rng.uniform(model.u_min, model.u_max) * 0.5
        out.append((x, u_ref, obs))
    return out


def _cylinder_problems(n_obs: int, count: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, list[Obstacle]]]:
    """Seeded quadrotor problems among long cylinders (the projection-C3BF case, paper section IV-C).

    The quadrotor hovers with a forward speed of 0.05-0.3 m/s; each cylinder has a random axis direction
    ``n``, radius 0.05-0.2 m and height 3-10 m, and its axis passes 0.8-4 m from the robot (distance in the
    plane normal to ``n``); half of them move toward the robot at up to 0.2 m/s (in that plane).
    """
    model = make_model("quadrotor")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = np.zeros(model.n)
        x[2] = 1.0
        x[3] = rng.uniform(0.05, 0.3)
        pos = model.position(x)
        obs = []
        for _j in range(n_obs):
            axis = _unit(rng.normal(size=3))
            radial = rng.normal(size=3)
            radial -= (radial @ axis) * axis
            radial = _unit(radial)
            c = pos + radial * rng.uniform(0.8, 4.0) + axis * rng.uniform(-1.0, 1.0)
            v = -radial * rng.uniform(0.0, 0.2) if rng.random() < 0.5 else np.zeros(3)
            obs.append(Obstacle(c, velocity=v, radius=float(rng.uniform(0.05, 0.2)), axis=axis,
                                height=float(rng.uniform(3.0, 10.0))))
        u_ref = np.full(4, model.hover_thrust) * rng.uniform(0.9, 1.1, 4)
        out.append((x, u_ref, obs))
    return out


def _time_calls(
    fn: Callable[[Any], Any],
    problems: list,
    reps: int,
    prepare: Callable[[Any], Any] | None = None,
    observe: Callable[[Any], None] | None = None,
) -> np.ndarray:
    """Per-call wall times in microseconds, cycling through ``problems``.

    ``prepare(problem)`` runs before the timer starts (e.g. setting a peer's parameter values) and its
    result is what ``fn`` receives; ``observe(result)`` runs after the timer stops (e.g. reading the
    status).  ``reps`` is rounded up to a multiple of ``len(problems)`` so every problem is timed equally
    often (shares of infeasible calls are then shares of the problem set).
    """
    n = len(problems)
    reps = -(-reps // n) * n
    for p in problems[: min(n, 8)]:  # warm-up
        fn(prepare(p) if prepare is not None else p)
    gc.collect()
    pc = time.perf_counter_ns
    out = np.empty(reps)
    for i in range(reps):
        p = problems[i % n]
        arg = prepare(p) if prepare is not None else p
        t0 = pc()
        res = fn(arg)
        out[i] = (pc() - t0) * 1e-3
        if observe is not None:
            observe(res)
    return out


def _record(case: str, impl: str, times_us: np.ndarray, **extra: Any) -> dict[str, Any]:
    med = float(np.median(times_us))
    p95 = float(np.percentile(times_us, 95))
    rec = {
        "case": case,
        "impl": impl,
        "median_us": med,
        "p95_us": p95,
        "p95_over_median": p95 / med if med > 0 else math.nan,
        "per_second": 1e6 / med if med > 0 else math.nan,
    }
    rec.update(extra)
    return rec


def _finite_bounds(filt: SafetyFilter) -> tuple[np.ndarray, np.ndarray]:
    return np.where(np.isfinite(filt.u_min), filt.u_min, -1e30), np.where(np.isfinite(filt.u_max), filt.u_max, 1e30)


def _cvxpy_problem(filt: SafetyFilter, n_obs: int):
    """The filter's QP (eq. 10) as a cvxpy problem with Parameters ``A = L_g h``, ``b``, ``u_ref`` (DPP).

    Returns ``(prob, set_values, u)``: ``set_values((A, b, u_ref))`` assigns the parameters (not timed);
    ``prob.solve()`` reuses the compiled problem.  Cost ``(u - u_ref)^T W (u - u_ref)``; rows
    ``A u >= b``; the finite input bounds.
    """
    import cvxpy as cp

    m = filt.m
    u = cp.Variable(m)
    A = cp.Parameter((n_obs, m))
    b = cp.Parameter(n_obs)
    ur = cp.Parameter(m)
    if np.count_nonzero(filt.W - np.diag(np.diag(filt.W))) == 0:
        cost = cp.sum_squares(cp.multiply(np.sqrt(np.diag(filt.W)), u - ur))
    else:
        cost = cp.quad_form(u - ur, filt.W)
    cons = [A @ u >= b]
    lo, hi = filt.u_min, filt.u_max
    lower, upper = np.flatnonzero(np.isfinite(lo)), np.flatnonzero(np.isfinite(hi))  # inf entries: no bound
    if lower.size:
        cons.append(u[lower] >= lo[lower])
    if upper.size:
        cons.append(u[upper] <= hi[upper])
    prob = cp.Problem(cp.Minimize(cost), cons)

    def set_values(row: tuple) -> None:
        A.value, b.value, ur.value = row

    return prob, set_values, u


def _osqp_problems(filt: SafetyFilter, rows: list) -> list:
    """The same QPs as :class:`qpsolvers.Problem` objects, matrices already sparse (built before any timer)."""
    import qpsolvers
    import scipy.sparse as sp

    W = filt.W
    lo, hi = _finite_bounds(filt)
    P = sp.csc_matrix(2.0 * W)
    return [qpsolvers.Problem(P, -2.0 * W @ ur, sp.csc_matrix(-A), -bb, lb=lo, ub=hi) for A, bb, ur in rows]


def _peer_rows(records: list, rec: dict, filt: SafetyFilter, probs: list, n_obs: int, quick: bool,
               peers: dict) -> None:
    """cvxpy and OSQP (via qpsolvers) on the QPs of ``probs``, the constraint rows from c3bf (not timed)."""
    rows = []
    for x, u_ref, obs in probs:
        A, bb, _ = filt.constraints(x, obs)
        rows.append((A, bb, u_ref))
    base = {"model": rec["model"], "n_obstacles": n_obs, "barrier": rec["barrier"]}
    if peers.get("cvxpy"):
        prob, set_values, _u = _cvxpy_problem(filt, n_obs)
        statuses: list[str] = []

        def cvx_solve(_: Any) -> str:
            prob.solve()
            return prob.status

        t = _time_calls(cvx_solve, rows, 128 if quick else 640, prepare=set_values, observe=statuses.append)
        name = prob.solver_stats.solver_name if prob.solver_stats is not None else "default"
        records.append(_record(rec["case"], "cvxpy", t, **base,
                               infeasible_share=float(np.mean([s.startswith("infeasible") for s in statuses])),
                               note=f"Parameters, compiled once; solver {name}; prob.solve() only (parameter "
                                    "values and c3bf's constraint rows set before the timer)"))
    if peers.get("qpsolvers"):
        import qpsolvers

        found: list[bool] = []

        def osqp_solve(problem: Any) -> bool:
            return qpsolvers.solve_problem(problem, solver="osqp", eps_abs=1e-9, eps_rel=1e-9).found

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t = _time_calls(osqp_solve, _osqp_problems(filt, rows), 128 if quick else 1280, observe=found.append)
        records.append(_record(rec["case"], "osqp", t, **base,
                               infeasible_share=float(np.mean([not f for f in found])),
                               note="qpsolvers.solve_problem(solver='osqp'), eps 1e-9, no warm start; timed: "
                                    "qpsolvers' OSQP setup + solve (problem matrices built before the timer)"))


def _single_case(records: list, case: str, model_name: str, barrier: str, probs: list, quick: bool,
                 peers: dict | None) -> None:
    """Time one :class:`SafetyFilter` call per problem (and the peers on the same QPs when ``peers``)."""
    model = make_model(model_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # relative-degree warnings are not what is measured here
        filt = SafetyFilter(model, barrier, limits=False)  # the paper QP, as the peers solve it
    n_obs = len(probs[0][2])
    statuses: list[str] = []
    times = _time_calls(lambda p: filt(*p)[1].status, probs, 512 if quick else 4096, observe=statuses.append)
    counts = {s: statuses.count(s) for s in sorted(set(statuses))}
    rec = _record(case, "c3bf", times, model=model_name, n_obstacles=n_obs, barrier=barrier,
                  infeasible_share=statuses.count("infeasible") / len(statuses),
                  note="statuses: " + ", ".join(f"{s} {c / len(statuses):.0%}" for s, c in counts.items()))
    records.append(rec)
    # the array API (SafetyFilter.filter_arrays): the same problems, the obstacle arrays built before the timer
    arrays = [(x, u_ref, obstacle_arrays(obs, filt.barrier)) for x, u_ref, obs in probs]
    times = _time_calls(lambda p: filt.filter_arrays(p[0], p[1], **p[2])[1].status, arrays, 512 if quick else 4096)
    records.append(_record(case, "c3bf-arrays", times, model=model_name, n_obstacles=n_obs, barrier=barrier,
                           note="SafetyFilter.filter_arrays (obstacle arrays built before the timer)"))
    if peers:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            limited = SafetyFilter(model, barrier)  # the default: state limits on
        times = _time_calls(lambda p: limited(*p)[1].status, probs, 512 if quick else 4096)
        records.append(_record(case, "c3bf-limits", times, model=model_name, n_obstacles=n_obs, barrier=barrier,
                               note="SafetyFilter defaults (state limits on; the peers solve the QP without them)"))
        _peer_rows(records, rec, filt, probs, n_obs, quick, peers)


def _single_rows(quick: bool, records: list, peers: dict) -> None:
    """Single calls for every model (1, 10, 50 obstacles; 50 not in quick), peers for unicycle/quadrotor,
    and the projection case: quadrotor, ``c3bf-projection``, 10 long cylinders."""
    counts = (1, 10) if quick else (1, 10, 50)
    for model_name in MODELS:
        for n_obs in counts:
            with_peers = model_name == "unicycle" or (model_name == "quadrotor" and not (quick and n_obs > 1))
            probs = _problems(model_name, n_obs, 64, seed=n_obs)
            _single_case(records, f"{model_name}/{n_obs}obs", model_name, "c3bf", probs, quick,
                         peers if with_peers else None)
    _single_case(records, PROJECTION_CASE, "quadrotor", "c3bf-projection", _cylinder_problems(10, 64, seed=10), quick,
                 peers)


def _batch_arrays(probs: list) -> tuple[np.ndarray, ...]:
    """Stack problems into the batched filter's arrays ``(X, U, C, V, R)``."""
    X = np.stack([p[0] for p in probs])
    U = np.stack([p[1] for p in probs])
    C = np.array([[ob.center for ob in p[2]] for p in probs])
    V = np.array([[ob.velocity for ob in p[2]] for p in probs])
    R = np.array([[ob.radius for ob in p[2]] for p in probs])
    return X, U, C, V, R


def _batched_model_rows(
    quick: bool, records: list, models: tuple[str, ...] = MODELS, batch: int | None = None
) -> None:
    """The batched filter on every model, 10 obstacles, problems drawn as the single-call ones, per backend.

    A model (or backend) the batched filter rejects gets a record with ``median_us = None`` and the
    error message as ``reason``: what is supported is found at run time, not listed here.
    """
    from c3bf.batch import BatchSafetyFilter

    B = batch if batch is not None else (1024 if quick else 8192)
    reps = 3 if quick else 7
    labels = [label for label, _ in _backends()]
    configs = (("numpy", {"backend": "numpy"}), ("numba", {"backend": "numba"}),
               ("numba, parallel", {"backend": "numba", "parallel": True}))
    for model_name in models:
        probs = _problems(model_name, 10, B, seed=1000)
        args = _batch_arrays(probs)
        model = make_model(model_name)
        for backend, kw in configs:
            case = f"{model_name}/10obs [{backend}]"
            base = {"case": case, "impl": "c3bf-batched", "backend": backend, "model": model_name, "n_obstacles": 10,
                    "batch": B, "group": "batched-per-model", "workload": "single-call problems"}
            if backend not in labels:
                records.append({**base, "median_us": None, "p95_us": None, "per_second": None,
                                "reason": "numba not installed (pip install 'c3bf[fast]')"})
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    bf = BatchSafetyFilter(model, "c3bf", **kw)
                    bf(*(a[:4] for a in args))
            except (C3BFInputError, NotImplementedError) as exc:
                records.append({**base, "median_us": None, "p95_us": None, "per_second": None,
                                "reason": f"not supported: {exc}"})
                continue
            t = _time_batch(bf, args, reps)
            _, info = bf(*args)
            status = np.asarray(info.status)
            records.append(_record(case, "c3bf-batched", t / B * 1e6, **{k: v for k, v in base.items()
                                                                          if k not in ("case", "impl")},
                                   per_second=B / float(np.median(t)),
                                   infeasible_share=float(np.mean(status == "infeasible")),
                                   note=f"B={B}, per state; problems as {model_name}/10obs (seed differs)"))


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
    filt = SafetyFilter(model, "c3bf", limits=False)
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
    _compare_rows(quick, records)


def _compare_rows(quick: bool, records: list) -> None:
    """``c3bf compare`` and the batched simulator on the SAME workload, in this run (issue 8's target).

    The workload is the comparison's own: ``samples`` seeded encounters of :mod:`c3bf.study.generators`
    (unicycle, 1-20 obstacles, per-sample horizons, crash and goal stops), barrier ``c3bf``, the study's filter
    (limit rows and the sampled-data margin, :func:`c3bf.study.compare.filter_options`), control period 0.05 s
    with 2 RK4 substeps, one process.  The simulator row is :func:`~c3bf.study.compare.simulate_samples` on all
    samples at once (generated before the timer); the compare row is
    :func:`~c3bf.study.compare.run_rows` (``jobs=1``) with everything it does timed: sample generation, the
    obstacle-free reference runs, the chunking and the rows.  Both count the c3bf runs' control steps.
    """
    from c3bf.study.compare import effective_margin, run_rows, simulate_samples
    from c3bf.study.generators import generate_sample

    samples = 50 if quick else 200
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        S = [generate_sample("unicycle", 0, i, margin=effective_margin("unicycle")) for i in range(samples)]
        simulate_samples("unicycle", "c3bf", S[:2])  # compiled kernels loaded (or compiled) before the timer
        t0 = time.perf_counter()
        res = simulate_samples("unicycle", "c3bf", S)
        wall = time.perf_counter() - t0
        sim_steps = int(res.steps.sum())
        backend = res.meta["backend"]
        records.append({
            "case": f"closed-loop compare workload [{backend}]", "impl": "c3bf-batched", "backend": backend,
            "workload": COMPARE_WORKLOAD, "median_us": wall / sim_steps * 1e6, "p95_us": wall / sim_steps * 1e6,
            "per_second": sim_steps / wall, "batch": samples, "steps": sim_steps,
            "note": f"BatchSimulator via simulate_samples: the {samples} compare samples (seed 0) in one batch, one "
                    f"core, c3bf, limits + sampled-data margin, 2 RK4 substeps, {sim_steps} scenario-steps; "
                    f"collided {res.collided.mean():.1%}, infeasible steps {int(res.infeasible_steps.sum())}"})
        run_rows("unicycle", ("c3bf",), samples=2, seed=0, jobs=1)  # the same warm-up
        t0 = time.perf_counter()
        rows = run_rows("unicycle", ("c3bf",), samples=samples, seed=0, jobs=1)
        wall = time.perf_counter() - t0
    steps = sum(int(r["steps"]) for r in rows)
    sim = _find(records, impl="c3bf-batched", workload=COMPARE_WORKLOAD)
    rate = steps / wall
    records.append({"case": "closed-loop compare unicycle/c3bf", "impl": "c3bf compare", "median_us": wall / steps * 1e6,
                    "p95_us": wall / steps * 1e6, "per_second": rate, "steps": steps,
                    "ratio": sim["per_second"] / rate if sim else math.nan,
                    "note": f"run_rows, {samples} samples (seed 0), jobs=1: scenario-steps of the c3bf runs ({steps}"
                            f"{'' if steps == sim_steps else ' != the simulator row: different runs!'}) over the "
                            f"whole wall time (sample generation and the obstacle-free reference runs included); "
                            f"ratio = the one-core simulator row on the same samples / this (target <= 2)"})


def _growth_rows(quick: bool, records: list) -> None:
    from c3bf.batch import BatchSafetyFilter

    model = make_model("unicycle")
    filt = SafetyFilter(model, "c3bf", limits=False)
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
            notes.append({"case": "peers", "impl": "skipped", "median_us": None, "p95_us": None, "per_second": None,
                          "reason": f"{name} not installed (pip install 'c3bf[baselines]'): its rows are skipped"})
    return found, notes


# ----------------------------------------------------------------------------------------------- physics
#: (model, plants) of the physics rows: every plant that has a robot for the model
PHYSICS_ROWS = (("unicycle", ("ideal", "mujoco", "pybullet")), ("bicycle", ("ideal", "mujoco", "pybullet")),
                ("bicycle-steer", ("ideal", "mujoco", "pybullet")), ("quadrotor", ("ideal", "mujoco", "pybullet")),
                ("point2d", ("ideal", "mujoco")), ("point3d", ("ideal", "mujoco")))


def _physics_rows(quick: bool, records: list) -> None:
    """Physics steps per second per model and plant (:func:`c3bf.sim.plants.speed.physics_rate`).

    ``median_us`` is the wall time per physics step, ``per_second`` the physics
    steps per second, ``realtime_factor`` the simulated seconds per wall second
    (comparable across plants whose steps differ).  A plant whose engine is not
    installed is a ``skipped`` record with the reason.
    """
    from c3bf.sim.plants.speed import physics_rate

    periods = 20 if quick else 200
    for model_name, plants in PHYSICS_ROWS:
        for plant in plants:
            case = f"physics {model_name} [{plant}]"
            try:
                r = physics_rate(plant, model_name, periods)
            except ImportError as exc:
                records.append({"case": case, "impl": "skipped", "median_us": None, "p95_us": None,
                                "per_second": None, "reason": f"{plant} not installed ({exc})", "group": "physics"})
                continue
            us = 1e6 / r["steps_per_second"]
            records.append({"case": case, "impl": plant, "median_us": us, "p95_us": us,
                            "per_second": r["steps_per_second"], "realtime_factor": r["realtime_factor"],
                            "group": "physics",
                            "note": f"{int(r['steps'])} steps of {r['step_s'] * 1e3:.3g} ms ({periods} held periods "
                                    f"of {r['period_s'] * 1e3:.3g} ms, no obstacles, no filter); "
                                    f"{r['realtime_factor']:.0f}x real time"})


# ----------------------------------------------------------------------------------------------- targets
#: (case, minimum speed-up of the single call over cvxpy's solve) of the issue's speed targets
CVXPY_TARGETS = (("unicycle/1obs", 300.0), ("unicycle/10obs", 200.0), (PROJECTION_CASE, 200.0))
#: maximum p95 / median of the single call in those cases (infeasible calls included)
P95_TARGET = 3.0
#: minimum speed-up per state of the compiled batched filter over the single call (10 obstacles)
BATCH_TARGET = 20.0
#: maximum ratio of the batched simulator's throughput to ``c3bf compare``'s
COMPARE_TARGET = 2.0
#: ``workload`` field of the simulator record the compare target is measured against (:func:`_compare_rows`)
COMPARE_WORKLOAD = "compare samples"


def _find(records: list[dict[str, Any]], **match: Any) -> dict[str, Any] | None:
    """The first record whose fields equal ``match``."""
    for r in records:
        if all(r.get(k) == v for k, v in match.items()):
            return r
    return None


def _number(rec: dict[str, Any] | None, key: str) -> float | None:
    v = None if rec is None else rec.get(key)
    if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) and math.isfinite(float(v)):
        return float(v)
    return None


def _missing(rec: dict[str, Any] | None, what: str) -> str:
    if rec is None:
        return f"no {what} record in this run"
    return f"{what}: " + str(rec.get("reason") or rec.get("note") or "not measured")


def targets(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's speed targets evaluated on the records of ONE run.

    Each returned record has ``impl = "target"``, ``group = "targets"``, ``case`` (the target), ``target``
    (e.g. ``">= 300"``), ``measured`` (float, or None with a ``reason``) and ``result`` (``"pass"``,
    ``"FAIL"``, or ``"-"`` when it could not be measured).  Targets:

    * ``speed-up vs cvxpy`` = cvxpy's median solve time / c3bf's median call time, same case, for the
      cases of :data:`CVXPY_TARGETS`;
    * ``p95/median`` of c3bf's call time in those cases (its ``infeasible_share`` in the note);
    * ``batched vs single`` = single-call median (``MODEL/10obs``) / the compiled batched filter's median per
      state (group ``batched-per-model``, backend ``numba``), for every model of :data:`MODELS`;
    * ``simulator vs compare`` = the batched simulator's scenario-steps/s on the comparison's own workload
      (the record ``impl = "c3bf-batched"``, ``workload =`` :data:`COMPARE_WORKLOAD`: same samples, filter
      settings and core count) / ``c3bf compare``'s (``impl = "c3bf compare"``), both from this run
      (:func:`_compare_rows`).
    """
    out: list[dict[str, Any]] = []

    def add(name: str, op: str, threshold: float, value: float | None, reason: str | None, note: str = "") -> None:
        if value is None:
            result = "-"
        else:
            ok = value >= threshold if op == ">=" else value <= threshold
            result = "pass" if ok else "FAIL"
        rec: dict[str, Any] = {"case": name, "impl": "target", "group": "targets", "target": f"{op} {threshold:g}",
                               "threshold": threshold, "measured": value, "result": result, "note": note}
        if value is None:
            rec["reason"] = reason
        out.append(rec)

    for case, need in CVXPY_TARGETS:
        mine, peer = _find(records, case=case, impl="c3bf"), _find(records, case=case, impl="cvxpy")
        a, b = _number(mine, "median_us"), _number(peer, "median_us")
        value = b / a if a and b is not None else None
        reason = None if value is not None else (_missing(mine, "c3bf") if a is None else _missing(peer, "cvxpy"))
        add(f"{case}: speed-up vs cvxpy solve", ">=", need, value, reason)
        arr = _find(records, case=case, impl="c3bf-arrays")
        a2 = _number(arr, "median_us")
        value = b / a2 if a2 and b is not None else None
        reason = None if value is not None else (_missing(arr, "c3bf-arrays") if a2 is None else _missing(peer, "cvxpy"))
        add(f"{case}: speed-up vs cvxpy solve (array API)", ">=", need, value, reason)
    for case, _need in CVXPY_TARGETS:
        mine = _find(records, case=case, impl="c3bf")
        value = _number(mine, "p95_over_median")
        share = _number(mine, "infeasible_share")
        add(f"{case}: p95/median", "<=", P95_TARGET, value, _missing(mine, "c3bf"),
            "" if share is None else f"infeasible calls {share:.1%}")
    # the serial compiled batch (one core, as the single call) and the same with ``parallel=True`` (every core:
    # reported beside it, so that neither figure stands in for the other)
    for backend in ("numba", "numba, parallel"):
        for model_name in MODELS:
            single = _find(records, case=f"{model_name}/10obs", impl="c3bf")
            batch = _find(records, group="batched-per-model", model=model_name, backend=backend)
            a, b = _number(single, "median_us"), _number(batch, "median_us")
            value = a / b if a is not None and b else None
            reason = None if value is not None else (_missing(batch, f"batched {backend}") if b is None
                                                     else _missing(single, "single call"))
            add(f"{model_name}/10obs: batched ({backend}) vs single call, per state", ">=", BATCH_TARGET, value,
                reason, f"{os.cpu_count()} cores" if backend != "numba" else "")
    sim = _find(records, impl="c3bf-batched", workload=COMPARE_WORKLOAD)
    cmp_ = _find(records, impl="c3bf compare")
    a, b = _number(sim, "per_second"), _number(cmp_, "per_second")
    value = a / b if a is not None and b else None
    reason = None if value is not None else (_missing(sim, "simulator") if a is None else _missing(cmp_, "compare"))
    add("closed loop: batched simulator vs c3bf compare, steps/s", "<=", COMPARE_TARGET, value, reason,
        "" if sim is None else f"simulator: {sim['case']} (same samples, settings and core count)")
    add("no case slower than before the merge", "<=", 1.1, None,
        "measured by a separate run: python benchmarks/before_after.py --old REV")
    return out


def _add_derived(records: list[dict[str, Any]]) -> None:
    """``speed_up_vs_cvxpy`` = cvxpy's median / the record's median on every record of a case cvxpy ran."""
    for r in records:
        if r.get("impl") in ("c3bf", "c3bf-arrays", "c3bf-limits", "osqp", "cvxpy"):
            peer = _find(records, case=r["case"], impl="cvxpy")
            a, b = _number(r, "median_us"), _number(peer, "median_us")
            if peer is not None and a and b is not None:
                r["speed_up_vs_cvxpy"] = b / a


def _plain(v: Any) -> Any:
    """``v`` with numpy scalars/arrays as Python objects and non-finite floats as None."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def strict_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records as strict-JSON values: no NaN/inf (None instead), no numpy types.

    Every field that is None gets its reason in ``null_reason[field]`` (the record's ``reason``, else its
    ``note``, else ``"not measured"``).
    """
    out = []
    for r in records:
        clean = {str(k): _plain(v) for k, v in r.items()}
        nulls = {k: str(r.get("reason") or r.get("note") or "not measured")
                 for k, v in clean.items() if v is None and k not in ("reason", "null_reason")}
        if nulls:
            clean["null_reason"] = {**clean.get("null_reason", {}), **nulls}
        out.append(clean)
    return out


def to_json(records: list[dict[str, Any]]) -> str:
    """Strict JSON of the records (raises on NaN rather than writing it)."""
    return json.dumps(strict_records(records), indent=1, allow_nan=False)


def finish_records(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Derived columns, the targets table and strict values: what :func:`run_benchmarks` returns."""
    _add_derived(records)
    return strict_records(records + targets(records))


def run_benchmarks(quick: bool = False) -> list[dict[str, Any]]:
    """Run every benchmark and return the records (see module docstring), the targets last.

    Parameters
    ----------
    quick : bool
        Fewer repetitions and cases (about a minute instead of several).

    Returns
    -------
    list of dict
        Strict-JSON values (:func:`strict_records`): ``json.dumps`` of them never writes NaN.
    """
    peers, records = _peers()
    _single_rows(quick, records, peers)
    _batched_model_rows(quick, records)
    _batched_rows(quick, records)
    _closed_loop_rows(quick, records)
    _growth_rows(quick, records)
    _physics_rows(quick, records)
    return finish_records(records)


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return "-"
        if abs(v) >= 1e5:
            return f"{v:,.0f}"
        return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"
    return "-" if v is None else str(v)


def format_table(records: list[dict[str, Any]]) -> str:
    """Plain-text tables of the records (Markdown-compatible): the measurements, then the targets if any."""
    head = ["case", "impl", "median_us", "p95_us", "p95/median", "infeasible", "per_second", "x cvxpy", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    rows = [r for r in records if r.get("impl") != "target"]
    goals = [r for r in records if r.get("impl") == "target"]
    for r in rows:
        note = r.get("note") or r.get("reason") or ""
        if r.get("workload"):
            note = f"{r['workload']}; {note}"
        share = r.get("infeasible_share")
        row = [r.get("case"), r.get("impl"), _fmt(r.get("median_us")), _fmt(r.get("p95_us")),
               _fmt(r.get("p95_over_median")), "-" if share is None else f"{share:.1%}", _fmt(r.get("per_second")),
               _fmt(r.get("speed_up_vs_cvxpy")) if "speed_up_vs_cvxpy" in r else "", note]
        lines.append("| " + " | ".join(row) + " |")
    if goals:
        lines += ["", "| target | threshold | measured | result | note |", "|---|---|---|---|---|"]
        for g in goals:
            note = g.get("note") or ""
            if g.get("measured") is None:
                note = "; ".join(s for s in (note, str(g.get("reason") or "")) if s)
            lines.append(f"| {g['case']} | {g['target']} | {_fmt(g.get('measured'))} | {g['result']} | {note} |")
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
    write_figure(path, fig, dpi=120)
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line: print the tables (or strict JSON); optionally write the growth plot."""
    ap = argparse.ArgumentParser(prog="python -m c3bf.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions and cases")
    ap.add_argument("--json", action="store_true", help="print the records as JSON")
    ap.add_argument("--plot", metavar="PNG", help="write the growth plot here")
    args = ap.parse_args(argv)
    records = run_benchmarks(quick=args.quick)
    if args.json:  # strict JSON: NaN/inf as null, the reason in null_reason
        print(to_json(records))
    else:
        print(format_table(records))
    if args.plot:
        plot_growth(records, args.plot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
