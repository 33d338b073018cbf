"""The command line's help text is plain text (no reStructuredText markup)."""

from flightctl.cli import build_parser


def test_help_has_no_rst_markup():
    p = build_parser()
    assert p.description and "``" not in p.description and ":mod:" not in p.description
    assert "``" not in p.format_help()
