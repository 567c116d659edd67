"""Growth with obstacles and agents, with a plot: ``python benchmarks/bench_growth.py [--quick] [out.png]``."""

import sys

from c3bf.bench import _growth_rows, format_table, plot_growth

if __name__ == "__main__":
    quick = "--quick" in sys.argv
    out = next((a for a in sys.argv[1:] if a.endswith(".png")), "bench_growth.png")
    records: list = []
    _growth_rows(quick, records)
    print(format_table(records))
    print("plot:", plot_growth(records, out))
