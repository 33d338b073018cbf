"""Real-time factor of a lockstep flight over sitl:// against inproc://; prints JSON
(see flightctl.bench.sitl_rtf). ``--quick`` runs shorter; ``--pin`` puts this process and the SITL on two
CPUs of their own (the scheduler otherwise may put both on one, about twice as slow on 2 cores)."""

import json
import sys

from flightctl.bench.sitl_rtf import run
from sitl.blas import single_threaded_blas

if __name__ == "__main__":
    single_threaded_blas()  # as the flightctl command line does (see sitl.blas)
    json.dump(run(quick="--quick" in sys.argv, pin="--pin" in sys.argv), sys.stdout, indent=1)
    sys.stdout.write("\n")
