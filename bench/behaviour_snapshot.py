"""Behaviour snapshot: the JSON of every scenario and every ``analyze`` study, for one seed.

A refactor must not change what the product computes. This script runs each scenario (with each
controller, on the linear plant; the nonlinear scenarios on the nonlinear plant too) and each study
through the command line in process (``flightctl.cli.main``), strips what depends on the machine
(compute times, wall times, file paths) and writes one canonical JSON document::

    python bench/behaviour_snapshot.py --out before.json          # on the old revision
    python bench/behaviour_snapshot.py --out after.json           # on the new one
    python bench/behaviour_snapshot.py --compare before.json after.json

``--compare`` prints every path whose value differs and exits 1 if any does. ``--quick`` skips the
slow studies (noise, robustness, fuzzy-gain on the nonlinear plant).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from typing import Any

SCENARIOS = ("hover", "hover-perturbed", "setpoints", "sine", "disturbance", "crosscoupling",
             "altitude-hold-nonlinear")
CONTROLLERS = ("hybrid", "mpc", "pd")
NONLINEAR = ("altitude-hold-nonlinear", "crosscoupling")
STUDIES = ("discretize", "poles", "fuzzy-gain", "noise", "robustness", "fis-arx", "plant-fit")
SLOW = {"noise", "robustness", "fuzzy-gain --plant nonlinear"}

# keys whose values are timings or paths: they depend on the machine, not on the computation
# (overruns count compute times that passed their budget on this machine)
_VOLATILE = {"compute_us", "jitter_us", "solve_us", "wall_s", "log", "plots", "stage_us", "lateness_us",
             "machine", "elapsed_s", "runtime_s", "overruns"}


def _clean(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _clean(v) for k, v in doc.items() if k not in _VOLATILE and not k.endswith("_us")}
    if isinstance(doc, list):
        return [_clean(v) for v in doc]
    return doc


def _cli_json(argv: list[str]) -> Any:
    from flightctl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*argv, "--json", "-"])
    if rc != 0:
        raise RuntimeError(f"flightctl {' '.join(argv)} exited {rc}: {err.getvalue()[-2000:]}")
    return json.loads(out.getvalue())


def cases(quick: bool) -> list[tuple[str, list[str]]]:
    out: list[tuple[str, list[str]]] = []
    for sc in SCENARIOS:
        for ctl in CONTROLLERS:
            out.append((f"sim {sc} {ctl} linear", ["sim", "--scenario", sc, "--controller", ctl, "--seed", "1"]))
        if sc in NONLINEAR:
            out.append((f"sim {sc} hybrid nonlinear",
                        ["sim", "--scenario", sc, "--plant", "nonlinear", "--seed", "1", "--duration", "6"]))
    for study in STUDIES:
        out.append((f"analyze {study}", ["analyze", study]))
    out.append(("analyze fuzzy-gain --plant nonlinear", ["analyze", "fuzzy-gain", "--plant", "nonlinear"]))
    if quick:
        out = [c for c in out if c[0].removeprefix("analyze ") not in SLOW]
    return out


def snapshot(quick: bool = False) -> dict[str, Any]:
    docs: dict[str, Any] = {}
    for name, argv in cases(quick):
        t0 = time.monotonic()
        docs[name] = _clean(_cli_json(argv))
        print(f"{name}: {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return docs


def diff(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'after' if k not in a else 'before'}")
            else:
                out += diff(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: length {len(a)} -> {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in diff(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} -> {b!r}"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the snapshot here (default: stdout)")
    p.add_argument("--quick", action="store_true", help="skip the slow studies")
    p.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"))
    args = p.parse_args(argv)
    if args.compare:
        before, after = (_clean(json.loads(open(f).read())) for f in args.compare)
        common = sorted(set(before) & set(after))
        diffs = [d for k in common for d in diff(before[k], after[k], k)]
        for d in diffs:
            print(d)
        print(json.dumps({"cases": len(common), "differences": len(diffs),
                          "only_before": sorted(set(before) - set(after)),
                          "only_after": sorted(set(after) - set(before))}))
        return 1 if diffs else 0
    from sitl.blas import single_threaded_blas

    single_threaded_blas()
    text = json.dumps(snapshot(args.quick), indent=1, sort_keys=True)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
