"""Benchmark of one hybrid control step against its baselines; prints JSON (see flightctl.bench)."""

import json
import sys

from flightctl.bench import run_bench

if __name__ == "__main__":
    json.dump(run_bench(quick="--quick" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
