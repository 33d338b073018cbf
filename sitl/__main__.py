"""``python -m sitl``: same as ``python -m sitl.server`` (the emulated AR.Drone on UDP)."""

from sitl.server import main

raise SystemExit(main())
