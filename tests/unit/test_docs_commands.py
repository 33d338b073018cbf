"""Every `flightctl ...` command shown in a code block of the README or of the documentation parses with
the real command-line parser, and the quick ones (a short simulation, the fast studies, `config show`,
the smoke campaign) run and exit 0, or with the status a trailing `# exit N` comment gives."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from flightctl.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").rglob("*.md") if "hooks" not in p.parts)]
FENCE = re.compile(r"^\s*(```|~~~)\s*([\w-]*)")
SHELL_FENCES = {"", "sh", "bash", "shell", "console", "ini"}  # ini: the systemd unit's ExecStart


SPAN = re.compile(r"`(flightctl [^`]+)`")


def code_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of the code: fenced blocks (shell-like), indented blocks after a blank line, and
    the `flightctl ...` code spans in the "command" column of a table (the paper tables)."""
    out = []
    column: int | None = None
    lines = text.splitlines()
    fence: str | None = None
    lang = ""
    prev_blank = True
    indented = False
    for n, line in enumerate(lines, 1):
        m = FENCE.match(line)
        if m:
            if fence is None:
                fence, lang = m.group(1), m.group(2)
            elif m.group(1) == fence:
                fence = None
            continue
        if fence is not None:
            if lang in SHELL_FENCES:
                out.append((n, line))
            continue
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if n == 1 or not lines[n - 2].startswith("|"):  # a header row
                column = cells.index("command") if "command" in cells else None
            elif column is not None and column < len(cells):
                out.extend((n, span) for span in SPAN.findall(cells[column]))
        if line.startswith("    ") and (prev_blank or indented) and not line.lstrip().startswith(("-", "*", "|")):
            indented = True
            out.append((n, line))
        elif line.strip():
            indented = False
        prev_blank = not line.strip()
    return out


EXIT = re.compile(r"#.*\bexit (\d+)")


def commands(path: Path) -> list[tuple[str, int, list[str]]]:
    """Every flightctl command line of ``path``'s code, split into argv (continuation lines joined, shell
    operators and comments dropped)."""
    found = []
    lines = code_lines(path.read_text(encoding="utf-8"))
    i = 0
    while i < len(lines):
        n, line = lines[i]
        text = line.strip().removeprefix("$ ")
        text = re.sub(r"^ExecStart=\S*/", "", text)  # a systemd unit runs the installed command
        while text.endswith("\\") and i + 1 < len(lines):
            i += 1
            text = text[:-1] + " " + lines[i][1].strip()
        i += 1
        if "flightctl " not in text:
            continue
        expect = EXIT.search(text)
        status = int(expect.group(1)) if expect else 0
        lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        lexer.commenters = "#"
        try:
            tokens = list(lexer)
        except ValueError:
            continue
        argv: list[str] = []
        for tok in [*tokens, ";"]:
            if tok in ("&&", "||", ";", "|", "&"):
                if argv and argv[0] == "flightctl":
                    found.append((f"{path.relative_to(ROOT)}:{n}", status, argv))
                argv = []
            else:
                argv.append(tok)
    return found


ALL = [c for page in PAGES for c in commands(page)]


def test_the_pages_show_commands():
    assert len(ALL) > 60
    assert any(status == 2 for _, status, _ in ALL), "the `# exit N` annotation is read"
    assert {p.name for p in PAGES} >= {"README.md", "first-flight.md", "ground-stations.md"}


@pytest.mark.parametrize("where,status,argv", ALL, ids=[c[0] for c in ALL])
def test_every_command_shown_parses(where: str, status: int, argv: list[str], capsys):
    parser = build_parser()
    try:
        parser.parse_args(argv[1:])
    except SystemExit as exc:
        if exc.code not in (0, None):
            err = capsys.readouterr().err
            pytest.fail(f"{where}: `{shlex.join(argv)}` does not parse: {err.strip().splitlines()[-1]}")


def _quick(argv: list[str]) -> list[str] | None:
    """The argv to run for a quick command (a simulation cut to 1 s), or None for one not run here."""
    words = argv[1:]
    if any(w.startswith(("~", "$")) or "<" in w or w.startswith("--config-dir") for w in words):
        return None
    path = [w for w in words if not w.startswith("-")][:2]
    if path[:1] == ["sim"]:
        if any(w.startswith(("--link", "--foxglove", "--realtime", "--log")) for w in words):
            return None
        cut = [w for w in words if not w.startswith("--duration")]
        return [*cut, "--duration", "1"]
    if path in (["analyze", "discretize"], ["analyze", "poles"], ["config", "show"]):
        return words
    if path == ["campaign", "run"] and "smoke" in words:
        return words
    if words in (["--version"], ["--help"]):
        return words
    return None


QUICK: list[tuple[str, int, list[str]]] = []
for _where, _status, _argv in ALL:
    _q = _quick(_argv)
    if _q is not None and all(q != _q for _, _, q in QUICK):  # each distinct command once
        QUICK.append((_where, _status, _q))


@pytest.mark.parametrize("where,status,argv", QUICK, ids=[w for w, _, _ in QUICK])
def test_the_quick_commands_run(where: str, status: int, argv: list[str], tmp_path: Path, monkeypatch, capsys):
    from flightctl.cli import main

    monkeypatch.delenv("FLIGHTCTL_CONFIG_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:  # --help, --version
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == status, f"{where}: `flightctl {shlex.join(argv)}` exited {code}:\n{err}"


def test_the_quick_commands_include_a_sim_and_a_study():
    kinds = {" ".join(a[:1]) for _, _, a in QUICK}
    assert {"sim", "analyze"} <= kinds


def python_blocks() -> list[tuple[str, str]]:
    """(where, source) of every ```python block of the pages that uses flightctl (MAVSDK scripts need a
    vehicle and are left out)."""
    out = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.S | re.M):
            source = m.group(1)
            if "flightctl" in source and "mavsdk" not in source:
                out.append((f"{page.relative_to(ROOT)}:{text[:m.start()].count(chr(10)) + 1}", source))
    return out


@pytest.mark.parametrize("where,source", python_blocks(), ids=[w for w, _ in python_blocks()])
def test_the_python_examples_run(where: str, source: str, tmp_path: Path, monkeypatch, capsys):
    monkeypatch.delenv("FLIGHTCTL_CONFIG_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    exec(compile(source, where, "exec"), {"__name__": "__docs__"})  # noqa: S102
    assert capsys.readouterr().out
