"""The Crazyflie adapter (c3bf.deploy.crazyflie) over cflib and the fake link (c3bf.deploy.crazyflie_fake).

The link tests run cflib's own code (connection set-up, TOC download, log blocks, commander) against
the fake Crazyflie behind cflib's driver boundary; they skip only when cflib is not installed.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from c3bf.deploy.crazyflie import (
    PWM_MAX,
    AlphaBetaFilter,
    CrazyflieAdapter,
    ThrustMap,
    attitude_from_log,
    check_uri,
    to_setpoint,
)
from c3bf.errors import C3BFInputError
from c3bf.geometry import Obstacle

try:
    import cflib  # noqa: F401

    HAVE_CFLIB = True
except ImportError:
    HAVE_CFLIB = False

needs_cflib = pytest.mark.skipif(not HAVE_CFLIB, reason="cflib is not installed (extra c3bf[crazyflie])")


# ---------------------------------------------------------------------------------------------- units
def test_thrust_map_uses_the_crazyflie_figures_of_the_notes():
    tm = ThrustMap()
    m, g, ttw = 0.027, 9.81, 2.25
    assert tm.full_thrust == pytest.approx(ttw * m * g)  # 0.596 N
    assert tm.to_pwm(m * g) == round(PWM_MAX / ttw) == 29127  # hover
    assert tm.to_pwm(0.0) == 0 and tm.to_pwm(-1.0) == 0 and tm.to_pwm(float("nan")) == 0
    assert tm.to_pwm(10.0) == PWM_MAX and tm.to_pwm(float("inf")) == PWM_MAX
    for pwm in (1, 1000, 29127, 40000, PWM_MAX):
        assert tm.to_pwm(tm.to_newton(pwm)) == pwm
    assert tm.to_newton(-5) == 0.0 and tm.to_newton(10 * PWM_MAX) == pytest.approx(tm.full_thrust)
    cal = ThrustMap.from_hover(40000, mass=m, g=g)
    assert cal.to_pwm(m * g) == 40000
    with pytest.raises(C3BFInputError, match="hover_pwm"):
        ThrustMap.from_hover(70000)
    with pytest.raises(C3BFInputError, match="full_thrust"):
        ThrustMap(0.0)


def test_setpoint_units_and_legacy_signs():
    roll, pitch, yawrate, pwm = to_setpoint(0.1, -0.2, 0.3, 0.027 * 9.81)
    assert roll == pytest.approx(math.degrees(0.1))
    assert pitch == pytest.approx(math.degrees(-0.2))  # cflib negates it for the firmware
    assert yawrate == pytest.approx(-math.degrees(0.3))  # legacy yaw-rate sign
    assert pwm == 29127
    # the logged legacy pitch is -theta
    assert attitude_from_log(10.0, 20.0, -30.0) == pytest.approx((math.radians(10), math.radians(-20), math.radians(-30)))


def test_alpha_beta_filter_tracks_a_constant_velocity_and_smooths_noise():
    v_true = np.array([0.5, -0.2, 0.1])
    f = AlphaBetaFilter(alpha=0.6)
    assert f.beta == pytest.approx(0.36 / 1.4)  # Benedict-Bordner
    for k in range(50):
        x, v = f.update(0.01 * k, np.array([1.0, 2.0, 3.0]) + v_true * 0.01 * k)
    assert v == pytest.approx(v_true, abs=1e-9) and x == pytest.approx([1.0, 2.0, 3.0] + v_true * 0.49, abs=1e-9)
    # noise: the filtered velocity scatters less than the finite difference of the fixes
    rng = np.random.default_rng(1)
    f = AlphaBetaFilter(alpha=0.4)
    fixes = [rng.normal(0.0, 1e-3, 3) for _ in range(400)]
    vs = [f.update(0.01 * k, z)[1] for k, z in enumerate(fixes)]
    fd = np.diff(np.array(fixes), axis=0) / 0.01
    assert np.std(np.array(vs[100:])) < 0.5 * np.std(fd)
    # a gap restarts; a fix that does not advance in time is ignored
    f.update(10.0, [5.0, 5.0, 5.0])
    x, v = f.update(10.0, [9.0, 9.0, 9.0])
    assert x == pytest.approx([5.0, 5.0, 5.0]) and v == pytest.approx([0.0, 0.0, 0.0])
    with pytest.raises(C3BFInputError, match="alpha"):
        AlphaBetaFilter(alpha=1.5)


@pytest.mark.parametrize("uri", ["radio://0/80/2M/E7E7E7E7E7", "radio://0/80/2M", "radio://0/80", "radio://1/125/250K/E7",
                                 "usb://0", "udp://127.0.0.1:19850", "fake://cf-1"])
def test_good_uris_pass(uri):
    assert check_uri(uri) == uri


@pytest.mark.parametrize("uri", ["", None, 7, "radio://0/126/2M", "radio://0/80/3M", "radio://0/80/2M/XYZ",
                                 "radio://x/80", "bluetooth://0", "usb://a", "fake://", "fake://a b"])
def test_bad_uris_raise(uri):
    with pytest.raises(C3BFInputError, match="uri"):
        check_uri(uri)
    with pytest.raises(C3BFInputError, match="uri"):
        CrazyflieAdapter(uri)


def test_adapter_options_are_validated():
    with pytest.raises(C3BFInputError, match="state_source"):
        CrazyflieAdapter("fake://x", state_source="gps")
    with pytest.raises(C3BFInputError, match="accel_bounds"):
        CrazyflieAdapter("fake://x", accel_bounds=((1, -1, -1), (1, 1, 1)))
    with pytest.raises(C3BFInputError, match="accel_bounds"):
        CrazyflieAdapter("fake://x", accel_bounds=(1, 2, 3))
    with pytest.raises(C3BFInputError, match="gain"):
        CrazyflieAdapter("fake://x", gains={"k_nope": 1.0})
    with pytest.raises(C3BFInputError, match="clock"):
        CrazyflieAdapter("fake://x", clock=object())
    with pytest.raises(C3BFInputError, match="log_period_ms"):
        CrazyflieAdapter("fake://x", log_period_ms=15)
    with pytest.raises(C3BFInputError, match="obstacles"):
        CrazyflieAdapter("fake://x", obstacles=[Obstacle([0.0, 0.0], radius=1.0)])
    with pytest.raises(C3BFInputError, match="feed_pose"):
        CrazyflieAdapter("fake://x", state_source="mocap").feed_pose([0.0, float("nan"), 0.0])


# ---------------------------------------------------------------------------------------------- link
@pytest.fixture
def fake():
    from c3bf.deploy.crazyflie_fake import FakeCrazyflie

    cf = FakeCrazyflie()
    yield cf
    cf.close()


@needs_cflib
def test_no_such_crazyflie_is_a_connection_error():
    from c3bf.deploy.crazyflie import CrazyflieConnectionError

    with pytest.raises(CrazyflieConnectionError, match="fake://nobody-here"):
        CrazyflieAdapter("fake://nobody-here", connect_timeout=5.0).connect()


@needs_cflib
def test_setpoint_packet_goes_through_cflib_with_its_sign_conventions(fake):
    from cflib.crtp.crtpstack import CRTPPort

    wire = []
    with CrazyflieAdapter(fake.uri) as ad:
        ad._cf.packet_sent.add_callback(lambda pk: wire.append(bytes(pk.data)) if pk.port == CRTPPort.COMMANDER else None)
        phi, theta, rate, T = 0.1, -0.2, 0.3, 0.3
        ad._cf.commander.send_setpoint(*to_setpoint(phi, theta, rate, T, fake.thrust_map))
        sp = fake.last_setpoint
        assert ad._cf.param.get_value("stabilizer.estimator", timeout=10) == "2"  # cflib's parameter download
    roll_w, pitch_w, yaw_w, thrust_w = struct.unpack("<fffH", wire[0][:14])
    assert pitch_w == pytest.approx(-math.degrees(theta), rel=1e-6)  # cflib puts -pitch on the wire
    assert (sp["roll_rad"], sp["pitch_rad"], sp["yaw_rate_rad_s"]) == pytest.approx((phi, theta, rate), rel=1e-6)
    assert fake.thrust_map.to_newton(sp["pwm"]) == pytest.approx(T, abs=1e-5)
    assert fake.counts["setpoints_ignored"] == 1  # the thrust lock: no zero-thrust setpoint came first


@needs_cflib
def test_logged_state_arrives_in_the_models_conventions():
    from c3bf.deploy.crazyflie_fake import FakeCrazyflie

    x0 = np.array([0.3, -0.2, 1.0, 0.0, 0.0, 0.0, 0.1, -0.15, 0.4, 0.0, 0.0, 0.0])
    with FakeCrazyflie(x0) as fake, CrazyflieAdapter(fake.uri) as ad:
        s = ad.state()
        x = fake.state()
    assert s.attitude == pytest.approx(x[6:9], abs=1e-6)  # legacy pitch undone
    assert s.position == pytest.approx(x[0:3], abs=0.02) and s.velocity == pytest.approx(x[3:6], abs=0.3)


@needs_cflib
def test_positive_pitch_setpoint_accelerates_towards_plus_x(fake):
    with CrazyflieAdapter(fake.uri) as ad:
        cf = ad._cf
        cf.commander.send_setpoint(0, 0, 0, 0)
        for k in range(25):  # 0.5 s at 50 Hz: hover thrust, 5 degrees of pitch
            cf.commander.send_setpoint(*to_setpoint(0.0, math.radians(5.0), 0.0, 1.3 * 0.027 * 9.81))
            ad.clock.sleep_until(fake.time + 0.02)
    x = fake.state()
    assert x[3] > 0.05 and x[7] > 0.0 and abs(x[4]) < 1e-6


@needs_cflib
def test_end_to_end_over_the_fake_link_lands_without_collision():
    from c3bf.deploy.crazyflie_demo import run_fake_demo

    m = run_fake_demo()
    assert m["landed"] and m["reached_goal"] and not m["collided"] and m["stopped"] is None, m
    assert m["min_clearance"] > 0.0
    assert m["filter_modified_steps"] > 0  # the sphere was in the way
    assert m["setpoints_sent"] >= 0.95 * 50.0 * (m["flight_time_s"] - 0.2)  # 50 Hz over the whole flight
    assert m["link_packets"] > m["setpoints_sent"]  # log data came back
    assert m["link_quality"] == 100.0  # the driver's link statistics reached cflib's link_quality_updated
    assert m["touchdown_speed"] < 0.2
    # the same mission unfiltered hits the sphere: the scenario is a real threat
    bare = run_fake_demo(use_filter=False)
    assert bare["collided"] and bare["min_clearance"] < 0.0


@needs_cflib
def test_stale_pose_sends_the_stop_setpoint(fake):
    from c3bf.deploy.crazyflie import EmergencyStop

    ad = CrazyflieAdapter(fake.uri, state_source="mocap", max_age=0.1)
    remove = fake.every(0.01, lambda t, x: ad.feed_pose(x[0:3], t))
    with ad:
        assert ad.take_off(0.5)
        assert fake.motors_on
        remove()  # the motion-capture system goes quiet
        t_quiet = fake.time
        with pytest.raises(EmergencyStop, match="stale state: position"):
            ad.hover(3.0)
        assert fake.time - t_quiet <= 0.1 + 0.02 + 1e-9  # within max_age plus one period
        assert fake.counts["stop_setpoints"] == 1 and ad.stop_setpoints_sent == 1
        assert not fake.motors_on
        with pytest.raises(EmergencyStop, match="stopped earlier"):
            ad.fly_to([1.0, 0.0, 0.5])


@needs_cflib
def test_link_loss_stops_and_the_watchdog_cuts_the_motors(fake):
    from c3bf.deploy.crazyflie import EmergencyStop

    with CrazyflieAdapter(fake.uri, max_age=0.1) as ad:
        assert ad.take_off(0.5)
        fake.fail_link()
        with pytest.raises(EmergencyStop, match="stale state"):
            ad.hover(3.0)
        assert fake.counts["stop_setpoints"] == 0 and fake.counts["packets_lost"] > 0  # the stop got lost too
        assert fake.motors_on
        fake.advance_to(fake.time + 2.1)  # the firmware's commander watchdog: motors off after 2 s
        assert not fake.motors_on


@needs_cflib
def test_connection_lost_callback_stops(fake):
    from c3bf.deploy.crazyflie import EmergencyStop

    with CrazyflieAdapter(fake.uri, max_age=1.0) as ad:  # stale only after 1 s: cflib reports the loss first
        assert ad.take_off(0.5)
        fake.fail_link(report_after=0.2)
        with pytest.raises(EmergencyStop, match="link lost: Too many packets lost"):
            ad.hover(3.0)
        assert not ad.connected


@needs_cflib
def test_an_exception_in_the_loop_stops_the_motors(fake):
    from c3bf.deploy.crazyflie import EmergencyStop

    def perception(t):
        if t > 1.0:
            raise RuntimeError("perception died")
        return []

    with CrazyflieAdapter(fake.uri, perception) as ad:
        with pytest.raises(RuntimeError, match="perception died"):
            ad.take_off(0.5)
        assert ad.stop_reason.startswith("exception: RuntimeError")
        assert fake.counts["stop_setpoints"] == 1 and not fake.motors_on
        with pytest.raises(EmergencyStop):
            ad.hover(1.0)


@needs_cflib
def test_cli_crazyflie_demo_mocap_json(capsys):
    from c3bf.cli import main

    assert main(["crazyflie-demo", "--fake-link", "--state", "mocap", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["landed"] and not m["collided"] and m["state_source"] == "mocap"
    assert m["setpoints_sent"] > 0 and m["link_packets"] > 0


def test_cli_crazyflie_demo_needs_the_fake_link(capsys):
    from c3bf.cli import main

    assert main(["crazyflie-demo"]) == 2
    assert "--fake-link" in capsys.readouterr().err


def test_importing_the_adapter_and_the_cli_does_not_import_cflib():
    import subprocess
    import sys

    code = (
        "import sys, c3bf.deploy, c3bf.deploy.crazyflie, c3bf.deploy.crazyflie_demo;"
        "from c3bf.cli import build_parser; build_parser();"
        "assert not [m for m in sys.modules if m == 'cflib' or m.startswith('cflib.')], 'cflib imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@needs_cflib
def test_wall_clock_flight_with_the_fake_in_real_time(fake):
    from c3bf.deploy.crazyflie import WallClock

    fake.start_realtime()
    with CrazyflieAdapter(fake.uri, clock=WallClock(), max_age=0.5) as ad:  # lenient: the test machine is shared
        assert ad.take_off(0.3, speed=0.5, tolerance=0.08)
        assert fake.state()[2] > 0.2
        assert ad.land()
    fake.stop_realtime()
    fake.advance_to(fake.time + 0.3)
    assert fake.landed() and fake.counts["setpoints"] >= ad.setpoints_sent > 0
