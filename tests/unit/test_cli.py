"""The command line's help text is plain text (no reStructuredText markup)."""

import json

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


def _analyze_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    import json

    assert main(["analyze", *argv, "--json", "-"]) == 0
    return json.loads(capsys.readouterr().out)


def test_analyze_set_overrides_paper_toml_for_the_study_and_only_for_it(capsys):
    import os

    from flightctl.config import PAPER_SET_ENV

    assert _analyze_json(["discretize"], capsys)["T"] == 0.01
    assert _analyze_json(["discretize", "--set", "model.T=0.02"], capsys)["T"] == 0.02
    assert PAPER_SET_ENV not in os.environ  # the next command reads paper.toml as shipped
    assert _analyze_json(["discretize"], capsys)["T"] == 0.01


def test_analyze_set_reaches_the_sims_a_study_flies_over_what_their_scenario_pins(capsys):
    # the offset-free Table II: the crosscoupling scenario pins mpc.offset_free = false; --set wins
    paper = _analyze_json(["fuzzy-gain"], capsys)
    offset_free = _analyze_json(["fuzzy-gain", "--set", "mpc.offset_free=true"], capsys)
    assert paper["best_gf"] == 0.9
    assert offset_free["best_gf"] == 0.8 and offset_free["mpc_only_ise"] < paper["mpc_only_ise"] / 2


@pytest.mark.parametrize(("study", "item", "said"), [
    ("poles", "mpc.pitch.N=0", "<command line> --set: mpc.pitch.N: 0 outside allowed range [1, 200]"),
    ("discretize", "mpc.pitch.n=3", "<command line>: mpc.pitch.n: unknown key; valid keys of mpc.pitch: N, Q,"),
    ("discretize", "plant.wind=1", "plant.* keys are for sim and sitl.toml"),
    # a key the chosen study does not read is still checked, never taken unread
    ("discretize", "robustness.pole_shift=5", "<command line> --set: robustness.pole_shift:"),
])
def test_analyze_set_errors_name_the_command_line(study, item, said, capsys):
    assert main(["analyze", study, "--set", item]) == 2
    assert said in capsys.readouterr().err


def test_analyze_plot_says_which_files_it_wrote(capsys, tmp_path):
    import json

    (tmp_path / "older.txt").write_text("not a plot of this run")
    assert main(["analyze", "poles", "--plot", str(tmp_path), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    plots = json.loads(out)["plots"]
    assert plots and all(p.endswith(".png") and (tmp_path / p.rsplit("/", 1)[1]).is_file() for p in plots)
    assert str(tmp_path / "poles.png") in plots and "older.txt" not in " ".join(plots)
    assert "plots: " + ", ".join(plots) in err


@pytest.mark.parametrize(("argv", "said"), [
    (["sitl", "--ardrone", "--host", "127.0.0.1", "--at-port", "0", "--navdata-port", "0", "--impair", "loss=2"],
     "flightctl sitl: error: impair: loss=2.0 outside allowed range [0, 1]"),
    (["sitl", "--ardrone", "--host", "127.0.0.1", "--at-port", "0", "--navdata-port", "0", "--velocity-bias", "x"],
     "flightctl sitl: error: --velocity-bias 'x'"),
    (["sitl", "--ardrone", "--host", "127.0.0.1", "--at-port", "0", "--navdata-port", "0", "--velocity-bias", "2,0"],
     "flightctl sitl: error: --velocity-bias '2,0': each of VX,VY in [-1, 1] m/s"),
    (["sitl", "--ardrone", "--host", "127.0.0.1", "--at-port", "0", "--navdata-port", "0", "--video-latency", "0.1"],
     "flightctl sitl: error: --video-latency needs --video"),
    (["sitl", "--ardrone", "--host", "127.0.0.1", "--at-port", "0", "--navdata-port", "0", "--video",
      "--video-latency", "5"], "flightctl sitl: error: --video-latency 5: want a number in [0, 1] s"),
])
def test_a_sitl_argument_error_names_flightctl_sitl_not_the_module_it_runs(argv, said):
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "flightctl.cli", *argv], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert said in p.stderr and "(see flightctl sitl --help)" in p.stderr
    assert "sitl.server" not in p.stderr and "usage:" not in p.stderr  # no usage of a module the user never typed


def test_a_sim_over_a_lockstep_sitl_that_does_not_answer_is_a_one_line_link_error(capsys):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port of 127.0.0.1 where nothing answers
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        rc = main(["sim", "--scenario", "hover", "--duration", "0.1", "--link", f"sitl://127.0.0.1:{port}?timeout=0.3",
                   "--json", "-"])
    out = capsys.readouterr()
    assert rc == 3
    assert out.err.startswith("flightctl: link error: sitl://127.0.0.1:") and "Traceback" not in out.err
    assert json.loads(out.out)["error"]["kind"] == "link"


@pytest.mark.parametrize(("option", "value", "said"), [
    ("--rate", "nan", "rate: nan Hz outside allowed range [1, 1000]"),
    ("--rate", "0", "rate: 0 Hz outside allowed range [1, 1000]"),
    ("--max-duration", "nan", "max-duration: nan s: must be a number of seconds > 0"),
    ("--max-duration", "-1", "max-duration: -1 s: must be a number of seconds > 0"),
])
def test_a_fly_rate_or_duration_out_of_range_is_refused_before_anything_flies(option, value, said):
    # in a child process, bounded: a flight that did start would run on the wall clock
    import subprocess
    import sys

    argv = ["fly", "--link", "inproc://", "--mission", "hover", "--no-log", option, value]
    p = subprocess.run([sys.executable, "-c", f"from flightctl.cli import main; raise SystemExit(main({argv!r}))"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, (p.returncode, p.stderr[-500:])
    assert said in p.stderr and "Traceback" not in p.stderr
