"""sitl.blas: the lockstep processes run their BLAS on one thread."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

_PROBE = """
import json, sys
from sitl.blas import single_threaded_blas
single_threaded_blas()
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
print(json.dumps([p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]))
"""


def _blas_threads(env_extra: dict[str, str]) -> list[int]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    env.update(env_extra)
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60,
                         check=True)
    return json.loads(out.stdout)


def test_every_loaded_blas_is_limited_to_one_thread():
    threads = _blas_threads({})
    assert threads and all(n == 1 for n in threads)  # numpy's and scipy's OpenBLAS alike


def test_a_user_choice_of_blas_threads_is_left_alone():
    if (os.cpu_count() or 1) < 2:
        return  # one CPU: the default is one thread anyway, nothing to tell apart
    threads = _blas_threads({"OPENBLAS_NUM_THREADS": "2"})
    assert threads and all(n == 2 for n in threads)
