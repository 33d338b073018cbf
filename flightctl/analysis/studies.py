"""Registry of ``flightctl analyze`` studies: name -> function(plot_dir) -> (json_doc, human_text)."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

StudyFn = Callable[..., tuple[dict[str, Any], str]]

_TABLE: dict[str, tuple[str, str]] = {
    "discretize": ("flightctl.analysis.paper_models", "discretize_study"),
    "poles": ("flightctl.analysis.paper_models", "poles_study"),
    "fuzzy-gain": ("flightctl.analysis.fuzzy_gain", "fuzzy_gain_study"),
    "noise": ("flightctl.analysis.noise", "noise_study"),
    "robustness": ("flightctl.analysis.robustness", "robustness_study"),
    "fis-arx": ("flightctl.analysis.fis_arx", "fis_arx_study"),
    "plant-fit": ("flightctl.analysis.plant_fit", "plant_fit_study"),
}
STUDY_NAMES = tuple(_TABLE)


class _Lazy(dict[str, StudyFn]):
    def __getitem__(self, name: str) -> StudyFn:
        module, fn = _TABLE[name]
        return getattr(importlib.import_module(module), fn)  # type: ignore[no-any-return]


STUDIES: dict[str, StudyFn] = _Lazy()


def run_study(name: str, plot_dir: Path | None = None) -> tuple[dict[str, Any], str]:
    return STUDIES[name](plot_dir=plot_dir)
