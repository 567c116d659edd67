"""``c3bf crazyflie-demo --fake-link``: take-off, a sphere crossing the path, land, over cflib and a fake link.

The mission (all through :class:`c3bf.deploy.crazyflie.CrazyflieAdapter` and cflib, against a
:class:`c3bf.deploy.crazyflie_fake.FakeCrazyflie` on the ideal quadrotor plant):

1. connect to ``fake://c3bf-demo-N``; take off from the floor at the origin to ``height`` (1 m);
2. hover 1 s; fly to ``(distance, 0, height)`` at ``speed`` (4 m at 0.6 m/s) while a sphere of
   radius 0.2 m crosses the path at 0.25 m/s, timed to be on the line when the Crazyflie
   would reach ``x = distance / 2`` without the filter;
3. land.

The metrics come from the fake's true state (``collided``, ``min_clearance``: the distance between
the sphere and the Crazyflie's enclosing sphere of radius 0.07 m, m; ``landed``: on the floor with
the motors off and a touchdown slower than 0.5 m/s) and from the adapter (``setpoints_sent``,
``link_packets``: CRTP packets cflib sent and received, ...).
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import numpy as np

from c3bf._checks import positive
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle

__all__ = ["run_fake_demo", "add_cli_parser", "cli_main"]

_COUNTER = itertools.count()


def run_fake_demo(
    *,
    state_source: str = "estimator",
    rate: float = 50.0,
    use_filter: bool = True,
    height: float = 1.0,
    distance: float = 4.0,
    speed: float = 0.6,
    obstacle_speed: float = 0.25,
    margin: float = 0.05,
) -> dict[str, Any]:
    """Fly the demo mission over the fake link and return its metrics (strict-JSON values).

    Parameters
    ----------
    state_source : {"estimator", "mocap"}
        ``"mocap"`` feeds the fake's true position at 100 Hz through :meth:`CrazyflieAdapter.feed_pose`.
    rate : float
        Setpoint rate, Hz.
    use_filter : bool
        False flies the same mission without the safety filter.
    height, distance, speed, obstacle_speed, margin : float
        m, m, m/s, m/s, m.
    """
    from c3bf.deploy.crazyflie import CrazyflieAdapter, EmergencyStop
    from c3bf.deploy.crazyflie_fake import FakeCrazyflie

    height = positive(height, "crazyflie-demo height", unit="m")
    distance = positive(distance, "crazyflie-demo distance", unit="m")
    speed = positive(speed, "crazyflie-demo speed", unit="m/s")
    obstacle_speed = positive(obstacle_speed, "crazyflie-demo obstacle_speed", unit="m/s")
    wall0 = time.perf_counter()
    fake = FakeCrazyflie(name=f"c3bf-demo-{next(_COUNTER)}")
    obstacles: list[Obstacle] = []
    adapter = CrazyflieAdapter(fake.uri, lambda t: [ob.at(t) for ob in obstacles], state_source=state_source,
                               rate=rate, use_filter=use_filter, margin=margin)
    phases: dict[str, Any] = {}
    stopped = None
    try:
        if state_source == "mocap":
            fake.every(0.01, lambda t, x: adapter.feed_pose(x[0:3], t))
        with adapter:
            phases["take_off"] = adapter.take_off(height, speed=0.4)
            adapter.hover(1.0)
            # the sphere: on the line at x = distance/2 when an unfiltered flight would get there
            t_c = fake.time
            radius = 0.2
            t_meet = t_c + 0.5 * distance / speed + 1.0 / 2.5  # cruise time plus the velocity loop's lag 1/k_v
            center = np.array([0.5 * distance, -obstacle_speed * (t_meet - t_c), height])
            velocity = np.array([0.0, obstacle_speed, 0.0])
            ball = Obstacle(center - velocity * t_c, velocity=velocity, radius=radius, name="ball")
            obstacles.append(ball)
            fake.obstacles.append(ball)
            phases["reached_goal"] = adapter.fly_to([distance, 0.0, height], speed=speed, tolerance=0.1)
            phases["landed_command"] = adapter.land()
            fake.advance_to(fake.time + 0.5)  # settle on the floor
    except EmergencyStop as exc:
        stopped = exc.reason
    finally:
        fake.close()
    m = adapter.metrics()
    x = fake.state()
    mc = fake.min_clearance
    return {
        "collided": bool(fake.collided),
        "min_clearance": round(mc, 4) if math.isfinite(mc) else None,
        "landed": bool(fake.landed()) and stopped is None,
        "reached_goal": bool(phases.get("reached_goal", False)),
        "setpoints_sent": m["setpoints_sent"],
        "link_packets": m["link_packets"],
        "stop_setpoints_sent": m["stop_setpoints_sent"],
        "link_quality": m["link_quality"],
        "filter": use_filter,
        "filter_modified_steps": m["filter_modified_steps"],
        "infeasible_steps": m["infeasible_steps"],
        "state_source": state_source,
        "rate_hz": rate,
        "flight_time_s": round(fake.time, 3),
        "final_position": [round(float(v), 3) for v in x[0:3]],
        "touchdown_speed": round(fake.touchdown_speed, 3),
        "stopped": stopped,
        "wall_time_s": round(time.perf_counter() - wall0, 2),
    }


# ---------------------------------------------------------------------------------------------- CLI
def add_cli_parser(sub: Any) -> None:
    """Register ``c3bf crazyflie-demo`` on the ``c3bf`` sub-parsers (choices from :data:`STATE_SOURCES`)."""
    from c3bf.deploy.crazyflie import STATE_SOURCES

    s = sub.add_parser("crazyflie-demo",
                       help="fly take-off, a crossing sphere and a landing through cflib (--fake-link: no radio)")
    s.add_argument("--fake-link", action="store_true",
                   help="fly a simulated Crazyflie behind cflib's link layer (required: no radio flight from the CLI)")
    s.add_argument("--state", choices=STATE_SOURCES, default="estimator",
                   help="position/velocity from the Crazyflie's estimator (cflib logging) or from motion capture")
    s.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz (default 50)")
    s.add_argument("--no-filter", action="store_true", help="fly the reference unfiltered (shows the collision)")
    s.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    s.set_defaults(func=cli_main)


def cli_main(args: Any) -> int:
    """Run ``c3bf crazyflie-demo``; 0 when landed without collision, 1 otherwise, 2 on bad input."""
    import sys

    from c3bf import _io
    from c3bf.deploy.crazyflie import CrazyflieConnectionError

    if not args.fake_link:
        raise C3BFInputError("crazyflie-demo: expected --fake-link (a real Crazyflie flies from Python: "
                             "c3bf.deploy.crazyflie.CrazyflieAdapter, see docs/deploy.md)")
    if not (math.isfinite(args.rate) and 0.0 < args.rate <= 500.0):
        raise C3BFInputError(f"crazyflie-demo --rate: expected a rate in (0, 500] Hz, got {args.rate}")
    try:
        metrics = run_fake_demo(state_source=args.state, rate=args.rate, use_filter=not args.no_filter)
    except CrazyflieConnectionError as exc:
        print(f"c3bf: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(_io.dumps_strict(metrics))
    else:
        for key, value in metrics.items():
            print(f"{key:>22}: {value}")
    return 0 if metrics["landed"] and not metrics["collided"] else 1
