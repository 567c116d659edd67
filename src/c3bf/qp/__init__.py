"""Small dense QP backends behind one signature.

Every backend solves

.. math::

    \\min_u\\ (u - u_{ref})^T W (u - u_{ref})
    \\quad\\text{s.t.}\\quad A u \\ge b,\\quad u_{min} \\le u \\le u_{max},

and returns a :class:`QPResult` (or ``(u, status)`` for the float entry points):

* :mod:`c3bf.qp.closed_form`: one constraint with a diagonal ``W`` (with or
  without bounds), exactly;
* :mod:`c3bf.qp.active_set`: the general case by the compiled dual
  active-set kernel (numba installed);
* :mod:`c3bf.qp.daqp`: the general case (and the slack QP) through DAQP;
* :mod:`c3bf.qp.least_violation`: the fallbacks of an infeasible QP;
* :mod:`c3bf.qp.enumeration`: two inputs, many problems at once, by
  enumeration of active sets (:func:`~c3bf.qp.enumeration.solve_two_input`).
"""

from __future__ import annotations

from c3bf.qp.active_set import ActiveSetDriver, compiled_available
from c3bf.qp.closed_form import closed_form, solve_closed_form
from c3bf.qp.daqp import DAQP_PRIMAL_TOL, DaqpDriver, slack_qp, solve_daqp
from c3bf.qp.enumeration import solve_two_input
from c3bf.qp.least_violation import (
    _violation,
    solve_least_violation,
    solve_least_violation_auto,
    solve_least_violation_exact,
    solve_least_violation_rows,
)
from c3bf.qp.result import INF, QPResult

__all__ = [
    "QPResult",
    "closed_form",
    "solve_closed_form",
    "solve_daqp",
    "slack_qp",
    "DaqpDriver",
    "ActiveSetDriver",
    "compiled_available",
    "solve_two_input",
    "solve_least_violation",
    "solve_least_violation_exact",
    "solve_least_violation_auto",
    "solve_least_violation_rows",
    "INF",
    "DAQP_PRIMAL_TOL",
]
