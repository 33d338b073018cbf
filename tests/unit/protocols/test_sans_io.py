"""protocols/ stays sans-IO: no file, process or clock access in its source, whatever the imports.

The import-linter contract "protocols are sans-IO" (pyproject.toml) forbids importing os, io, pathlib,
time and the like; what it cannot see is a builtin (``open``), a module reached without an import
statement, or a file method on an object passed in. This scan reads every module of ``protocols/`` with
``ast`` and names the file and line of each such call.
"""

from __future__ import annotations

import ast
from pathlib import Path

import protocols

ROOT = Path(protocols.__file__).resolve().parent

# builtins that read or write files, the terminal or load code
BUILTINS = frozenset({"open", "print", "input", "breakpoint", "exec", "eval", "compile", "__import__"})
# modules whose attributes are I/O, processes or clocks
MODULES = frozenset({"os", "io", "pathlib", "shutil", "tempfile", "glob", "subprocess", "multiprocessing", "time",
                     "datetime", "socket", "select", "selectors", "asyncio", "threading", "importlib", "sys"})
# methods that touch the file system on pathlib paths and file objects (not names str or bytes share, such
# as replace or strip)
FILE_METHODS = frozenset({"read_text", "read_bytes", "write_text", "write_bytes", "open", "touch", "unlink",
                          "mkdir", "rmdir", "chmod", "iterdir", "rglob", "exists", "is_file", "is_dir", "fileno",
                          "readlines", "writelines", "fsync"})


def _root_name(node: ast.expr) -> str | None:
    while isinstance(node, ast.Attribute):
        node = node.value
    if isinstance(node, ast.Call):
        return _root_name(node.func)
    return node.id if isinstance(node, ast.Name) else None


def violations(source: str, filename: str) -> list[str]:
    """``file:line: what`` for every I/O, process or clock call in ``source``."""
    out: list[tuple[int, int, str]] = []
    for node in ast.walk(ast.parse(source, filename)):
        if not isinstance(node, ast.Call):
            continue
        func, what = node.func, None
        if isinstance(func, ast.Name) and func.id in BUILTINS | {"Path", "PurePath"}:
            what = f"{func.id}()"
        elif isinstance(func, ast.Attribute):
            root = _root_name(func)
            if root in MODULES:
                what = f"{ast.unparse(func)}()"
            elif func.attr in FILE_METHODS:
                what = f".{func.attr}() (a file-system method)"
        if what is not None:
            out.append((node.lineno, node.col_offset, f"{filename}:{node.lineno}: {what}"))
    return [text for _, _, text in sorted(out)]


def test_protocols_has_no_io_calls() -> None:
    files = sorted(ROOT.rglob("*.py"))
    assert len(files) >= 10  # the scan sees the package (ardrone/ included)
    found = [v for f in files for v in violations(f.read_text(), str(f.relative_to(ROOT.parent)))]
    assert found == [], "protocols/ must stay sans-IO:\n" + "\n".join(found)


def test_the_scan_finds_what_it_looks_for() -> None:
    source = "\n".join([
        "import os, time",
        "def f(p, data):",
        "    with open(p, 'rb') as fh:",  # 3
        "        data = fh.read()",
        "    Path(p).write_bytes(data)",  # 5: Path() and .write_bytes()
        "    os.replace(p, p + '.old')",  # 6
        "    t = time.monotonic()",  # 7
        "    p.read_text()",  # 8
        "    x = struct.pack('<d', t)",  # fine
        "    return datetime.datetime.now()",  # 10
    ])
    found = violations(source, "protocols/x.py")
    assert [int(v.split(":")[1]) for v in found] == [3, 5, 5, 6, 7, 8, 10]
    assert found[0] == "protocols/x.py:3: open()" and "os.replace()" in found[3]
