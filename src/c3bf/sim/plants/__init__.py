"""Plants: what the filter's commands act on (the ideal RK4 plant, MuJoCo and PyBullet robots).

* :class:`Plant`: ``reset(x0, obstacles)``, ``step(u, period)``, ``state()``,
  ``contacts()``, ``time`` (see :mod:`c3bf.sim.plants.base`);
* :class:`IdealPlant` (``"ideal"``): the model's own plant dynamics with RK4
  under a zero-order hold, as :func:`c3bf.sim.simulate` always did;
* ``"mujoco"`` (:class:`c3bf.sim.plants.mujoco.MujocoPlant`, optional extra
  ``physics``): a TurtleBot3 Burger for the unicycle, a 1/10 car for the
  bicycle models, a Crazyflie 2.x for the quadrotor, a puck for the point
  masses, imported only when asked for;
* ``"pybullet"`` (:class:`c3bf.sim.plants.pybullet.PybulletPlant`, optional
  extra ``pybullet``): the same TurtleBot3, car and Crazyflie in Bullet;
* :func:`make_plant`, :func:`available_plants`; :func:`mismatch`, the model
  mismatch report; :func:`c3bf.sim.plants.speed.physics_rate`, physics steps
  per second (``c3bf bench``).
"""

from c3bf.sim.plants.base import (
    Contact,
    IdealPlant,
    Plant,
    available_plants,
    make_plant,
    register_plant,
)
from c3bf.sim.plants.mismatch import MismatchReport, mismatch

__all__ = [
    "Plant",
    "IdealPlant",
    "Contact",
    "make_plant",
    "available_plants",
    "register_plant",
    "mismatch",
    "MismatchReport",
]
