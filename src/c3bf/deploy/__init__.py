"""Deployment on robots: adapters between the safety filter and a robot's link.

* :mod:`c3bf.deploy.crazyflie`: a Crazyflie over cflib (extra ``crazyflie``), with
  :mod:`c3bf.deploy.crazyflie_fake`, a fake Crazyflie at cflib's link boundary.

Importing this package imports no robot library: each adapter imports its own when used.
"""
