"""Timing cases for before/after comparisons: ``python benchmarks/cases.py [--quick] [--cases A,B] [--list]``.

Uses only the public API that exists before and after the one-core refactoring (issue 8):
``make_model``, ``Obstacle``, ``SafetyFilter`` and ``BatchSafetyFilter`` (from ``c3bf.batch``), so the
same script times any checkout; :mod:`benchmarks.before_after` runs it with ``PYTHONPATH`` pointing at
each tree's ``src``.  Prints one JSON object on stdout::

    {"c3bf": "<path of the imported package>", "quick": bool,
     "cases": {name: {"median_us": float, "p95_us": float, "calls": int}
                     | {"error": "<why the case could not run at this commit>"}}}

Cases (names are stable; problems are seeded and identical at every commit):

* ``single/MODEL/Kobs``: one ``SafetyFilter(model, "c3bf")`` call, K = 1 or 10 obstacles 0.8-4 m
  around a robot near rest, half of them approaching; time per call over 64 problems;
* ``single/quadrotor/10cyl-projection``: the quadrotor with ``"c3bf-projection"`` among 10 long cylinders;
* ``batched/MODEL/10obs [BACKEND]``: ``BatchSafetyFilter(model, "c3bf", backend=BACKEND)`` on B rows of
  the same kind of problems; time per row.  A model or backend a commit does not support is an ``error``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from typing import Any, Callable

import numpy as np

MODELS = ("unicycle", "bicycle", "point2d", "point3d", "quadrotor")


def case_names() -> list[str]:
    """Every case name, in table order."""
    names = [f"single/{m}/{k}obs" for m in MODELS for k in (1, 10)]
    names.append("single/quadrotor/10cyl-projection")
    names += [f"batched/{m}/10obs [{b}]" for m in MODELS for b in ("numpy", "numba")]
    return names


def _problems(model_name: str, n_obs: int, count: int, seed: int, cylinders: bool = False) -> list[tuple]:
    """Seeded ``(x, u_ref, obstacles)`` problems (robot near rest, obstacles 0.8-4 m away)."""
    from c3bf import Obstacle, make_model

    model = make_model(model_name)
    rng = np.random.default_rng(seed)
    d = 3 if model_name in ("point3d", "quadrotor") else 2
    out = []
    for _ in range(count):
        x = np.zeros(model.n)
        if model_name in ("unicycle", "bicycle"):
            x[2] = rng.uniform(-0.3, 0.3)
            x[3] = rng.uniform(0.05, 0.2)
        elif model_name.startswith("point"):
            x[d] = rng.uniform(0.05, 0.3)
        else:  # quadrotor: hovering 1 m up, moving forward
            x[2] = 1.0
            x[3] = rng.uniform(0.05, 0.3)
        pos = np.asarray(model.position(x), dtype=float)
        obs = []
        for _j in range(n_obs):
            if cylinders:  # long cylinder: random axis n passing 0.8-4 m from the robot
                axis = rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                radial = rng.normal(size=3)
                radial -= (radial @ axis) * axis
                radial /= np.linalg.norm(radial)
                c = pos + radial * rng.uniform(0.8, 4.0) + axis * rng.uniform(-1.0, 1.0)
                v = -radial * rng.uniform(0.0, 0.2) if rng.random() < 0.5 else np.zeros(3)
                obs.append(Obstacle(c, velocity=v, radius=float(rng.uniform(0.05, 0.2)), axis=axis,
                                    height=float(rng.uniform(3.0, 10.0))))
                continue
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


def _stats(times_us: np.ndarray) -> dict[str, Any]:
    return {"median_us": float(np.median(times_us)), "p95_us": float(np.percentile(times_us, 95)),
            "calls": int(times_us.size)}


def _time_single(model_name: str, barrier: str, n_obs: int, cylinders: bool, quick: bool) -> dict[str, Any]:
    from c3bf import SafetyFilter, make_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:  # the paper's QP at every commit: state limits (on by default since they exist) off
            filt = SafetyFilter(make_model(model_name), barrier, limits=False)
        except TypeError:  # a commit before the limits option
            filt = SafetyFilter(make_model(model_name), barrier)
    probs = _problems(model_name, n_obs, 64, seed=n_obs, cylinders=cylinders)
    for p in probs[:8]:
        filt(*p)
    reps = 256 if quick else 2048
    pc = time.perf_counter_ns
    out = np.empty(reps)
    for i in range(reps):
        p = probs[i % 64]
        t0 = pc()
        filt(*p)
        out[i] = (pc() - t0) * 1e-3
    return _stats(out)


def _time_batched(model_name: str, backend: str, quick: bool) -> dict[str, Any]:
    from c3bf import make_model

    try:
        from c3bf.batch import BatchSafetyFilter
    except ImportError:  # should a later layout move it
        from c3bf import BatchSafetyFilter

    B = 1024 if quick else 4096
    probs = _problems(model_name, 10, B, seed=1000)
    X = np.stack([p[0] for p in probs])
    U = np.stack([p[1] for p in probs])
    C = np.array([[ob.center for ob in p[2]] for p in probs])
    V = np.array([[ob.velocity for ob in p[2]] for p in probs])
    R = np.array([[ob.radius for ob in p[2]] for p in probs])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        bf = BatchSafetyFilter(make_model(model_name), "c3bf", backend=backend)
        bf(X, U, C, V, R)  # compilation / first call, not timed
    out = np.empty(3 if quick else 7)
    for i in range(out.size):
        t0 = time.perf_counter()
        bf(X, U, C, V, R)
        out[i] = (time.perf_counter() - t0) / B * 1e6
    return _stats(out)


def _runner(name: str, quick: bool) -> Callable[[], dict[str, Any]]:
    kind, model_name, rest = name.split("/", 2)
    if kind == "single" and rest == "10cyl-projection":
        return lambda: _time_single(model_name, "c3bf-projection", 10, True, quick)
    if kind == "single":
        return lambda: _time_single(model_name, "c3bf", int(rest.removesuffix("obs")), False, quick)
    backend = rest.split("[", 1)[1].rstrip("]")
    return lambda: _time_batched(model_name, backend, quick)


def run_cases(names: list[str], quick: bool) -> dict[str, dict[str, Any]]:
    """Time the named cases; a case that fails at this commit reports ``{"error": message}``."""
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        try:
            out[name] = _runner(name, quick)()
        except Exception as exc:  # an unsupported model/backend at this commit is a result, not a crash
            out[name] = {"error": f"{type(exc).__name__}: {exc}".splitlines()[0][:300]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, smaller batches")
    ap.add_argument("--cases", help="comma-separated case names (default: all; see --list)")
    ap.add_argument("--list", action="store_true", help="print the case names and exit")
    args = ap.parse_args(argv)
    if args.list:
        print("\n".join(case_names()))
        return 0
    names = case_names() if not args.cases else [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [n for n in names if n not in case_names()]
    if unknown:
        ap.error(f"unknown case(s) {unknown}; expected names from --list")
    import c3bf

    result = {"c3bf": c3bf.__file__, "quick": bool(args.quick), "cases": run_cases(names, args.quick)}
    print(json.dumps(result, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
