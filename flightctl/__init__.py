"""flightctl: hybrid MPC + fuzzy-feedforward flight controller."""

__version__ = "0.1.0"
