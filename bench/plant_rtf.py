"""Real-time factor of the nonlinear and linear plants, alone and in a closed loop; prints JSON
(see flightctl.bench.plant_rtf). ``--quick`` runs shorter; ``--baseline`` also times the nonlinear plant's
plain-float path (the implementation before its compiled kernel), alternating with the default one. One BLAS
thread, as ``flightctl bench`` runs it (more threads only spin beside these small products)."""

import json
import sys

from sitl.blas import single_threaded_blas

if __name__ == "__main__":
    single_threaded_blas()
    from flightctl.bench.plant_rtf import run

    json.dump(run(quick="--quick" in sys.argv, baseline="--baseline" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
