"""Deployment on robots: the filter between a planner and a real robot.

* :mod:`c3bf.deploy.ros_core`: the ROS-free logic of the ROS 2 node (configuration, message numbers to
  states and obstacles, the velocity integration, staleness and the stop rules), importable and testable
  without ROS;
* :mod:`c3bf.deploy.ros`: the ``rclpy`` node (extra ``ros``), ``c3bf ros --config FILE.toml`` and
  ``python -m c3bf.deploy.ros``;
* :mod:`c3bf.deploy.ros_sim` and :mod:`c3bf.deploy.ros_demo`: the simulated TurtleBot graph on loopback
  (``c3bf ros-demo``);
* :mod:`c3bf.deploy.crazyflie`: a Crazyflie over cflib (extra ``crazyflie``), with
  :mod:`c3bf.deploy.crazyflie_fake`, a fake Crazyflie at cflib's link boundary (``c3bf crazyflie-demo``).

This package imports neither ``rclpy`` nor ``cflib``: each adapter imports its middleware only in its own
module, so ``import c3bf.deploy`` works without the optional extras (docs/deploy.md).
"""

__all__: list[str] = []
