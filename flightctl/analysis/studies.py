"""Registry of ``flightctl analyze`` studies: name -> function(plot_dir) -> (json_doc, human_text)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from flightctl.registry import LazyRegistry

StudyFn = Callable[..., tuple[dict[str, Any], str]]

STUDIES: LazyRegistry[StudyFn] = LazyRegistry("study", {
    "discretize": ("flightctl.analysis.paper_models", "discretize_study"),
    "poles": ("flightctl.analysis.paper_models", "poles_study"),
    "fuzzy-gain": ("flightctl.analysis.fuzzy_gain", "fuzzy_gain_study"),
    "noise": ("flightctl.analysis.noise", "noise_study"),
    "robustness": ("flightctl.analysis.robustness", "robustness_study"),
    "fis-arx": ("flightctl.analysis.fis_arx", "fis_arx_study"),
    "plant-fit": ("flightctl.analysis.plant_fit", "plant_fit_study"),
})
STUDY_NAMES = STUDIES.names()


def run_study(name: str, plot_dir: Path | None = None) -> tuple[dict[str, Any], str]:
    return STUDIES[name](plot_dir=plot_dir)
