import os

from hypothesis import settings

from sitl.blas import single_threaded_blas

single_threaded_blas()  # as the flightctl and sitl command lines do: no BLAS worker spinning beside the loops

settings.register_profile("ci", max_examples=60, deadline=None)
settings.register_profile("dev", max_examples=30, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
