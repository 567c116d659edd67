"""Where the time of one compiled single call goes: the whole call, the kernel alone, and numba's dispatch.

For each case (the bench's problems, ``limits=False`` as in ``c3bf bench``) it prints the median over
20,000 calls of

* ``full``: ``SafetyFilter(...)(x, u_ref, obstacles)``;
* ``kernel``: ``c3bf._numba.single.filter_one`` called from Python on obstacle blocks packed beforehand;
* ``dispatch``: an empty compiled function of the same eight arguments (numba's call overhead);

so ``full - kernel`` is the Python around the kernel and ``kernel - dispatch`` the kernel's own work.
It also prints the share of infeasible steps and of steps handed back to the Python QP stage.

    PYTHONPATH=src python benchmarks/profile_single.py
"""

from __future__ import annotations

import time
import warnings

import numba
import numpy as np

from c3bf import SafetyFilter
from c3bf.bench import PROJECTION_CASE, _cylinder_problems, _problems, make_model

CASES = (("unicycle/1obs", "unicycle", "c3bf", 1), ("unicycle/10obs", "unicycle", "c3bf", 10),
         ("point3d/10obs", "point3d", "c3bf", 10), ("quadrotor/10obs", "quadrotor", "c3bf", 10),
         (PROJECTION_CASE, "quadrotor", "c3bf-projection", 10))


@numba.njit(cache=True)
def _empty(a, b, c, d, e, f, g, h):  # noqa: ARG001 - the dispatch of eight array arguments, nothing else
    return 0


def _median_us(fn, items, reps: int = 20000) -> float:
    times = np.empty(reps)
    n = len(items)
    for i in range(reps):
        item = items[i % n]
        t = time.perf_counter_ns()
        fn(item)
        times[i] = time.perf_counter_ns() - t
    return float(np.median(times)) / 1000.0


def main() -> None:
    for case, model, barrier, n_obs in CASES:
        probs = _cylinder_problems(10, 64, seed=10) if barrier == "c3bf-projection" else \
            _problems(model, n_obs, 64, seed=n_obs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            filt = SafetyFilter(make_model(model), barrier, limits=False)
        path = filt._compiled
        if path is None:
            print(f"{case}: no compiled path (numba missing?)")
            continue
        full = _median_us(lambda p: filt(*p), probs)
        packed = []
        for x, u_ref, obs in probs:  # one call packs the obstacles; keep a copy of the block it wrote
            path(x, u_ref, obs, 0.0)
            N = len(obs)
            packed.append((x, u_ref, path.obuf[:N * path.cols].reshape(N, path.cols).copy(), np.empty(path.m),
                           np.empty((N, path.tcols))))
        kernel = _median_us(lambda p: path.run(path.P, p[0], p[1], p[2], p[3], p[4], path.WS, path.IWS), packed)
        dispatch = _median_us(lambda p: _empty(path.P, p[0], p[1], p[2], p[3], p[4], path.WS, path.IWS), packed)
        codes = [path.run(path.P, *p, path.WS, path.IWS) for p in packed]
        infeasible = np.mean([(c & 7) == 1 for c in codes])
        handed_back = np.mean([c in (4, 5) for c in codes])
        print(f"{case}: full {full:.2f} us, kernel {kernel:.2f} us, dispatch {dispatch:.2f} us "
              f"(Python {full - kernel:.2f}, kernel work {kernel - dispatch:.2f}); infeasible {infeasible:.0%}, "
              f"handed back {handed_back:.0%}")


if __name__ == "__main__":
    main()
