"""Pictures, animations and reports drawn from :class:`c3bf.sim.SimResult` data.

Headless (matplotlib's Agg backend), and matplotlib is imported lazily inside
the drawing functions: importing :mod:`c3bf.viz` does not import matplotlib,
and no core module imports :mod:`c3bf.viz`.

Public functions
----------------
plot_trajectory, plot_timeseries, plot_3d, animate, plot_run
    Pictures of one run (PNG / GIF / MP4).
write_report
    Markdown + self-contained HTML report of many runs.
cone_tangent_points
    Geometry of the drawn collision cone (uses the enforced radius).
"""

from c3bf.viz.anim import animate, mp4_available
from c3bf.viz.cone import cone_tangent_points, in_cone
from c3bf.viz.plots import cone_polygon, plot_3d, plot_run, plot_timeseries, plot_trajectory
from c3bf.viz.report import write_report

__all__ = [
    "animate",
    "mp4_available",
    "cone_tangent_points",
    "in_cone",
    "cone_polygon",
    "plot_3d",
    "plot_run",
    "plot_timeseries",
    "plot_trajectory",
    "write_report",
]
