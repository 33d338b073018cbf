"""The command line's help text is plain text (no reStructuredText markup)."""

import pytest

from flightctl.cli import build_parser, main


def test_help_has_no_rst_markup():
    p = build_parser()
    assert p.description and "``" not in p.description and ":mod:" not in p.description
    assert "``" not in p.format_help()


def test_the_link_help_names_every_registered_scheme():
    from flightctl.cli import LINK_HELP
    from flightctl.links import REGISTRY

    assert {s for s in REGISTRY.names() if f"{s}://" in LINK_HELP} == set(REGISTRY.names())


@pytest.mark.parametrize(("argv", "said"), [
    (["sitl", "--ardrone", "--can", "virtual/vcan0"], "one face at a time: --ardrone and --can given"),
    (["sitl", "--can", "virtual/vcan0", "--plant", "nonlinear"], "--plant does not apply to --can"),
    (["sitl", "--mavlink-vehicle", "udpin:127.0.0.1:0", "--host", "127.0.0.2"], "--host does not apply"),
    (["sitl", "--lockstep", "0", "--truth-log", "t.mcap"], "--truth-log does not apply to --lockstep"),
    (["sitl"], "choose a face"),
])
def test_sitl_runs_one_face_and_refuses_options_of_another(argv, said, capsys):
    assert main(argv) == 2
    assert said in capsys.readouterr().err
