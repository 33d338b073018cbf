import os

# every pymavlink peer of the tests (ground stations, MAVSDK's stand-ins) speaks MAVLink 2 from its
# first message, as the vehicle does: set before pymavlink is imported (it reads this at import)
os.environ.setdefault("MAVLINK20", "1")

from hypothesis import settings  # noqa: E402

from sitl.blas import single_threaded_blas  # noqa: E402

single_threaded_blas()  # as the flightctl and sitl command lines do: no BLAS worker spinning beside the loops

settings.register_profile("ci", max_examples=60, deadline=None)
settings.register_profile("dev", max_examples=30, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
