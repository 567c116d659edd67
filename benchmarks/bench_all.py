"""All benchmarks: ``python benchmarks/bench_all.py [--quick] [--json] [--plot out.png]`` (= ``python -m c3bf.bench``)."""

import sys

from c3bf.bench import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
