"""``make demo``: fly the ``setpoints`` scenario (Fig. 10) with the hybrid autopilot in process,
print the summary table and write the Fig. 10-style PNG to ``out/``."""

from __future__ import annotations

import sys
from pathlib import Path

from flightctl.cli import metrics_table
from flightctl.plots import sim_panel
from flightctl.sim import run_sim


def main() -> int:
    run = run_sim("setpoints", controller="hybrid")
    res = run.result
    print(f"flightctl demo: scenario {res['scenario']} ({run.scenario.figure}), controller {res['controller']}, "
          f"plant {res['plant']}, seed {res['seed']}, {res['duration_s']:.0f} s simulated")
    print(metrics_table(res))
    png = sim_panel(run.trace.arrays(), "setpoints (Fig. 10), hybrid MPC + FIS", Path("out") / "demo-setpoints.png")
    print(f"figure: {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
