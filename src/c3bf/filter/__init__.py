"""The CBF-QP safety filter, paper eq. (10) (the QP is written out in :mod:`c3bf.filter.single`).

* :mod:`c3bf.filter.config`: :class:`FilterConfig`, the validated options
  (shared with the batched filter);
* :mod:`c3bf.filter.info`: :class:`FilterInfo` (diagnostics of one call) and
  :class:`Status`;
* :mod:`c3bf.filter.single`: :class:`SafetyFilter`, one state per call.
"""

from c3bf.filter.config import FilterConfig
from c3bf.filter.info import FEAS_TOL, FilterInfo, Status
from c3bf.filter.single import SafetyFilter

__all__ = ["SafetyFilter", "FilterInfo", "FilterConfig", "Status", "FEAS_TOL"]
