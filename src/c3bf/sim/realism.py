"""Realism knobs: sensor noise, obstacle estimation, latency, control rate, actuator lag, model mismatch.

By default a run is ideal: the filter sees the plant's true state and the
scripted obstacles' true centres and velocities, its command acts at once, and
the plant has the filter model's parameters.  :class:`Realism` makes each of
these imperfect, seeded, so that a run stays reproducible.  With every knob at
its default (:attr:`Realism.is_null`) :func:`c3bf.sim.simulate` does exactly
what it did without them (bit for bit).

What the knobs do at a control instant ``t_j`` (period ``T_c``)
-----------------------------------------------------------------
* **state noise**: the measured state is ``x_hat_j = x_j + e_j`` with
  independent Gaussian ``e_j`` on the position coordinates
  (``position_noise`` sigma, m, each axis), the heading (``heading_noise``,
  rad: ``theta`` of the planar robots, the yaw ``psi`` of the quadrotor) and
  the velocity coordinates (``velocity_noise``, m/s: the speed ``v`` of the
  unicycle and the bicycles, each component of the point masses' and the
  quadrotor's velocity).
* **obstacle estimation**: the filter's obstacle ``j`` is centred at
  ``c_hat_j = c_j(t_j) + n_j``, ``n_j ~ N(0, sigma_c^2 I)``
  (``obstacle_position_noise``, m).  Its velocity is the true ``c_dot_j`` plus
  ``N(0, sigma_v^2 I)`` (``obstacle_velocity_noise``, m/s), or, with
  ``obstacle_velocity = "difference"``, the finite difference of the noisy
  centres ``(c_hat_j(t_j) - c_hat_j(t_{j-1})) / T_c`` (zero at ``t_0``, where
  no earlier measurement exists).  Other robots of a multi-agent run are
  obstacles like the scripted ones.
* **latency** of ``k`` periods (``latency``): the reference and the filter at
  ``t_j`` act on the measurement (state and obstacles) taken at ``t_{j-k}``
  (at ``t_0`` for the first ``k`` instants).  A transport delay of ``k T_c``
  anywhere in a loop this rate makes the same closed loop, apart from the
  first ``k`` periods.
* **control rate** (``control_rate``, Hz): replaces the scenario's rate (the
  ideal plant's RK4 step is shortened to divide the new period when needed).
* **actuator lag** (``actuator_tau``, s): the applied input follows the
  command through ``tau u_a' = u_c - u_a``.  Over one period with the command
  held, the plant gets the period's mean of the exact response,

  .. math:: \\bar u = u_c + (u_a - u_c)\\,\\frac{\\tau}{T_c}(1 - e^{-T_c/\\tau}),
            \\qquad u_a \\leftarrow u_c + (u_a - u_c)\\,e^{-T_c/\\tau},

  with ``u_a`` starting at the first command (the actuators settled).
* **parameter mismatch** (``mass_ratio``, ``l_ratio``, ``wheelbase_ratio``:
  plant value over the filter model's): the plant is built from the model with
  the offset ``l`` (unicycle, quadrotor) or both axle distances ``l_f, l_r``
  (bicycles) scaled, so the robot's true disc (where its clearance is measured)
  and its dynamics differ from what the filter assumes.  The mass scales the
  quadrotor's ``mass``; on the MuJoCo plant of the wheeled robots the chassis
  mass (hardware option ``chassis_mass``); on the ideal plant of the
  acceleration-input models the commanded accelerations, ``a_true = a / mass_ratio``
  (a force-controlled drive tuned for the model's mass).  A knob that does not
  apply to the model (``l_ratio`` of a bicycle) is a :class:`C3BFInputError`.

Random numbers come from ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(agent,)))``: one stream per robot, drawn in a fixed order at every
control instant, so the same seed gives the same noise for every barrier (the
paired comparisons of :mod:`c3bf.study.robustness` rely on it).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np

from c3bf import _checks as checks
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle
from c3bf.models.base import Model, make_model

__all__ = ["Realism", "RealismRun", "REALISM_KEYS", "make_realism", "state_indices"]

#: the knobs, their meaning and unit (the keys of the ``[realism]`` table)
REALISM_KEYS: dict[str, str] = {
    "position_noise": "sigma of the measured position, each axis, m",
    "heading_noise": "sigma of the measured heading (yaw), rad",
    "velocity_noise": "sigma of the measured velocity (speed), m/s",
    "obstacle_position_noise": "sigma of the estimated obstacle centres, each axis, m",
    "obstacle_velocity_noise": "sigma added to the obstacle velocities, each axis, m/s",
    "obstacle_velocity": "'true' (plus obstacle_velocity_noise) or 'difference' (finite differences of noisy centres)",
    "latency": "control periods between a measurement and the command computed from it (integer >= 0)",
    "control_rate": "rate of the reference and the filter, Hz (0: the scenario's)",
    "actuator_tau": "time constant of a first-order actuator lag, s (0: none)",
    "mass_ratio": "plant mass / filter model mass",
    "l_ratio": "plant offset l / filter model l (unicycle, quadrotor)",
    "wheelbase_ratio": "plant axle distances / filter model's (bicycles)",
    "seed": "seed of the noise (integer >= 0)",
}

# (position, heading, velocity) indices of the state, per model
_INDICES: dict[str, tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]] = {
    "unicycle": ((0, 1), (2,), (3,)),
    "bicycle": ((0, 1), (2,), (3,)),
    "bicycle-exact": ((0, 1), (2,), (3,)),
    "bicycle-steer": ((0, 1), (2,), (3,)),
    "point2d": ((0, 1), (), (2, 3)),
    "point3d": ((0, 1, 2), (), (3, 4, 5)),
    "quadrotor": ((0, 1, 2), (8,), (3, 4, 5)),
}
# input components that are accelerations (scaled by 1 / mass_ratio on the ideal plant)
_ACCEL_INPUTS: dict[str, tuple[int, ...]] = {
    "unicycle": (0, 1),
    "bicycle": (0,),
    "bicycle-exact": (0,),
    "bicycle-steer": (0,),
    "point2d": (0, 1),
    "point3d": (0, 1, 2),
}


def state_indices(model: str) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
    """Indices of the (position, heading, velocity) coordinates of a model's state."""
    try:
        return _INDICES[model]
    except KeyError:
        raise C3BFInputError(f"realism: expected a model among {sorted(_INDICES)}, got {model!r}") from None


