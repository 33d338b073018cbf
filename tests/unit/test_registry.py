"""The one lazy-registry idiom (flightctl.registry) and its three users: links, logs, studies."""

import sys

import pytest

from flightctl.registry import LazyRegistry, UnknownNameError


def test_lazy_registry_imports_on_first_use_only():
    reg: LazyRegistry[object] = LazyRegistry("thing", {"dumps": ("json", "dumps"), "ghost": ("no_such_mod_xyz", "x")})
    assert list(reg) == ["dumps", "ghost"] and len(reg) == 2 and "dumps" in reg and "nope" not in reg
    assert "no_such_mod_xyz" not in sys.modules  # nothing imported by listing or `in`
    import json

    assert reg["dumps"] is json.dumps and reg["dumps"] is reg["dumps"]
    with pytest.raises(ImportError):
        reg["ghost"]  # a module that is not there: its ImportError, for the caller to judge


def test_unknown_name_names_it_and_the_known_ones():
    reg: LazyRegistry[object] = LazyRegistry("study", {"poles": ("json", "dumps"), "noise": ("json", "loads")})
    with pytest.raises(UnknownNameError) as exc:
        reg["polls"]
    assert str(exc.value) == "unknown study 'polls'; known: noise, poles"
    assert isinstance(exc.value, KeyError)
    with pytest.raises(TypeError):
        reg.table["new"] = ("json", "dumps")  # type: ignore[index]


def test_the_three_registries_use_it():
    from flightctl import links, logs
    from flightctl.analysis import studies
    from flightctl.links.base import LinkError
    from flightctl.links.inproc import InprocTransport

    assert isinstance(links.REGISTRY, LazyRegistry) and isinstance(studies.STUDIES, LazyRegistry)
    assert links.link_class("inproc://") is InprocTransport
    assert studies.STUDY_NAMES == tuple(studies.STUDIES) and "poles" in studies.STUDY_NAMES
    from flightctl.analysis.paper_models import poles_study

    assert studies.STUDIES["poles"] is poles_study
    from flightctl.logs.review import summary

    assert logs.summary is summary and sorted(logs.__all__) == sorted(
        ["McapLogger", "LogError", "read_log", "summary", "plot", "export_csv"])
    with pytest.raises(AttributeError, match="no_such_name"):
        logs.no_such_name  # noqa: B018
    with pytest.raises(LinkError, match="unknown link scheme 'tcp'.*known: ardrone, can, inproc, mavlink, sitl"):
        links.open_link("tcp://127.0.0.1:1")
