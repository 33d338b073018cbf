"""The SITL's configuration files, read in one place.

The SITL stands apart from ``flightctl`` (it reads its own copies of the files, never
``flightctl.config``); every front door (the AR.Drone server, the lockstep HIL server, the MAVLink
and CAN vehicles) reads them through here:

* ``paper.toml``: the ``[model]`` table, the identified transfer functions of the linear plant (and
  the loop lags of the 6-DOF one);
* ``sitl.toml``: ``[plant]`` options (cross-coupling, noise, gusts; see
  :func:`sitl.plant.linear.apply_options`) and ``[firmware]`` options (:class:`sitl.firmware.FirmwareConfig`).
  Optional: a missing file is no options;
* ``ardrone2_physics.toml``: the 6-DOF plant's physics (:mod:`sitl.plant.nonlinear`).

Each function takes an explicit path for its file (``None`` = the default in :data:`CONFIGS`), as the
``--paper`` / ``--sitl`` / ``--physics`` options give them; the plants' own loaders
(:func:`sitl.plant.linear.load_params`, :func:`sitl.plant.nonlinear.load_nonlinear_params`) read the
model and physics files they are given.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sitl.plant.linear import LinearPlantParams, load_params, params_from_data

if TYPE_CHECKING:
    from sitl.plant.nonlinear import NonlinearParams

__all__ = [
    "CONFIGS",
    "config_path",
    "firmware_options",
    "linear_plant_params",
    "load_sitl_toml",
    "nonlinear_plant_params",
    "plant_options",
    "read_toml",
]

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
"""The directory of the default files."""

PathLike = Path | str


def config_path(name: str, path: PathLike | None = None) -> Path:
    """``path`` when given, else the default file ``name`` in :data:`CONFIGS`."""
    return Path(path) if path else CONFIGS / name


def read_toml(path: PathLike) -> dict[str, Any]:
    """A TOML file's contents (FileNotFoundError when it is missing)."""
    with Path(path).open("rb") as fh:
        return tomllib.load(fh)


def load_sitl_toml(sitl: PathLike | None = None) -> dict[str, Any]:
    """``sitl.toml`` (default :data:`CONFIGS`), ``{}`` when the file does not exist."""
    path = config_path("sitl.toml", sitl)
    return read_toml(path) if path.exists() else {}


def plant_options(sitl: PathLike | None = None) -> dict[str, Any]:
    """The ``[plant]`` table of ``sitl.toml`` (a fresh dict; ``{}`` without file or table)."""
    return dict(load_sitl_toml(sitl).get("plant", {}))


def firmware_options(sitl: PathLike | None = None) -> dict[str, Any]:
    """The ``[firmware]`` table of ``sitl.toml`` (a fresh dict; ``{}`` without file or table)."""
    return dict(load_sitl_toml(sitl).get("firmware", {}))


def linear_plant_params(paper: PathLike | None = None, sitl: PathLike | None = None, *,
                        options: dict[str, Any] | None = None,
                        model: dict[str, Any] | None = None) -> LinearPlantParams:
    """Linear plant params: the ``[model]`` of ``paper.toml`` (or ``model``, a table of that form) with
    the ``[plant]`` options of ``sitl.toml`` (or ``options``; ``{}`` = none) applied."""
    opts = plant_options(sitl) if options is None else options
    if model is not None:
        return params_from_data({"model": model}, opts)
    return load_params(config_path("paper.toml", paper), opts)


def nonlinear_plant_params(paper: PathLike | None = None, sitl: PathLike | None = None,
                           physics: PathLike | None = None, *,
                           options: dict[str, Any] | None = None) -> NonlinearParams:
    """6-DOF plant params from ``ardrone2_physics.toml`` and ``paper.toml`` with the ``[plant]`` options
    of ``sitl.toml`` (or ``options``); its linear-model-only options are accepted and ignored."""
    from sitl.plant.nonlinear import load_nonlinear_params  # the 6-DOF plant only when asked for

    opts = plant_options(sitl) if options is None else options
    return load_nonlinear_params(config_path("ardrone2_physics.toml", physics), config_path("paper.toml", paper), opts)