@dataclass(frozen=True)
class Realism:
    """Settings of the realism knobs (see the module docstring); the defaults are an ideal run.

    Attributes
    ----------
    position_noise, heading_noise, velocity_noise : float
        State noise sigmas (m, rad, m/s).
    obstacle_position_noise, obstacle_velocity_noise : float
        Obstacle estimation noise sigmas (m, m/s).
    obstacle_velocity : {"true", "difference"}
    latency : int
        Measurement-to-command delay, control periods.
    control_rate : float
        Hz; 0 keeps the scenario's.
    actuator_tau : float
        First-order actuator lag, s; 0 is none.
    mass_ratio, l_ratio, wheelbase_ratio : float
        Plant parameter over the filter model's (1: no mismatch).
    seed : int
    """

    position_noise: float = 0.0
    heading_noise: float = 0.0
    velocity_noise: float = 0.0
    obstacle_position_noise: float = 0.0
    obstacle_velocity_noise: float = 0.0
    obstacle_velocity: str = "true"
    latency: int = 0
    control_rate: float = 0.0
    actuator_tau: float = 0.0
    mass_ratio: float = 1.0
    l_ratio: float = 1.0
    wheelbase_ratio: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("position_noise", "heading_noise", "velocity_noise", "obstacle_position_noise",
                     "obstacle_velocity_noise", "control_rate", "actuator_tau"):
            object.__setattr__(self, name, checks.non_negative(getattr(self, name), f"realism {name}"))
        for name in ("mass_ratio", "l_ratio", "wheelbase_ratio"):
            object.__setattr__(self, name, checks.positive(getattr(self, name), f"realism {name}"))
        object.__setattr__(self, "latency", checks.integer_at_least(self.latency, 0, "realism latency"))
        object.__setattr__(self, "seed", checks.integer_at_least(self.seed, 0, "realism seed"))
        if self.obstacle_velocity not in ("true", "difference"):
            raise C3BFInputError(f"realism obstacle_velocity: expected 'true' or 'difference', "
                                 f"got {self.obstacle_velocity!r}")

    @property
    def is_null(self) -> bool:
        """True when no knob is set (the seed alone changes nothing)."""
        return replace(self, seed=0) == Realism()

    @property
    def senses(self) -> bool:
        """Whether the measurement differs from the truth (noise, estimation or latency)."""
        return bool(self.position_noise or self.heading_noise or self.velocity_noise
                    or self.obstacle_position_noise or self.obstacle_velocity_noise
                    or self.obstacle_velocity == "difference" or self.latency)

    def to_dict(self) -> dict[str, Any]:
        """The settings as a plain dict (what ``metrics.json`` records)."""
        return asdict(self)

    def changed(self) -> dict[str, Any]:
        """Only the knobs that differ from the defaults (the seed is listed when any does)."""
        base = Realism()
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name != "seed" and getattr(self, f.name) != getattr(base, f.name)}
        if out:
            out["seed"] = self.seed
        return out

    # --------------------------------------------------------- model mismatch
    def plant_model(self, model: Model, params: Mapping[str, Any] | None = None) -> Model:
        """The model the plant is built from: ``model`` itself, or a copy with mismatched parameters.

        ``params`` are the keyword parameters ``model`` was made with.
        """
        over: dict[str, float] = {}
        p = model.params
        if self.l_ratio != 1.0:
            if not hasattr(p, "l"):
                raise C3BFInputError(f"realism l_ratio: expected a model with an offset l (unicycle, quadrotor), "
                                     f"got {model.name!r}")
            over["l"] = float(p.l) * self.l_ratio
        if self.wheelbase_ratio != 1.0:
            if not (hasattr(p, "l_f") and hasattr(p, "l_r")):
                raise C3BFInputError(f"realism wheelbase_ratio: expected a bicycle model (axle distances l_f, l_r), "
                                     f"got {model.name!r}")
            over["l_f"] = float(p.l_f) * self.wheelbase_ratio
            over["l_r"] = float(p.l_r) * self.wheelbase_ratio
        if self.mass_ratio != 1.0 and hasattr(p, "mass"):
            over["mass"] = float(p.mass) * self.mass_ratio
        if not over:
            return model
        kw = dict(params or {})
        kw.update(over)
        return make_model(model.name, **kw)

    def plant_options(self, model: Model, plant: str, options: Mapping[str, Any]) -> dict:
        """The plant's options with the mass mismatch of a MuJoCo wheeled robot (``chassis_mass``)."""
        out = dict(options)
        if self.mass_ratio != 1.0 and not hasattr(model.params, "mass"):
            if plant == "mujoco":
                from c3bf.sim.plants.scenes import Car1_10, TurtleBot3Burger

                hw = TurtleBot3Burger if model.name == "unicycle" else Car1_10
                out["chassis_mass"] = float(out.get("chassis_mass", hw.chassis_mass)) * self.mass_ratio
            elif plant != "ideal":
                raise C3BFInputError(f"realism mass_ratio: expected the ideal or the mujoco plant for the "
                                     f"{model.name} model, got {plant!r}")
            elif model.name not in _ACCEL_INPUTS:
                raise C3BFInputError(f"realism mass_ratio: expected a model with a mass or acceleration inputs, "
                                     f"got {model.name!r}")
        return out

    def input_gain(self, model: Model, plant: str) -> np.ndarray | None:
        """Per-component factor of the applied input (mass mismatch on the ideal plant), ``None`` if all 1."""
        if self.mass_ratio == 1.0 or hasattr(model.params, "mass") or plant != "ideal":
            return None
        g = np.ones(model.m)
        g[list(_ACCEL_INPUTS.get(model.name, ()))] = 1.0 / self.mass_ratio
        return g


