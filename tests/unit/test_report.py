"""Output formatting: one JSON document on stdout with ``--json -``, human lines on the other stream."""

import json
import math

import numpy as np

from flightctl.report import emit, error_doc, human_stream, json_safe, metrics_table

DOC = {"metrics": {"ise": {"x": 0.5, "y": float("nan"), "z": 0.0}},
       "loop": {"steps": 3, "overruns": 0, "fallbacks": 1, "compute_us": {"p50": 10.0, "p99": 20.0, "max": 30.0}}}


def test_json_to_stdout_puts_the_human_text_on_stderr(capsys):
    emit(DOC, "human text", "-")
    out, err = capsys.readouterr()
    assert json.loads(out)["metrics"]["ise"] == {"x": 0.5, "y": None, "z": 0.0}
    assert err == "human text\n"


def test_json_to_a_file_keeps_the_human_text_on_stdout(capsys, tmp_path):
    f = tmp_path / "doc.json"
    emit(DOC, "human text", str(f))
    out, err = capsys.readouterr()
    assert out == "human text\n" and err == ""
    assert json.loads(f.read_text())["loop"]["steps"] == 3
    emit(DOC, "only text")
    assert capsys.readouterr().out == "only text\n"


def test_error_document_only_when_json_goes_to_stdout(capsys):
    error_doc("link", "no vehicle", None)
    assert capsys.readouterr().out == ""
    error_doc("link", "no vehicle", "-")
    assert json.loads(capsys.readouterr().out) == {"error": {"kind": "link", "message": "no vehicle"}}


def test_human_stream_and_json_safe():
    import sys

    assert human_stream("-") is sys.stderr and human_stream(None) is sys.stdout and human_stream("f") is sys.stdout
    assert json_safe({"a": [math.inf, np.float64(1.5), np.int64(2)], "b": (float("nan"),)}) == {
        "a": [None, 1.5, 2], "b": [None]}


def test_metrics_table_shows_nan_as_na_and_the_loop_line():
    lines = metrics_table(DOC).splitlines()
    assert lines[1].split() == ["ise", "0.5000", "n/a", "0.0000"]
    assert lines[-1].startswith("loop: 3 steps, 0 overruns, 1 fallbacks, compute p50 10 us p99 20 us max 30 us")
