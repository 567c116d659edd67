"""Batched filter (every model; unicycle workloads) and closed loop: ``python benchmarks/bench_batch.py [--quick]``."""

import sys

from c3bf.bench import _batched_model_rows, _batched_rows, _closed_loop_rows, finish_records, format_table

if __name__ == "__main__":
    quick = "--quick" in sys.argv
    records: list = []
    _batched_model_rows(quick, records)
    _batched_rows(quick, records)
    _closed_loop_rows(quick, records)
    print(format_table(finish_records(records)))