def make_realism(value: Realism | Mapping[str, Any] | None) -> Realism:
    """A :class:`Realism` from ``None`` (ideal), a mapping of :data:`REALISM_KEYS` or a :class:`Realism`."""
    if value is None:
        return Realism()
    if isinstance(value, Realism):
        return value
    if not isinstance(value, Mapping):
        raise C3BFInputError(f"realism: expected a Realism, a dict of {sorted(REALISM_KEYS)} or None, "
                             f"got {type(value).__name__}")
    unknown = sorted(set(value) - set(REALISM_KEYS))
    if unknown:
        raise C3BFInputError(f"realism: expected keys among {sorted(REALISM_KEYS)}, got {unknown}")
    return Realism(**dict(value))


class RealismRun:
    """The knobs of one robot during one run: its sensor, its actuator and its random stream.

    Parameters
    ----------
    realism : Realism
    model : Model
        The filter's model (the state layout of the measurement).
    plant : str
        The plant's name (for the mass mismatch of :meth:`Realism.input_gain`).
    agent : int
        The robot's index (its random stream is child ``agent`` of the seed).
    """

    def __init__(self, realism: Realism, model: Model, plant: str, agent: int = 0) -> None:
        self.cfg = realism
        self.model = model
        self.rng = np.random.default_rng(np.random.SeedSequence(realism.seed, spawn_key=(int(agent),)))
        ip, ih, iv = state_indices(model.name) if realism.senses else ((), (), ())
        self._idx = (list(ip), list(ih), list(iv))
        self._buffer: deque = deque(maxlen=realism.latency + 1)
        self._prev_centers: np.ndarray | None = None
        self._u_a: np.ndarray | None = None
        self._gain = realism.input_gain(model, plant)

    # ------------------------------------------------------------ measurement
    def measure(self, x: np.ndarray, obstacles: Sequence[Obstacle], period: float) -> tuple[np.ndarray,
                                                                                            list[Obstacle]]:
        """What the filter sees at this instant: ``(x_hat, obstacles_hat)`` (the inputs unchanged if ideal)."""
        cfg = self.cfg
        if not cfg.senses:
            return x, obstacles
        xh = np.array(x, dtype=float)
        ip, ih, iv = self._idx
        for sigma, idx in ((cfg.position_noise, ip), (cfg.heading_noise, ih), (cfg.velocity_noise, iv)):
            if sigma and idx:
                xh[idx] += self.rng.normal(0.0, sigma, len(idx))
        obs = list(obstacles)
        if obs and (cfg.obstacle_position_noise or cfg.obstacle_velocity_noise or cfg.obstacle_velocity == "difference"):
            obs = self._estimate(obs, period)
        self._buffer.append((xh, obs))
        return self._buffer[0]

    def _estimate(self, obs: list[Obstacle], period: float) -> list[Obstacle]:
        cfg = self.cfg
        c = np.array([ob.center for ob in obs], dtype=float)
        if cfg.obstacle_position_noise:
            c = c + self.rng.normal(0.0, cfg.obstacle_position_noise, c.shape)
        if cfg.obstacle_velocity == "difference":
            prev = self._prev_centers
            v = np.zeros_like(c) if prev is None or prev.shape != c.shape else (c - prev) / period
            self._prev_centers = c
        else:
            v = np.array([ob.velocity for ob in obs], dtype=float)
        if cfg.obstacle_velocity_noise:
            v = v + self.rng.normal(0.0, cfg.obstacle_velocity_noise, v.shape)
        return [ob.moved_to(ci, vi) for ob, ci, vi in zip(obs, c, v)]

    # --------------------------------------------------------------- actuator
    def actuate(self, u: np.ndarray, period: float) -> np.ndarray:
        """The input the plant holds over the coming period for the command ``u`` (``u`` itself if ideal)."""
        tau = self.cfg.actuator_tau
        if tau > 0.0:
            uc = np.asarray(u, dtype=float)
            ua = uc.copy() if self._u_a is None else self._u_a
            e = math.exp(-period / tau)
            applied = uc + (ua - uc) * (tau / period) * (1.0 - e)
            self._u_a = uc + (ua - uc) * e
            u = applied
        if self._gain is not None:
            u = np.asarray(u, dtype=float) * self._gain
        return u
