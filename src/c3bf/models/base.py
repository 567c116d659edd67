"""Control-affine vehicle models and the kinematics of their reference point.

Every model is written as

.. math:: \\dot x = f(x) + g(x) u ,

in SI units.  Besides ``f`` and ``g`` a model exposes the *reference point*
``p_v`` of the vehicle (the point the collision cone is measured from) and the
velocity ``v_v`` used to build the relative velocity.  Barriers only ever see
these, through :class:`PointKinematics`:

.. math::

    \\dot p_v = v_v + B_p(x) u, \\qquad \\dot v_v = a_0(x) + B_v(x) u .

``B_p`` is zero for every model except the small-slip bicycle, whose heading
velocity ``v (cos th, sin th)`` is not the true velocity of its centre of mass
(notes, section 3).  Models know nothing of barriers; barriers know nothing
of a model's state layout.

Batch axes
----------
``f``, ``g``, ``dynamics`` and ``point`` take a state of shape ``(n,)`` or
``(..., n)`` (any number of leading batch axes) and return arrays with the same
leading axes: ``f`` (..., n), ``g`` (..., n, m), ``dynamics`` (..., n) for an
input (..., m) (batch axes broadcast), ``point`` arrays (..., d) and (..., d, m).
A single state is computed with :mod:`math` on Python floats, a batch with the
same expressions in numpy; row ``i`` of a batch equals the single-state value
of row ``i`` (to the last bit where :mod:`math` and numpy agree).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

from c3bf._checks import Registry, finite_vector, number, real_array
from c3bf._math import FloatOrArray, columns, matvec, norm_last
from c3bf.errors import C3BFInputError

__all__ = [
    "Model",
    "PointKinematics",
    "register_model",
    "make_model",
    "available_models",
    "as_vector",
    "LIMIT_GAIN",
    "LimitRows",
]

#: default gain ``k`` of the limit barriers ``h_dot + k h >= 0`` (1/s); with a zero-order hold of period
#: ``dt`` a limit on an integrator state holds exactly at the samples when ``k dt <= 1`` (docs/validity.md)
LIMIT_GAIN = 10.0


@dataclass(frozen=True, slots=True)
class PointKinematics:
    """Kinematics of the vehicle reference point at one state or a batch of states.

    For a state of shape ``(..., n)`` every array carries the same leading
    batch axes ``...`` (none for a single state).  Unpacking gives the five
    fields in order: ``p, v, a0, Bv, Bp = model.point(x)``.

    Attributes
    ----------
    position : ndarray, shape (..., d)
        ``p_v``, position of the reference point, m.
    velocity : ndarray, shape (..., d)
        ``v_v``, velocity entering the relative velocity ``v = c_dot - v_v``, m/s.
    accel_drift : ndarray, shape (..., d)
        ``a_0(x)``, input-free part of ``dv_v/dt``, m/s^2.
    accel_input : ndarray, shape (..., d, m)
        ``B_v(x)``, input matrix of ``dv_v/dt``.
    vel_input : ndarray, shape (..., d, m) or None
        ``B_p(x)``, input matrix of ``dp_v/dt - v_v``; ``None`` when it is zero.
    """

    position: np.ndarray
    velocity: np.ndarray
    accel_drift: np.ndarray
    accel_input: np.ndarray
    vel_input: np.ndarray | None = None

    def __iter__(self):
        """``(position, velocity, accel_drift, accel_input, vel_input)``, for unpacking."""
        return iter((self.position, self.velocity, self.accel_drift, self.accel_input, self.vel_input))


# -- helpers for writing a model's expressions once, for one state or a batch --------------------


def unpack_state(x: Any, size: int, what: str) -> tuple[np.ndarray, tuple[int, ...], list]:
    """Split ``x`` of shape ``(size,)`` or ``(..., size)`` into its components.

    Returns ``(array, batch_shape, columns)``: ``columns[i]`` is ``x[..., i]``,
    a Python float for a single state (so that the model's expressions run on
    floats with :mod:`math`) and an ndarray of shape ``batch_shape`` otherwise.

    Raises
    ------
    C3BFInputError
        If the last axis is not ``size`` long (``what`` names the argument).
    """
    arr = real_array(x, what, expected=f"a numeric array of shape ({size},) or (..., {size})")
    if arr.ndim == 0 or arr.shape[-1] != size:
        raise C3BFInputError(f"{what}: expected shape ({size},) or (..., {size}), got shape {arr.shape}")
    return arr, arr.shape[:-1], columns(arr)


def as_vector(value: Any, size: int, what: str) -> np.ndarray:
    """Convert ``value`` to a finite float vector of length ``size`` or raise.

    Bools, strings and complex numbers are refused, not coerced
    (:func:`c3bf._checks.real_array`).

    Raises
    ------
    C3BFInputError
        (a ``ValueError``) naming ``what``, the expected shape and what arrived.
    """
    arr = real_array(value, what, expected=f"a numeric array of shape ({size},)")
    if arr.shape != (size,):
        raise C3BFInputError(f"{what}: expected shape ({size},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise C3BFInputError(f"{what}: expected finite values, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, slots=True)
class LimitRows:
    """State-limit CBF rows ``A u >= b`` of a model at one state or a batch of states.

    Each row is ``L_g h_l u >= -(L_f h_l + k h_l)`` for a limit barrier ``h_l``
    (``h_l >= 0`` inside the limit).  Unpacking gives ``A, b, names``.

    Attributes
    ----------
    A : ndarray, shape (..., L, m)
    b : ndarray, shape (..., L)
    names : tuple of str
        One name per row (``"v_max"``, ``"v_rev"``, ...), the same for every batch row.
    """

    A: np.ndarray
    b: np.ndarray
    names: tuple[str, ...]

    def __iter__(self):
        """``(A, b, names)``, for unpacking."""
        return iter((self.A, self.b, self.names))


class Model:
    """Base class of the control-affine models.

    Subclasses set the class attributes and implement :meth:`f`, :meth:`g`
    and :meth:`point`.  ``params`` is a frozen dataclass of physical
    parameters.

    Attributes
    ----------
    name : str
        Registry name.
    n, m : int
        State and input dimension.
    dim : int
        Workspace dimension (2 or 3).
    state_names, input_names : tuple of str
    u_min, u_max : ndarray, shape (m,)
        Default (finite) input bounds.
    default_radius : float
        Radius of the disc/sphere that encloses the vehicle around its
        reference point, m (the paper's ``w/2``).
    """

    name: ClassVar[str] = ""
    n: ClassVar[int] = 0
    m: ClassVar[int] = 0
    dim: ClassVar[int] = 2
    state_names: ClassVar[tuple[str, ...]] = ()
    input_names: ClassVar[tuple[str, ...]] = ()
    Params: ClassVar[type] = object
    #: True when the input enters dp_v/dt (B_p != 0): the paper's bicycle.
    input_in_velocity: ClassVar[bool] = False
    #: index of the state whose magnitude is the speed the speed limits bound (the unicycle's and the
    #: bicycles' ``v``); None: that speed is ``|v_v|`` (:meth:`speed`)
    speed_state: ClassVar[int | None] = None

    def __init__(self, params: Any = None, **overrides: Any) -> None:
        if params is None:
            names = {f.name for f in fields(self.Params)}
            unknown = sorted(set(overrides) - names)
            if unknown:
                raise C3BFInputError(
                    f"{self.name}: unknown parameter(s) {unknown}; expected some of {sorted(names)}"
                )
            try:
                params = self.Params(**overrides)
            except (TypeError, ValueError) as exc:
                raise C3BFInputError(f"{self.name}: {exc}") from None
        elif overrides:
            raise TypeError("give either a params dataclass or keyword overrides, not both")
        self.params = params
        self._validate_params()
        self.u_min, self.u_max = self._default_bounds()
        self.u_min = np.asarray(self.u_min, dtype=float)
        self.u_max = np.asarray(self.u_max, dtype=float)

    # -- to implement -----------------------------------------------------
    def _validate_params(self) -> None:
        """Every parameter whose default is a number must be a finite real number (not a bool or a
        string); one whose default is a tuple of numbers, as many finite numbers.  Subclasses add
        their ranges."""
        for fld in fields(self.params):
            val = getattr(self.params, fld.name)
            default = fld.default
            if isinstance(default, (int, float)) and not isinstance(default, bool):
                number(val, f"{self.name} parameter {fld.name}")
            elif isinstance(default, tuple) and default and all(
                isinstance(e, (int, float)) and not isinstance(e, bool) for e in default
            ):
                finite_vector(val, f"{self.name} parameter {fld.name}", len(default))

    def _default_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def f(self, x: np.ndarray) -> np.ndarray:
        """Drift ``f(x)`` for ``x`` (..., n); shape (..., n)."""
        raise NotImplementedError

    def g(self, x: np.ndarray) -> np.ndarray:
        """Input matrix ``g(x)`` for ``x`` (..., n); shape (..., n, m)."""
        raise NotImplementedError

    def point(self, x: np.ndarray) -> PointKinematics:
        """Reference-point kinematics at ``x`` (..., n) (see module docstring)."""
        raise NotImplementedError

    def _integrator_input(self, x: np.ndarray) -> np.ndarray:
        """``g = [0; I_m]`` for ``x`` (..., n), shape (..., n, m): input ``i`` is the rate of state
        ``n - m + i`` (the models whose last ``m`` states integrate the inputs)."""
        _, shape, _ = unpack_state(x, self.n, f"{self.name} state x")
        G = np.zeros(shape + (self.n, self.m))
        G[..., self.n - self.m:, :] = np.eye(self.m)
        return G

    def _point_lists(self, x: list) -> tuple:
        """:meth:`point` as plain Python floats, for the filter's fast path.

        ``x`` is a list of ``n`` floats; returns ``(position, velocity,
        accel_drift, B_v columns, B_p columns or None)`` where ``position``,
        ``velocity``, ``accel_drift`` are lists of ``d`` floats and the input
        matrices are given column by column (``m`` lists of ``d`` floats).
        Concrete models override this with hand-written float code computing
        exactly what :meth:`point` computes; this generic version converts
        :meth:`point`'s arrays.
        """
        pk = self.point(np.array(x, dtype=float))
        bp = None if pk.vel_input is None else pk.vel_input.T.tolist()
        return pk.position.tolist(), pk.velocity.tolist(), pk.accel_drift.tolist(), pk.accel_input.T.tolist(), bp

    # -- speed and state limits (issue 9 item 1) ----------------------------
    def limit_defaults(self) -> dict[str, float]:
        """The limit values of this model (from its parameters) and the limit gain ``"gain"`` (1/s).

        The base model has no limits (empty dict); a subclass lists its limits
        here and builds their rows in :meth:`limit_rows`.
        """
        return {}

    def limit_values(self, overrides: Any = None) -> dict[str, float]:
        """:meth:`limit_defaults` with ``overrides`` (a dict of name -> value > 0) applied.

        Raises
        ------
        C3BFInputError
            An unknown limit name or a value that is not a finite number (``v_min`` may be any finite
            number below ``v_max``; the others must be > 0).
        """
        values = self.limit_defaults()
        if overrides is None:
            return values
        if not isinstance(overrides, dict):
            raise C3BFInputError(f"{self.name} limits: expected a dict of limit values, got {type(overrides).__name__}")
        unknown = sorted(set(overrides) - set(values))
        if unknown:
            raise C3BFInputError(f"{self.name} limits: unknown limit(s) {unknown}; expected some of {sorted(values)}")
        for key, val in overrides.items():
            try:
                num = float(val)
            except (TypeError, ValueError):
                raise C3BFInputError(f"{self.name} limits {key}: expected a number, got {val!r}") from None
            if not math.isfinite(num) or (key != "v_min" and num <= 0):
                raise C3BFInputError(f"{self.name} limits {key}: expected a finite number > 0, got {val!r}")
            values[key] = num
        if "v_min" in values and values["v_min"] >= values["v_max"]:
            raise C3BFInputError(
                f"{self.name} limits: expected v_min < v_max, got v_min={values['v_min']} v_max={values['v_max']}"
            )
        return values

    def limit_rows(self, x: np.ndarray, values: dict[str, float] | None = None) -> LimitRows:
        """The limit-CBF rows ``A u >= b`` at ``x`` (..., n) for the limit ``values``.

        ``values`` is a dict from :meth:`limit_values` (None: the defaults).
        The base model has no limits: ``A`` (..., 0, m), ``b`` (..., 0).
        """
        _, shape, _ = unpack_state(x, self.n, f"{self.name} state x")
        return LimitRows(np.zeros(shape + (0, self.m)), np.zeros(shape + (0,)), ())

    def speed(self, x: np.ndarray) -> FloatOrArray:
        """The speed the speed limit bounds, m/s, for ``x`` (..., n): ``|x_i|`` for ``i =``
        :attr:`speed_state` when the model names one, else ``|v_v|``."""
        if self.speed_state is not None:
            _, _, cols = unpack_state(x, self.n, f"{self.name} state x")
            return abs(cols[self.speed_state])
        return norm_last(self.point(x).velocity)

    def speed_limit(self, values: dict[str, float] | None = None) -> float:
        """The largest speed the limits allow (``max(v_max, v_rev, -v_min)``), m/s; ``inf`` without limits."""
        values = self.limit_defaults() if values is None else values
        if "v_max" not in values:
            return math.inf
        return max(values["v_max"], values.get("v_rev", 0.0), -values.get("v_min", 0.0))

    # -- sampled-data margin (issue 9 item 4) -------------------------------
    def hold_bounds(self, u_min: Any = None, u_max: Any = None,
                    values: dict[str, float] | None = None) -> tuple[float, float]:
        """Bounds ``(w, a)`` on the reference point's motion away from a straight line over a hold.

        ``w >= |dp_v/dt - v_v|`` (the input part ``B_p u`` of the point's true velocity; zero unless
        the barrier velocity is not the point's velocity, as for the paper's bicycle) and
        ``a >= |dv_v/dt| = |a_0(x) + B_v(x) u|``, for every input in the box ``[u_min, u_max]``
        (default: the model's) and every state the limit ``values`` (default: the model's
        :meth:`limit_defaults`) allow.  Then over a zero-order hold of length ``T`` the point's
        displacement differs from ``v_v(t_k) t`` by at most ``w t + a t^2 / 2``
        (:func:`c3bf.filter.config.sampled_margin`).

        The base model knows no bound: ``(inf, inf)``.

        Returns
        -------
        (float, float)
            ``w`` in m/s and ``a`` in m/s^2 (``inf`` when unbounded, e.g. an infinite input bound).
        """
        return math.inf, math.inf

    def _box_abs(self, u_min: Any, u_max: Any) -> np.ndarray:
        """``max(|u_min_i|, |u_max_i|)`` per input (the model's bounds by default; ``inf`` allowed)."""
        lo = self.u_min if u_min is None else np.broadcast_to(np.asarray(u_min, dtype=float), (self.m,))
        hi = self.u_max if u_max is None else np.broadcast_to(np.asarray(u_max, dtype=float), (self.m,))
        return np.maximum(np.abs(lo), np.abs(hi))

    # -- shared -------------------------------------------------------------
    @property
    def default_radius(self) -> float:
        return float(self.params.radius)

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``x_dot = f(x) + g(x) u`` (the plant, unless :meth:`plant` says otherwise).

        ``x`` (..., n) and ``u`` (..., m) with broadcasting batch axes; returns (..., n).
        """
        U, _, _ = unpack_state(u, self.m, f"{self.name} input u")
        return self.f(x) + matvec(self.g(x), U)

    def plant(self) -> "Model":
        """The model used to *simulate* this vehicle (itself, except the bicycle)."""
        return self

    def position(self, x: np.ndarray) -> np.ndarray:
        """Reference point ``p_v`` (m)."""
        return self.point(x).position

    def point_velocity(self, x: np.ndarray) -> np.ndarray:
        """``v_v``, the velocity the relative velocity is built from (m/s)."""
        return self.point(x).velocity

    def check_state(self, x: Any, what: str = "state x") -> np.ndarray:
        """Validate a state vector: shape (n,), finite."""
        return as_vector(x, self.n, f"{self.name} {what} {list(self.state_names)}")

    def check_states(self, x: Any, what: str = "states x") -> np.ndarray:
        """Validate a state or a batch of states: shape (n,) or (..., n), finite."""
        arr, _, _ = unpack_state(x, self.n, f"{self.name} {what} {list(self.state_names)}")
        if not np.all(np.isfinite(arr)):
            raise C3BFInputError(f"{self.name} {what}: expected finite values, got non-finite entries")
        return arr

    def check_input(self, u: Any, what: str = "input u") -> np.ndarray:
        """Validate an input vector: shape (m,), finite."""
        return as_vector(u, self.m, f"{self.name} {what} {list(self.input_names)}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"


def interval_rows(
    items: list, m: int, shape: tuple[int, ...], gain: float
) -> tuple[np.ndarray, np.ndarray]:
    """Limit rows for states that integrate one input each, ``s_dot = u_i``, kept in ``[lo, hi]``.

    ``items`` lists ``(s, i, lo, hi)``; each gives the two barriers
    ``h = hi - s`` and ``h = s - lo`` (relative degree one), whose CBF
    conditions ``h_dot + k h >= 0`` are the rows

    .. math:: -u_i \\ge -k (hi - s), \\qquad u_i \\ge -k (s - lo).

    Returns ``A`` (..., 2 len(items), m) and ``b`` (..., 2 len(items)).
    """
    L = 2 * len(items)
    A = np.zeros(shape + (L, m))
    b = np.empty(shape + (L,))
    for j, (s, i, lo, hi) in enumerate(items):
        A[..., 2 * j, i] = -1.0
        A[..., 2 * j + 1, i] = 1.0
        b[..., 2 * j] = -gain * (hi - s)
        b[..., 2 * j + 1] = -gain * (s - lo)
    return A, b


_MODELS: Registry = Registry("model")
#: class decorator adding a model to the registry used by :func:`make_model`
register_model = _MODELS.register
#: the sorted names accepted by :func:`make_model`
available_models = _MODELS.names


def make_model(name: str, **params: Any) -> Model:
    """Build a model by name with parameter overrides.

    Parameters
    ----------
    name : {"unicycle", "bicycle", "quadrotor", "point2d", "point3d", ...}
    **params
        Fields of the model's parameter dataclass.
    """
    cls = _MODELS.get(name)
    return cls(**params)
