"""Single calls (c3bf vs cvxpy vs OSQP) and their targets: ``python benchmarks/bench_filter.py [--quick]``."""

import sys

from c3bf.bench import _peers, _single_rows, finish_records, format_table

if __name__ == "__main__":
    quick = "--quick" in sys.argv
    peers, records = _peers()
    _single_rows(quick, records, peers)
    print(format_table(finish_records(records)))
