"""Real-time factor of the nonlinear and linear plants, alone and in a closed loop; prints JSON
(see flightctl.bench.plant_rtf). ``--quick`` runs shorter."""

import json
import sys

from flightctl.bench.plant_rtf import run

if __name__ == "__main__":
    json.dump(run(quick="--quick" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
