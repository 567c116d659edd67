"""Filter-call benchmarks (c3bf vs cvxpy vs OSQP): ``python benchmarks/bench_filter.py [--quick]``."""

import sys

from c3bf.bench import _peers, _single_rows, format_table

if __name__ == "__main__":
    quick = "--quick" in sys.argv
    peers, records = _peers()
    _single_rows(quick, records, peers)
    print(format_table(records))
