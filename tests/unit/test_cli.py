"""The command line's help text is plain text (no reStructuredText markup)."""

from flightctl.cli import build_parser


def test_help_has_no_rst_markup():
    p = build_parser()
    assert p.description and "``" not in p.description and ":mod:" not in p.description
    assert "``" not in p.format_help()


def test_the_link_help_names_every_registered_scheme():
    from flightctl.cli import LINK_HELP
    from flightctl.links import REGISTRY

    assert {s for s in REGISTRY.names() if f"{s}://" in LINK_HELP} == set(REGISTRY.names())
