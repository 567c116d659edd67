"""The paper's Table I (validity of each CBF for each model) checked numerically.

A function ``h`` is a valid CBF on a set of states if, at every state there,

.. math:: \\sup_{u \\in U} \\left[ L_f h(x) + L_g h(x)\\, u + \\gamma h(x) \\right] \\ge 0 .

Since the bracket is affine in ``u``:

* with ``U = R^m`` (unbounded) the supremum is ``+inf`` unless ``L_g h = 0``, so
  the condition fails exactly where ``L_g h = 0`` and ``L_f h + gamma h < 0``;
* with the model's box ``u_min <= u <= u_max`` the supremum is attained at a
  corner: ``L_f h + gamma h + sum_j max(L_g h_j u_min_j, L_g h_j u_max_j)``.

:func:`validity_table` samples states (seeded) for every row, with the vehicle
reference point outside the inflated obstacle (the domain ``D`` of the cone
barriers), or additionally with ``h >= 0`` (the set ``C``) for the bicycle
C3BF row, whose theorem is stated on ``C``.  ``L_f h`` includes the obstacle
motion (``c_dot`` up to twice the vehicle's reference speed).  ``L_g h`` counts
as zero when ``|L_g h|_inf <= 1e-9 (|dh/dp| + |dh/dv|)``.

The "agrees" column compares the sampled verdict with the paper's: a
"Valid ..." verdict agrees when no sampled state fails with unbounded input;
"Not a valid CBF" agrees when some state fails.  States on the measure-zero
set ``{L_g h = 0}`` (which random sampling misses) are added by hand for the
bicycle rows (:func:`degenerate_examples`) and count like sampled failures.
Qualifiers are checked where
they are testable ("No acceleration" / "No steering": that input never enters
``L_g h``); "but conservative" is not assessed.  A match on validity with a
failed qualifier is "partly".  See docs/validity.md for the discussion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from c3bf._checks import integer_at_least, positive
from c3bf.barriers import make_barrier
from c3bf.geometry import Obstacle
from c3bf.models import make_model

__all__ = ["validity_table", "format_validity", "degenerate_examples", "degenerate_states", "EMPTY_DEGENERATE", "ROWS"]

#: ``L_g h`` is zero when its largest entry is below this times ``|dh/dp| + |dh/dv|``
ZERO_LG = 1e-9
#: tolerance of the sup >= 0 test, relative to ``1 + |L_f h| + |gamma h|``
SUP_TOL = 1e-9
#: obstacle speed bound, in units of the vehicle's reference speed ``v_max``
OBSTACLE_SPEED = 2.0
#: the vehicle point is placed between 1.01 r and r + 3 m from the centre
MIN_FACTOR, MAX_EXTRA = 1.01, 3.0

NV = "Not a valid CBF"


@dataclass(frozen=True)
class RowSpec:
    """One row of the table: which barrier, model, obstacle and sampling domain."""

    barrier: str
    model: str
    moving: bool
    paper: str
    domain: str = "D"  # "D": outside the inflated obstacle; "C": also h >= 0
    shape: str = "round"  # "round" (circle/sphere), "ellipse" (ellipse/ellipsoid), "cylinder"
    params: dict = field(default_factory=dict)
    extra: bool = False
    label: str = ""
    barrier_params: dict = field(default_factory=dict)


def _paper_rows() -> list[RowSpec]:
    table = {
        ("ellipse", "unicycle"): (NV, NV),
        ("ellipse", "bicycle"): ("Valid CBF, No acceleration", NV),
        ("ellipse", "quadrotor"): (NV, NV),
        ("hocbf", "unicycle"): ("Valid CBF, No steering", "Valid CBF, but conservative"),
        ("hocbf", "bicycle"): ("Valid CBF", NV),
        ("hocbf", "quadrotor"): ("Valid CBF", "Valid CBF, but conservative"),
        ("c3bf", "unicycle"): ("Valid CBF in D", "Valid CBF in D"),
        ("c3bf", "bicycle"): ("Valid CBF in C", "Valid CBF in C"),
        ("c3bf", "quadrotor"): ("Valid CBF in D", "Valid CBF in D"),
    }
    rows = []
    for (b, m), verdicts in table.items():
        for moving, verdict in zip((False, True), verdicts):
            rows.append(
                RowSpec(
                    b,
                    m,
                    moving,
                    verdict,
                    domain="C" if (b, m) == ("c3bf", "bicycle") else "D",
                    shape="ellipse" if b == "ellipse" else "round",
                )
            )
    return rows


def _extra_rows() -> list[RowSpec]:
    specs = [
        dict(barrier="c3bf", model="bicycle", paper="(theorem only on C)", domain="D"),
        dict(barrier="hocbf", model="unicycle", paper="(Table I row, axle point)", params={"l": 0.0},
             label="unicycle l=0"),
        dict(barrier="ho-sqrt", model="quadrotor", paper="Valid CBF (Sec. III-E)", shape="cylinder"),
        dict(barrier="c3bf-projection", model="quadrotor", paper="Valid CBF in D (Thm. 4)", shape="cylinder"),
    ]
    # the time-horizon C3BF (issue 9), default tau from each model's speed limit
    for m, domain in (("unicycle", "D"), ("bicycle", "C"), ("quadrotor", "D"), ("point2d", "D"), ("point3d", "D")):
        specs.append(dict(barrier="c3bf-horizon", model=m, paper="(not in paper)", domain=domain,
                          barrier_params={"v_max": make_model(m).params.v_max}))
    for pm in ("point2d", "point3d"):
        specs += [
            dict(barrier="c3bf", model=pm, paper="Valid CBF (Sec. III-D)"),
            dict(barrier="hocbf", model=pm, paper="(not in paper)"),
            dict(barrier="ellipse", model=pm, paper="(not in paper)", shape="ellipse"),
        ]
    return [RowSpec(moving=moving, extra=True, **spec) for spec in specs for moving in (False, True)]


ROWS: tuple[RowSpec, ...] = tuple(_paper_rows() + _extra_rows())


# ---------------------------------------------------------------------------- sampling
def _unit(rng: np.random.Generator, d: int) -> np.ndarray:
    z = rng.normal(size=d)
    return z / np.linalg.norm(z)


def _sample_state(name: str, model: Any, rng: np.random.Generator) -> np.ndarray:
    p = model.params
    if name == "unicycle":
        return np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi), rng.uniform(0.0, p.v_max),
                         rng.uniform(-p.omega_max, p.omega_max)])
    if name == "bicycle":
        return np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi), rng.uniform(0.0, p.v_max)])
    if name == "quadrotor":
        x = np.zeros(12)
        x[3:6] = _unit(rng, 3) * rng.uniform(0.0, p.v_max)
        x[6:8] = rng.uniform(-0.5, 0.5, 2)
        x[8] = rng.uniform(-math.pi, math.pi)
        x[9:12] = rng.uniform(-2.0, 2.0, 3)
        return x
    d = model.dim
    return np.r_[np.zeros(d), _unit(rng, d) * rng.uniform(0.0, p.v_max)]


def _sample_obstacle(spec: RowSpec, model: Any, x: np.ndarray, rng: np.random.Generator) -> Obstacle:
    d = model.dim
    rr = model.default_radius
    pv = model.position(x)
    vel = _unit(rng, d) * rng.uniform(0.0, OBSTACLE_SPEED * model.params.v_max) if spec.moving else np.zeros(d)
    if spec.shape == "ellipse":
        axes = rng.uniform(0.1, 0.5, d)
        inflated = axes + rr
        k = rng.uniform(MIN_FACTOR, 1.0 + MAX_EXTRA / inflated.min())
        # vehicle point at p_v = c - p with sum (p_i / A_i)^2 = k^2 > 1
        p = k * inflated * _unit(rng, d)
        return Obstacle(pv + p, velocity=vel, axes=axes)
    radius = rng.uniform(0.1, 0.5)
    r = radius + rr
    dist = rng.uniform(MIN_FACTOR * r, r + MAX_EXTRA)
    if spec.shape == "cylinder":
        axis = _unit(rng, 3)
        u = _unit(rng, 3)
        perp = u - (u @ axis) * axis
        perp /= np.linalg.norm(perp)
        center = pv + dist * perp + rng.uniform(-2.0, 2.0) * axis
        return Obstacle(center, velocity=vel, radius=radius, axis=axis)
    return Obstacle(pv + dist * _unit(rng, d), velocity=vel, radius=radius)


# ---------------------------------------------------------------------------- evaluation
def _lie_record(model: Any, x: np.ndarray, obs: Obstacle, lie: Any) -> dict[str, Any]:
    """What a counterexample or degenerate example shows of one evaluation: the state (by name), the obstacle,
    ``h``, ``L_f h`` and ``L_g h``."""
    return {
        "state": dict(zip(model.state_names, x.tolist())),
        "obstacle": repr(obs),
        "h": lie.h,
        "Lf_h": lie.Lf_h,
        "Lg_h": lie.Lg_h.tolist(),
    }


def _judge(spec: RowSpec, fail_unbounded: float, absent: list[str]) -> tuple[str, str]:
    paper = spec.paper
    if paper.startswith("Not a valid"):
        return ("yes" if fail_unbounded > 0 else "no"), ""
    if not paper.startswith("Valid"):
        return "n/a", ""
    if fail_unbounded > 0:
        return "no", ""
    notes = []
    ok = True
    if "No acceleration" in paper:
        ok &= "a" in absent
        notes.append("acceleration never enters" if "a" in absent else "acceleration enters")
    if "No steering" in paper:
        steer = [n for n in absent if n in ("alpha", "beta")]
        ok &= bool(steer)
        notes.append("steering never enters" if steer else "steering enters (l > 0)")
    if "conservative" in paper:
        notes.append("conservatism not assessed")
    return ("yes" if ok else "partly"), "; ".join(notes)


def _evaluate(spec: RowSpec, samples: int, rng: np.random.Generator, gamma: float) -> dict:
    model = make_model(spec.model, **spec.params)
    barrier = make_barrier(spec.barrier, **spec.barrier_params)
    lo, hi = model.u_min, model.u_max
    fails = [0, 0]  # samples failing the unbounded and the box check
    absent_count = np.zeros(model.m, dtype=int)
    first: list[dict | None] = [None, None]  # the first counterexample of each check
    drawn = 0
    kept = 0
    max_draws = 50 * samples
    while kept < samples and drawn < max_draws:
        drawn += 1
        x = _sample_state(spec.model, model, rng)
        obs = _sample_obstacle(spec, model, x, rng)
        lie = barrier.lie(model, x, obs)
        if spec.domain == "C" and lie.h < 0:
            continue
        kept += 1
        drift = lie.Lf_h + gamma * lie.h
        tol = SUP_TOL * (1.0 + abs(lie.Lf_h) + abs(gamma * lie.h))
        zero = np.abs(lie.Lg_h) <= ZERO_LG * (np.abs(lie.dh_dp).sum() + np.abs(lie.dh_dv).sum())
        absent_count += zero
        unbounded_ok = (not np.all(zero)) or drift >= -tol
        best = drift + float(np.sum(np.maximum(lie.Lg_h * lo, lie.Lg_h * hi)))
        bounded_ok = best >= -tol
        record = None
        if not (unbounded_ok and bounded_ok):
            record = {**_lie_record(model, np.round(x, 6), obs, lie), "sup_bounded": best}
        for k, ok in enumerate((unbounded_ok, bounded_ok)):
            if not ok:
                fails[k] += 1
                first[k] = record if first[k] is None else first[k]
    (n_unb, n_box), (cex_unb, cex_box) = fails, first
    n = kept
    absent = [name for name, c in zip(model.input_names, absent_count) if n and c == n]
    fu = n_unb / n if n else math.nan
    fb = n_box / n if n else math.nan
    agrees, note = _judge(spec, fu, absent)
    if spec.domain == "C":
        note = "; ".join(filter(None, [f"sampled on C (h >= 0), {n}/{drawn} draws kept", note]))
    return {
        "barrier": spec.barrier,
        "model": spec.label or spec.model,
        "obstacle": "moving" if spec.moving else "static",
        "shape": spec.shape,
        "domain": spec.domain,
        "n": n,
        "fail_unbounded": fu,
        "fail_bounded": fb,
        "inputs_never_entering": absent,
        "counterexample": cex_unb if cex_unb is not None else cex_box,
        "counterexample_kind": "unbounded" if cex_unb is not None else ("bounded" if cex_box is not None else None),
        "paper": spec.paper,
        "agrees": agrees,
        "note": note,
        "extra": spec.extra,
        "degenerate_counterexample": None,
    }


def validity_table(samples: int = 2000, seed: int = 0, gamma: float = 1.0) -> list[dict]:
    """Sample the CBF condition for every row of the paper's Table I (and extra rows).

    Parameters
    ----------
    samples : int
        States per row (per static/moving case).
    seed : int
        Seed of the NumPy generator; each row gets its own stream.
    gamma : float
        Gain of ``kappa(h) = gamma h``.

    Returns
    -------
    list of dict
        One dict per row with keys ``barrier, model, obstacle, shape, domain, n,
        fail_unbounded, fail_bounded, inputs_never_entering, counterexample,
        counterexample_kind, paper, agrees, note, extra, degenerate_counterexample``
        (the last: a constructed state on ``{L_g h = 0}`` violating the condition,
        from :func:`degenerate_examples`, for the Table I rows it concerns).
    """
    samples = integer_at_least(samples, 1, "validity_table samples")
    seed = integer_at_least(seed, 0, "validity_table seed")
    gamma = positive(gamma, "validity_table gamma", unit="1/s")
    seeds = np.random.SeedSequence(seed).spawn(len(ROWS))
    rows = [_evaluate(spec, samples, np.random.default_rng(s), gamma) for spec, s in zip(ROWS, seeds)]
    # fold in the constructed states on {L_g h = 0}, which random sampling misses
    for ex in degenerate_examples(gamma):
        if ex["Lf_h + gamma h"] >= 0:
            continue
        b, m, o = (part.strip() for part in ex["row"].split("/"))
        for r in rows:
            if (r["barrier"], r["model"], r["obstacle"], r["extra"]) != (b, m, o, False):
                continue
            r["degenerate_counterexample"] = ex
            extra = "a constructed state with L_g h = 0 violates the condition (measure-zero set)"
            r["note"] = "; ".join(filter(None, [r["note"], extra]))
            if r["paper"].startswith("Not a valid"):
                r["agrees"] = "yes"
            elif r["paper"].startswith("Valid"):
                r["agrees"] = "no"
    return rows


def degenerate_examples(gamma: float = 1.0) -> list[dict]:
    """Hand-constructed states on the measure-zero set ``L_g h = 0`` where the CBF condition fails.

    Random sampling (almost surely) misses the set ``{L_g h = 0}`` whenever ``L_g h``
    is not identically zero; the paper's "Not a valid CBF" arguments for the
    bicycle live exactly there.  Each example is built in closed form:

    * ellipse / bicycle, static: obstacle dead ahead on an axis, ``p = (d, 0)``,
      ``theta = 0``: ``dh/dp`` is parallel to the heading, so ``beta`` does not
      enter, and ``L_f h + gamma h = -2 v d / A_1^2 + gamma (d^2/A_1^2 - 1) < 0``
      close to the obstacle;
    * ellipse / bicycle, moving: the same with the obstacle approaching;
    * hocbf / bicycle, moving: obstacle abeam, ``p = rho n`` (``n`` the left
      normal), closing sideways at ``c_dot . n = -rho (k_1 + v/l_r)``, which
      cancels the ``beta`` column; then ``L_f psi_1 + gamma psi_1 < 0``.

    Returns one dict per example with the state, obstacle, ``h``, ``L_f h``,
    ``L_g h`` and ``L_f h + gamma h``.
    """
    gamma = positive(gamma, "degenerate_examples gamma", unit="1/s")
    model = make_model("bicycle")
    rr = model.default_radius
    out = []
    a = np.array([0.3, 0.2])
    d = 1.05 * (a[0] + rr)
    for name, vel in (("ellipse / bicycle / static", [0.0, 0.0]), ("ellipse / bicycle / moving", [-1.0, 0.0])):
        x = np.array([0.0, 0.0, 0.0, 1.0])
        obs = Obstacle([d, 0.0], velocity=vel, axes=a)
        out.append((name, "ellipse", x, obs))
    hb = make_barrier("hocbf")
    v, rho, radius = 0.1, 1.0, 0.3
    x = np.array([0.0, 0.0, 0.0, v])
    cdot_n = -rho * (hb.k1 + v / model.params.l_r)
    out.append(("hocbf / bicycle / moving", "hocbf", x, Obstacle([0.0, rho], velocity=[v, cdot_n], radius=radius)))
    rows = []
    for name, bname, x, obs in out:
        lie = make_barrier(bname).lie(model, x, obs)
        rows.append({"row": name, **_lie_record(model, x, obs, lie), "Lf_h + gamma h": lie.Lf_h + gamma * lie.h})
    return rows


#: why ``{L_g h = 0}`` has no state in the row's domain (Table I rows where it is empty), with the algebra
_EMPTY = {
    ("c3bf", "unicycle"): (
        "empty in D: the input enters only through the vehicle point's acceleration, "
        "dv/dt = c_ddot - B(x) u + (drift), B = [[cos th, -l sin th], [sin th, l cos th]] with det B = l > 0, so "
        "L_g h = -(dh/dv)^T B = 0 iff dh/dv = p + s v/|v| = 0, which needs s = |p|; but s = sqrt(|p|^2 - r^2) < |p| "
        "for r > 0 (and |dh/dv| >= |p| - s > 0 also at the regularised |v| -> 0)"),
    ("c3bf", "quadrotor"): (
        "empty in D: the thrusts enter dv/dt through B(x) u = R (e3 F / m + l (I^-1 tau) x e3); the collective "
        "thrust and the roll and pitch torques span R e3, R e1 and R e2, so B has rank 3 and L_g h = -(dh/dv)^T B = 0 "
        "iff dh/dv = p + s v/|v| = 0, impossible for r > 0 as |p| > s"),
    ("hocbf", "unicycle"): (
        "empty in D: psi_1 = 2 p.v + k1 (|p|^2 - r^2), the input enters through dv/dt = -B(x) u + (drift) with B "
        "invertible (det B = l > 0), so L_g psi_1 = -2 p^T B = 0 iff p = 0, the obstacle's centre"),
    ("hocbf", "quadrotor"): (
        "empty in D: L_g psi_1 = -2 p^T B(x) with B of rank 3 (collective thrust, roll and pitch torques through "
        "the offset l), so L_g psi_1 = 0 iff p = 0, the obstacle's centre"),
}
EMPTY_DEGENERATE = {(b, m, o): why for (b, m), why in _EMPTY.items() for o in ("static", "moving")}
EMPTY_DEGENERATE[("c3bf", "bicycle", "static")] = (
    "empty in C for v > 0: with a static obstacle v_rel = -v e_th, so L_g h = (-(p.e_th - s), "
    "-+ v^2 (p.e_perp) (1/l_r + 1/s)) (a, beta); the a-entry vanishes only on the cone's edge p.e_th = s, where "
    "p.e_perp = +-r != 0, so the beta-entry does not; at v = 0 the relative velocity is zero, the barrier's "
    "singular point (regularised)")
#: multi-start constrained searches per row (SLSQP) and the residual accepted as ``L_g h = 0`` (relative)
DEGENERATE_STARTS = 8
DEGENERATE_TOL = 1e-8


def _degenerate_layout(spec: RowSpec, model: Any) -> tuple[list[tuple[float, float]], Any]:
    """Bounds of the search vector ``z = (state, p, c_dot)`` and ``z -> (x, obstacle)`` for one row."""
    pm = model.params
    d = model.dim
    if spec.model == "unicycle":
        sb = [(-math.pi, math.pi), (0.0, pm.v_max), (-pm.omega_max, pm.omega_max)]

        def state(z):
            return np.array([0.0, 0.0, z[0], z[1], z[2]])
    elif spec.model == "bicycle":
        sb = [(-math.pi, math.pi), (0.0, pm.v_max)]

        def state(z):
            return np.array([0.0, 0.0, z[0], z[1]])
    else:  # quadrotor
        sb = [(-pm.v_max, pm.v_max)] * 3 + [(-0.5, 0.5)] * 2 + [(-math.pi, math.pi)] + [(-2.0, 2.0)] * 3

        def state(z):
            x = np.zeros(12)
            x[3:12] = z[:9]
            return x
    ns = len(sb)
    if spec.shape == "ellipse":
        axes = np.array([0.3, 0.2, 0.25][:d])
        reach = float(axes.max() + model.default_radius + MAX_EXTRA)
    else:
        axes = None
        reach = 0.3 + model.default_radius + MAX_EXTRA
    vb = OBSTACLE_SPEED * pm.v_max
    bounds = sb + [(-reach, reach)] * d + ([(-vb, vb)] * d if spec.moving else [])

    def build(z):
        x = state(z)
        q = np.asarray(z[ns:ns + d])
        vel = np.asarray(z[ns + d:ns + 2 * d]) if spec.moving else np.zeros(d)
        c = model.position(x) + q
        return x, (Obstacle(c, velocity=vel, axes=axes) if axes is not None else Obstacle(c, velocity=vel,
                                                                                          radius=0.3)), q

    return bounds, (ns, axes, build)


def degenerate_states(gamma: float = 1.0, seed: int = 0, starts: int = DEGENERATE_STARTS,
                      rows: Any = None) -> list[dict]:
    """A constructed state on ``{L_g h = 0}`` for EVERY row of the paper's Table I, or why there is none.

    For each row the search minimises ``L_f h + gamma h`` over the row's domain (``D``: the vehicle
    point outside the inflated obstacle, ``|p| >= 1.01 r``, for an ellipse ``sum (p_i / A_i)^2 >=
    1.01^2``; ``C``: also ``h >= 0``) subject to

    .. math:: L_g h(x) = 0 \\quad (\\text{relative to } |\\partial h/\\partial p|_1 + |\\partial h/\\partial v|_1),

    by SLSQP (scipy) from ``starts`` seeded starting points, with the state in the sampling box of
    :func:`validity_table` and the obstacle's velocity within :data:`OBSTACLE_SPEED` times ``v_max``.
    The most negative ``L_f h + gamma h`` found on the set is reported: below zero the CBF
    condition fails there for every input (a counterexample on the measure-zero set random sampling
    misses); at or above zero none was found (a search, not a proof).  Where the set is empty in the
    domain, the algebra is in :data:`EMPTY_DEGENERATE` (and the search, run anyway, finds no
    feasible point).

    ``rows`` (optional) selects Table I rows by index (each row has its own seeded stream, so
    the answer of a row does not depend on the selection).

    Returns
    -------
    list of dict
        One per (selected) Table I row: ``row`` ("barrier / model / static|moving"), ``empty`` (bool),
        ``reason`` (the algebra, or ""), ``found`` (a feasible state was found), ``value``
        (``L_f h + gamma h`` there, NaN if none), ``residual`` (``|L_g h|_inf`` relative),
        ``h``, ``state``, ``obstacle`` (its repr), ``x``, ``center``, ``velocity`` (to rebuild it), ``starts``.
    """
    from scipy.optimize import minimize

    gamma = positive(gamma, "degenerate_states gamma", unit="1/s")
    seed = integer_at_least(seed, 0, "degenerate_states seed")
    starts = integer_at_least(starts, 1, "degenerate_states starts")
    paper = [spec for spec in ROWS if not spec.extra]
    seeds = np.random.SeedSequence(seed + 11).spawn(len(paper))
    out = []
    chosen = range(len(paper)) if rows is None else [int(i) for i in rows]
    for i in chosen:
        spec, ss = paper[i], seeds[i]
        model = make_model(spec.model, **spec.params)
        barrier = make_barrier(spec.barrier, **spec.barrier_params)
        bounds, (ns, axes, build) = _degenerate_layout(spec, model)
        d = model.dim
        rr = model.default_radius
        lo = np.array([b[0] for b in bounds])
        hi = np.array([b[1] for b in bounds])

        cache: dict[bytes, Any] = {}

        def lie_of(z):  # SLSQP asks for the objective and every constraint at the same points
            key = np.asarray(z, float).tobytes()
            if key not in cache:
                if len(cache) > 4096:
                    cache.clear()
                x, obs, _q = build(z)
                cache[key] = barrier.lie(model, x, obs)
            return cache[key]

        def lg(z):
            lie = lie_of(z)
            return np.asarray(lie.Lg_h, float) / (np.abs(lie.dh_dp).sum() + np.abs(lie.dh_dv).sum() + 1e-12)

        def outside(z):
            q = np.asarray(z[ns:ns + d])
            if axes is not None:
                return float(np.sum((q / (axes + rr)) ** 2) - MIN_FACTOR**2)
            return float(q @ q / (MIN_FACTOR * (0.3 + rr)) ** 2 - 1.0)

        rng = np.random.default_rng(ss)
        # inputs that never enter L_g h (zero at every probe) are no constraint: SLSQP needs a full-rank Jacobian
        probe = np.array([np.abs(lg(rng.uniform(lo, hi))) for _ in range(8)])
        live = np.flatnonzero(probe.max(axis=0) > DEGENERATE_TOL)
        cons = [{"type": "ineq", "fun": outside}]
        if live.size:
            cons.insert(0, {"type": "eq", "fun": lambda z: lg(z)[live]})
        if spec.domain == "C":
            cons.append({"type": "ineq", "fun": lambda z: float(lie_of(z).h)})
        if spec.moving:
            vb = OBSTACLE_SPEED * model.params.v_max
            cons.append({"type": "ineq", "fun": lambda z: vb**2 - float(np.sum(np.asarray(z[ns + d:]) ** 2))})

        def objective(z):
            lie = lie_of(z)
            return float(lie.Lf_h + gamma * lie.h)

        best = None
        for _ in range(starts):
            z0 = rng.uniform(lo, hi)
            try:
                res = minimize(objective, z0, method="SLSQP", bounds=bounds, constraints=cons,
                               options={"maxiter": 100, "ftol": 1e-10})
            except (ValueError, FloatingPointError):  # pragma: no cover - a start outside the barrier's domain
                continue
            z = np.clip(res.x, lo, hi)
            if not np.all(np.isfinite(z)):
                continue
            ok = np.max(np.abs(lg(z))) <= DEGENERATE_TOL and all(c["fun"](z) >= -1e-9 for c in cons
                                                                   if c["type"] == "ineq")
            if ok and (best is None or objective(z) < best[0]):
                best = (objective(z), z)
        key = (spec.barrier, spec.model, "moving" if spec.moving else "static")
        row = {"row": f"{spec.barrier} / {spec.model} / {'moving' if spec.moving else 'static'}",
               "domain": spec.domain, "empty": key in EMPTY_DEGENERATE, "reason": EMPTY_DEGENERATE.get(key, ""),
               "found": best is not None, "value": math.nan, "residual": math.nan, "h": math.nan, "state": None,
               "obstacle": None, "starts": starts, "x": None, "center": None, "velocity": None}
        if best is not None:
            x, obs, _q = build(best[1])
            lie = barrier.lie(model, x, obs)
            row.update(value=float(lie.Lf_h + gamma * lie.h), residual=float(np.max(np.abs(lg(best[1])))),
                       h=float(lie.h), state=dict(zip(model.state_names, np.round(x, 6).tolist())),
                       obstacle=repr(obs), x=x.tolist(), center=np.asarray(obs.center, float).tolist(),
                       velocity=np.asarray(obs.velocity, float).tolist())
        out.append(row)
    return out


def format_validity(rows: list[dict]) -> str:
    """A fixed-width text table: our sampled verdict beside the paper's, then one counterexample per failing row."""
    head = ("barrier", "model", "obstacle", "dom", "n", "fail(u free)", "fail(u box)", "never enters",
            "paper (Table I)", "agrees")
    body = []
    for r in rows:
        body.append(
            (
                r["barrier"] + ("*" if r["extra"] else ""),
                r["model"],
                r["obstacle"] + ("" if r["shape"] == "round" else f" {r['shape']}"),
                r["domain"],
                str(r["n"]),
                f"{r['fail_unbounded']:.3f}",
                f"{r['fail_bounded']:.3f}",
                ",".join(r["inputs_never_entering"]) or "-",
                r["paper"],
                r["agrees"],
            )
        )
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    lines = [fmt.format(*head).rstrip(), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*b).rstrip() for b in body]
    lines.append("* extra row (not in the paper's Table I). fail = fraction of sampled states with "
                 "sup_u [Lf h + Lg h u + gamma h] < 0.")
    notes = [(r, r["note"]) for r in rows if r["note"]]
    if notes:
        lines.append("")
        lines.append("Notes:")
        for r, note in notes:
            lines.append(f"  {r['barrier']} / {r['model']} / {r['obstacle']}: {note}")
    cex = [r for r in rows if r["counterexample"] is not None]
    if cex:
        lines.append("")
        lines.append("Counterexamples (first failing sample per row):")
        for r in cex:
            c = r["counterexample"]
            state = ", ".join(f"{k}={v:.3g}" for k, v in c["state"].items())
            lg = ", ".join(f"{v:.3g}" for v in c["Lg_h"])
            lines.append(
                f"  {r['barrier']} / {r['model']} / {r['obstacle']} [{r['counterexample_kind']}]: "
                f"h={c['h']:.3g} Lf_h={c['Lf_h']:.3g} Lg_h=[{lg}] sup_box={c['sup_bounded']:.3g}"
            )
            lines.append(f"      x: {state}")
            lines.append(f"      {c['obstacle']}")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m c3bf.study.validity
    import argparse

    ap = argparse.ArgumentParser(description="Paper Table I checked numerically")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gamma", type=float, default=1.0)
    args = ap.parse_args()
    print(format_validity(validity_table(args.samples, args.seed, args.gamma)))
    print()
    print("States on the set L_g h = 0 (missed by random sampling) where the CBF condition fails:")
    for ex in degenerate_examples(args.gamma):
        lg = ", ".join(f"{v:.3g}" for v in ex["Lg_h"])
        print(f"  {ex['row']}: h={ex['h']:.3g} Lf_h={ex['Lf_h']:.3g} Lg_h=[{lg}] "
              f"Lf_h + gamma h={ex['Lf_h + gamma h']:.3g}")
        print(f"      x: {ex['state']}")
        print(f"      {ex['obstacle']}")
