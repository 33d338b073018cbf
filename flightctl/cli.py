"""flightctl command line: fly, simulate, analyze, review logs, benchmark. With --json - stdout carries
exactly one JSON document and every human line (status, tables, warnings) goes to stderr.

Configs: the shipped defaults, overridden file by file by a folder of the same layout given with
--config-dir DIR (any command) or FLIGHTCTL_CONFIG_DIR; `flightctl config show` says where each
setting comes from."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Any

# start-up: nothing heavy at module level (numpy, the studies, mcap, matplotlib are imported by the
# command that needs them), so `flightctl --help` answers at once
from flightctl import __version__

COMMAND_LINE = "<command line>"
NO_BLAS = frozenset({"config"})
"""Commands that run no numerics (no BLAS thread limit: ``config show`` only loads the config readers)."""

LINK_HELP = ("the vehicle link: ardrone://HOST[?at=5556&navdata=5554], mavlink://CONNSTR "
             "(e.g. mavlink://udpin:0.0.0.0:14540), can://INTERFACE/CHANNEL, sitl://HOST:PORT (lockstep), inproc://")
"""Every registered link scheme (``flightctl.links.REGISTRY``; a test keeps the two in step)."""
LIVE_ADDRESS = "127.0.0.1:8765"  # flightctl.logs.live.DEFAULT_ADDRESS (not imported: it loads the log writer)


def _parse_set(items: list[str], plant_for: str | None = None) -> dict[str, Any]:
    """``--set a.b=1.5`` -> {"a": {"b": 1.5}} (values parsed as TOML scalars). Every key must name a
    key of paper.toml, or ``plant.OPTION``: an unknown one is a ConfigError with the nearest valid key.
    ``plant_for``: the command that takes no plant options (they are refused before their values)."""
    import tomllib

    from flightctl.config import ConfigError, check_paper_overrides
    from flightctl.scenario import check_plant_options

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(COMMAND_LINE, item, "--set takes KEY=VALUE")
        key, value = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not all(parts):
            raise ConfigError(COMMAND_LINE, key, "--set takes a dotted KEY (e.g. fuzzy.gain)")
        try:
            parsed = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(COMMAND_LINE, key, "is set as a value and as a table")
        node[parts[-1]] = parsed
    if plant_for is not None and "plant" in out:
        raise ConfigError(COMMAND_LINE, "plant", f"plant.* keys are for sim and sitl.toml, not {plant_for}")
    plant = out.get("plant", {})
    if not isinstance(plant, dict):
        raise ConfigError(COMMAND_LINE, "plant", "is a table: set plant.OPTION=VALUE")
    check_plant_options(plant, COMMAND_LINE)
    check_paper_overrides({k: v for k, v in out.items() if k != "plant"}, COMMAND_LINE)
    return out


def cmd_sim(args: argparse.Namespace) -> int:
    from flightctl.config import ConfigError
    from flightctl.links import LinkError
    from flightctl.report import emit, sim_summary
    from flightctl.sim import DurationError, run_sim

    overrides = _parse_set(args.set or [])
    plant_over = overrides.pop("plant", None)
    _say_live(args.foxglove)
    try:
        run = run_sim(args.scenario, controller=args.controller, plant=args.plant, duration=args.duration,
                      seed=args.seed, overrides=overrides, plant_overrides=plant_over, log=args.log, link=args.link,
                      live=args.foxglove, realtime=args.realtime)
    except DurationError as exc:
        raise ConfigError(COMMAND_LINE, "--duration", exc.problem) from None
    except LinkError as exc:  # sitl://: no lockstep SITL answers, a bad URI
        return _connection_failed(exc, args.json)
    res = run.result
    human = sim_summary(res, run.scenario.figure, paced=args.realtime)
    if args.plot:
        from flightctl.plots import sim_panel

        png = sim_panel(run.trace.arrays(), f"{res['scenario']} ({run.scenario.figure}), {res['controller']}",
                        Path(args.plot) / f"sim-{res['scenario']}-{res['controller']}.png")
        human += f"\nplot: {png}"
        res["plots"] = [str(png)]
    emit(res, human, args.json)
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from flightctl.analysis import studies
    from flightctl.config import ConfigError, blame_overrides, paper_overrides
    from flightctl.report import emit

    overrides = _parse_set(args.set or [], plant_for="analyze")
    plot_dir = Path(args.plot) if args.plot else None
    before = _files(plot_dir)
    try:
        with paper_overrides(overrides):
            from flightctl.analysis import check_paper
            from flightctl.config import paper_config

            check_paper(paper_config())  # every study's table, so no --set value is taken unread
            done = _analyze(args, studies.STUDIES[args.study], plot_dir)
    except ConfigError as exc:  # a value from --set is blamed on the command line, not on paper.toml
        raise blame_overrides(exc, (overrides, "<command line> --set")) from None
    if done is None:
        return 2
    doc, human = done
    if plot_dir is not None:  # say what --plot wrote
        doc["plots"] = sorted(str(p) for p, m in _files(plot_dir).items() if before.get(p) != m)
        human += "\nplots: " + (", ".join(doc["plots"]) or f"none written to {plot_dir}")
    emit(doc, human, args.json)
    return 0


def _files(folder: Path | None) -> dict[Path, int]:
    """The files of ``folder`` with their modification times [ns] ({} for none)."""
    if folder is None or not folder.is_dir():
        return {}
    return {p: p.stat().st_mtime_ns for p in folder.iterdir() if p.is_file()}


def _analyze(args: argparse.Namespace, fn: Any, plot_dir: Path | None) -> tuple[dict[str, Any], str] | None:
    """The study's (doc, human text), or None after telling why its options do not apply."""
    import inspect

    kw: dict[str, Any] = {"plot_dir": plot_dir}
    if args.plant != "linear":
        if "plant" not in inspect.signature(fn).parameters:
            print(f"flightctl: analyze {args.study} has no --plant option", file=sys.stderr)
            return None
        kw["plant"] = args.plant
    if "sweep" in inspect.signature(fn).parameters:
        from flightctl.campaign.executor import Executor, progress_bar

        with Executor(workers=args.workers if args.workers is not None else 0) as ex:
            def sweep(task: Any, items: list[Any]) -> list[Any]:
                with progress_bar(len(items), f"analyze {args.study}", args.json != "-", unit="case") as bar:
                    return ex.map(task, items, on_done=lambda: bar.update(1))

            result: tuple[dict[str, Any], str] = fn(**kw, sweep=sweep)
            return result
    if args.workers is not None:
        print(f"flightctl: analyze {args.study} has no --workers option", file=sys.stderr)
        return None
    result = fn(**kw)
    return result


def cmd_campaign(args: argparse.Namespace) -> int:
    from flightctl.report import emit

    quiet = args.json == "-"
    if args.campaign_command == "run":
        from flightctl.campaign.runner import run_campaign

        res = run_campaign(args.config, args.out, workers=args.workers, address=args.cluster, resume=args.resume,
                           progress=not quiet)
        doc = res.doc()
        human = (f"campaign: {doc['runs']} runs ({doc['skipped']} already done), {doc['ok']} ok, "
                 f"{doc['failed']} failed in {doc['wall_s']:.1f} s ({doc['runs_per_s']:.1f} runs/s); "
                 f"results: {doc['results']}")
        emit(doc, human, args.json)
        return 0
    from flightctl.campaign.report import campaign_report

    doc, human = campaign_report(args.dir, plot_dir=args.plot)
    if doc.get("plots"):
        human += "\nplots: " + ", ".join(doc["plots"])
    emit(doc, human, args.json)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from flightctl.bench import run_bench
    from flightctl.report import bench_table, emit

    doc = run_bench(quick=args.quick)
    if getattr(args, "record", False):
        from flightctl.bench.records import write_record

        doc["record"] = str(write_record("bench", "flightctl bench" + (" --quick" if args.quick else ""), doc))
    emit(doc, bench_table(doc), args.json)
    return 0


def _say_live(address: str | None) -> None:
    """``sim --foxglove``: check the address before the run, and say where to point Foxglove."""
    if address is not None:
        from flightctl.logs.live import parse_address

        host, port = parse_address(address)
        print(f"flightctl: live on ws://{host}:{port} (Foxglove WebSocket protocol)", file=sys.stderr)


def _fly_config(args: argparse.Namespace) -> Any:
    """flight.toml with the scheduling options of the command line; ``--rate`` and ``--max-duration`` checked."""
    from dataclasses import replace

    from flightctl.config import ConfigError
    from flightctl.runtime.flight import read_flight_config

    fc = read_flight_config()
    rate, duration = args.rate, args.max_duration
    if rate is not None and not (math.isfinite(rate) and 1.0 <= rate <= 1000.0):  # flight.toml's range
        raise ConfigError(COMMAND_LINE, "rate", f"{rate:g} Hz outside allowed range [1, 1000]")
    if not (math.isfinite(duration) and duration > 0.0):
        raise ConfigError(COMMAND_LINE, "max-duration", f"{duration:g} s: must be a number of seconds > 0")
    if args.realtime_priority is not None:
        if not 0 <= args.realtime_priority <= 99:
            raise ConfigError(COMMAND_LINE, "realtime-priority",
                              f"{args.realtime_priority} outside allowed range [0, 99]")
        fc = replace(fc, realtime_priority=args.realtime_priority)
    if args.cpu is not None:
        if args.cpu < -1:
            raise ConfigError(COMMAND_LINE, "cpu", f"{args.cpu} outside allowed range [-1, 4095]")
        fc = replace(fc, cpu=None if args.cpu < 0 else args.cpu)
    return fc


def _connection_failed(exc: Exception, json_to: str | None) -> int:
    """A link or a position source that could not be opened or used: one line, the JSON error, exit 3."""
    from flightctl.position import PositionSourceError
    from flightctl.report import error_doc

    position = isinstance(exc, PositionSourceError)
    kind, what = ("position", "position source error") if position else ("link", "link error")
    print(f"flightctl: {what}: {exc}", file=sys.stderr)
    error_doc(kind, str(exc), json_to)
    return 3


def cmd_preflight(args: argparse.Namespace) -> int:
    """Connect, run the pre-flight checks without arming, print them; 0 when all pass, 1 when one fails."""
    from flightctl.fly import run_preflight
    from flightctl.links import LinkError
    from flightctl.position import PositionSourceError
    from flightctl.report import emit

    try:
        doc = run_preflight(args.link, args.position, wait=args.wait)
    except (LinkError, PositionSourceError) as exc:
        return _connection_failed(exc, args.json)
    lines = [f"{'PASS' if c['ok'] else 'FAIL'}  {c['name']:<16}{c['detail']}" for c in doc["checks"]]
    lines.append(f"preflight {'ok' if doc['ok'] else 'FAILED'}: {args.link}")
    emit(doc, "\n".join(lines), args.json)
    return 0 if doc["ok"] else 1


def cmd_fly(args: argparse.Namespace) -> int:
    from flightctl.fly import FlightAborted, run_fly
    from flightctl.links import LinkError
    from flightctl.position import PositionSourceError
    from flightctl.report import emit, error_doc, fly_summary

    overrides = _parse_set(args.set or [], plant_for="fly")
    try:
        log = args.log
        if log is None and not args.no_log:
            import time as _time

            from flightctl.runtime.flight import default_log_folder

            folder = default_log_folder()
            folder.mkdir(parents=True, exist_ok=True)
            log = str(folder / f"fly-{_time.strftime('%Y%m%d-%H%M%S')}.mcap")
        doc = run_fly(args.link, args.mission, rate=args.rate, controller=args.controller,
                      flight_cfg=_fly_config(args), max_duration=args.max_duration, status=sys.stderr, log=log,
                      gcs=args.gcs, mavlink_key=args.mavlink_key, log_raw=args.log_raw, overrides=overrides or None,
                      live=args.foxglove, position=args.position, video=args.video)
    except FlightAborted as exc:  # a signal before the flight began: one line, no traceback
        print(f"\nflightctl: {exc}", file=sys.stderr)
        error_doc("aborted", str(exc), args.json)
        return 128 + exc.signum
    except (LinkError, PositionSourceError) as exc:
        return _connection_failed(exc, args.json)
    emit(doc, fly_summary(doc), args.json)
    return 0 if doc["final_state"] in ("LANDED",) else 1


# the options of `flightctl sitl` with their defaults, and the faces each one applies to
_SITL_OPTIONS: dict[str, tuple[Any, tuple[str, ...]]] = {
    "host": ("127.0.0.1", ("--ardrone", "--lockstep")),
    "at_port": (5556, ("--ardrone",)),
    "navdata_port": (5554, ("--ardrone",)),
    "full": (False, ("--ardrone",)),
    "plant": ("linear", ("--ardrone", "--lockstep")),
    "spin": (None, ("--lockstep",)),
    "mavlink_key": (None, ("--mavlink-vehicle",)),
    "impair": (None, ("--ardrone", "--mavlink-vehicle")),
    "truth_log": (None, ("--ardrone",)),
    "velocity_bias": (None, ("--ardrone",)),
    "mocap": (None, ("--ardrone",)),
    "mocap_rate": (100.0, ("--ardrone",)),
    "mocap_noise": (0.0, ("--ardrone",)),
    "mocap_latency": (0.0, ("--ardrone",)),
    "mocap_dropout": (0.0, ("--ardrone",)),
    "video": (False, ("--ardrone",)),
    "video_port": (None, ("--ardrone",)),
    "video_faults": (None, ("--ardrone",)),
    "video_latency": (None, ("--ardrone",)),
}


def sitl_face_problem(args: argparse.Namespace) -> str:
    """Why the ``sitl`` options cannot be run ("" when they can): exactly one face, and no option of
    another face (never silently ignored)."""
    faces = [name for name, given in (("--ardrone", args.ardrone), ("--lockstep", args.lockstep is not None),
                                      ("--mavlink-vehicle", args.mavlink_vehicle is not None),
                                      ("--can", args.can is not None)) if given]
    if not faces:
        return "choose a face: --ardrone, --lockstep PORT, --mavlink-vehicle CONNSTR or --can IF/CH"
    if len(faces) > 1:
        return f"one face at a time: {' and '.join(faces)} given"
    for key, (default, applies) in _SITL_OPTIONS.items():
        if getattr(args, key) != default and faces[0] not in applies:
            return f"--{key.replace('_', '-')} does not apply to {faces[0]} (it is for {', '.join(applies)})"
    return ""


def cmd_sitl(args: argparse.Namespace) -> int:
    """Run the SITL drone as its own program (sitl imports nothing from flightctl)."""
    problem = sitl_face_problem(args)
    if problem:
        print(f"flightctl sitl: {problem}", file=sys.stderr)
        return 2
    if args.lockstep is not None:
        cmd = [sys.executable, "-m", "sitl.lockstep", "--host", args.host, "--port", str(args.lockstep),
               "--plant", args.plant] + (["--seed", str(args.seed)] if args.seed is not None else [])
        if args.spin is not None:
            cmd += ["--spin", str(args.spin)]
        return _run_sitl_child(cmd)
    seed = ["--seed", str(args.seed)] if args.seed is not None else []
    if args.mavlink_vehicle is not None:
        cmd = [sys.executable, "-m", "sitl.mavlink_vehicle", args.mavlink_vehicle, *seed]
        if args.mavlink_key:
            cmd += ["--mavlink-key", args.mavlink_key]
        if args.impair:  # shared with --ardrone
            cmd += ["--impair", args.impair]
    elif args.can is not None:
        cmd = [sys.executable, "-m", "sitl.can_vehicle", "--can", args.can, *seed]
    elif args.ardrone:
        cmd = [sys.executable, "-m", "sitl.server", "--ardrone", "--host", args.host, "--plant", args.plant,
               "--at-port", str(args.at_port), "--navdata-port", str(args.navdata_port), *seed]
        if args.full:
            cmd.append("--full")
        if args.impair:
            cmd += ["--impair", args.impair]
        if args.truth_log:
            cmd += ["--truth-log", args.truth_log]
        if args.velocity_bias:
            cmd += ["--velocity-bias", args.velocity_bias]
        if args.mocap:
            cmd += ["--mocap", args.mocap, "--mocap-rate", str(args.mocap_rate), "--mocap-noise", str(args.mocap_noise),
                    "--mocap-latency", str(args.mocap_latency), "--mocap-dropout", str(args.mocap_dropout)]
        if args.video:
            cmd.append("--video")
        if args.video_port is not None:
            cmd += ["--video-port", str(args.video_port)]
        if args.video_faults:
            cmd += ["--video-faults", args.video_faults]
        if args.video_latency is not None:
            cmd += ["--video-latency", str(args.video_latency)]
    else:  # (sitl_face_problem said so already)
        return 2
    return _run_sitl_child(cmd)


def check_config_file(name: str, path: Path) -> None:
    """Read the config file ``name`` (as ``config show`` lists it: ``paper.toml``, ``scenarios/hover.toml``,
    ...) at ``path`` with the reader the commands use, so that ``config show`` refuses what they refuse
    (ValueError naming the file and the key); a file no command reads is left alone."""
    folder, _, _ = name.rpartition("/")
    if name == "paper.toml":
        from flightctl.analysis import check_paper
        from flightctl.config import paper_config
        from flightctl.control.hybrid import CONTROLLERS, read_autopilot_config

        root = paper_config(path)
        for controller in CONTROLLERS:
            read_autopilot_config(root, controller)
        check_paper(root)  # the tables only the studies read
    elif name == "flight.toml":
        from flightctl.runtime.flight import read_flight_config

        read_flight_config(path)
    elif name == "sitl.toml":
        from sitl.config import load_sitl_toml

        load_sitl_toml(path)
    elif name == "ardrone2.toml":
        from flightctl.links.ardrone import load_vehicle

        load_vehicle(str(path))
    elif name in ("cameras.toml", "tags.toml"):  # the SITL's cameras and scene, and tags://
        from sitl.config import load_cameras, load_tags

        (load_cameras if name == "cameras.toml" else load_tags)(path)
    elif name == "ardrone2_physics.toml":
        from sitl.config import check_physics, read_toml

        check_physics(read_toml(path), path)
    elif folder == "scenarios":
        from flightctl.scenario import load_scenario

        load_scenario(path)
    elif folder == "missions":
        from flightctl.mission import load_mission

        load_mission(path)
    elif folder == "campaigns":
        from flightctl.campaign.spec import load_campaign

        load_campaign(path)


def cmd_config(args: argparse.Namespace) -> int:
    """``config show``: every setting and the file it comes from, each file read as the commands read it
    (what they would refuse is listed as an error); ``config init DIR``: copy the defaults."""
    from flightctl.config import config_sources, init_config_dir
    from flightctl.report import emit

    if args.config_command == "init":
        files = init_config_dir(args.dir, force=args.force)
        human = "\n".join(f"wrote {f}" for f in files) + (
            f"\nedit them, then: flightctl --config-dir {args.dir} ... (or FLIGHTCTL_CONFIG_DIR={args.dir})")
        emit({"dir": str(args.dir), "files": [str(f) for f in files]}, human, args.json)
        return 0
    doc = config_sources(check=check_config_file)
    lines = [f"defaults: {doc['defaults']}", f"config dir: {doc['config_dir'] or '(none)'}"]
    current = None
    for item in doc["settings"]:
        if item["file"] != current:
            current = item["file"]
            lines.append(f"\n[{current}] from {item['from']} ({item['source']})")
        lines.append(f"  {item['key']} = {item['value']!r}")
    lines.append("")
    lines += [f"{f['name']}: {f['file']} ({f['source']})" for f in doc["files"] if "/" in f["name"]]
    lines += [f"WARNING: {n} in the config dir is not a config file flightctl reads" for n in doc["unused"]]
    lines += [f"ERROR: {e['error']}" for e in doc["errors"]]
    n = len(doc["errors"])
    if n:
        lines.append(f"{n} config file has errors: the commands that read it refuse it" if n == 1 else
                     f"{n} config files have errors: the commands that read them refuse them")
    emit(doc, "\n".join(lines), args.json)
    return 0


def _run_sitl_child(cmd: list[str]) -> int:
    """Run the SITL program, forwarding SIGINT/SIGTERM to it and waiting for it to stop (it closes its truth
    log and prints what the impairment did on the way out); returns its exit code."""
    import os
    import signal
    import subprocess
    from types import FrameType

    from sitl.args import PARENT_ENV

    proc = subprocess.Popen(cmd, env={**os.environ, PARENT_ENV: "flightctl sitl"})  # its errors name this command

    def _forward(signum: int, frame: FrameType | None) -> None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signum)

    old = {s: signal.signal(s, _forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = proc.wait()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
    return 0 if rc in (0, -signal.SIGINT, -signal.SIGTERM) else rc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flightctl", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"flightctl {__version__}")
    p.add_argument("--config-dir", metavar="DIR", default=None,
                   help="your config folder (same layout as `flightctl config init DIR` writes): its files "
                        "override the shipped defaults file by file (default $FLIGHTCTL_CONFIG_DIR)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="fly a scenario in process (lockstep, unpaced)")
    s.add_argument("--scenario", required=True, help="name in the configs' scenarios/ or a .toml path")
    s.add_argument("--controller", choices=("hybrid", "mpc", "pd"))
    s.add_argument("--plant", default="linear", choices=("linear", "nonlinear"))
    s.add_argument("--duration", type=float, metavar="S",
                   help="seconds to fly: at least one loop period (model.T of paper.toml, 0.01 s) and at most "
                        "3600 (default: the scenario's duration_s)")
    s.add_argument("--seed", type=int)
    s.add_argument("--link", default="inproc://",
                   help="inproc:// (default) or sitl://HOST:PORT (run `flightctl sitl --lockstep PORT` first)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a paper.toml key (e.g. fuzzy.gain=0.7, mpc.formulation=\"paper\", "
                        "plant.pole_shift=-0.2)")
    s.add_argument("--json", metavar="FILE|-")
    s.add_argument("--plot", metavar="DIR")
    s.add_argument("--log", metavar="F.mcap", help="record every loop step to an MCAP file")
    s.add_argument("--foxglove", metavar="HOST:PORT", nargs="?", const=LIVE_ADDRESS,
                   help=f"serve the run live over the Foxglove WebSocket protocol (default {LIVE_ADDRESS})")
    s.add_argument("--realtime", action="store_true", help="pace the steps to the wall clock (same numbers)")
    s.set_defaults(func=cmd_sim)

    a = sub.add_parser("analyze", help="reproduce a study of the paper")
    from flightctl.analysis.studies import STUDY_NAMES

    a.add_argument("study", choices=STUDY_NAMES)
    a.add_argument("--plant", default="linear", choices=("linear", "nonlinear"),
                   help="plant for the studies that fly one (fuzzy-gain)")
    a.add_argument("--workers", type=int, metavar="N",
                   help="run the sweep of fuzzy-gain, noise or robustness on N Dask worker processes "
                        "(default: in this process); the JSON is the same")
    a.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a paper.toml key for the study, repeatable (e.g. --set mpc.offset_free=true "
                        "--set fuzzy.gain=0.7); a study's own sweep still sets what it sweeps")
    a.add_argument("--json", metavar="FILE|-")
    a.add_argument("--plot", metavar="DIR")
    a.set_defaults(func=cmd_analyze)

    f = sub.add_parser("fly", help="fly a vehicle over a link (wall-clock paced)")
    f.add_argument("--link", required=True, help=LINK_HELP)
    f.add_argument("--mission", help="mission: a name in the configs' missions/ or a .toml path")
    f.add_argument("--rate", type=float, help="loop rate [Hz] (default flight.toml)")
    f.add_argument("--realtime-priority", type=int, metavar="N",
                   help="SCHED_FIFO priority of the loop thread, 1..99, 0 for normal scheduling "
                        "(default [loop] realtime_priority of flight.toml)")
    f.add_argument("--cpu", type=int, metavar="N", help="run the loop thread on CPU N only (-1: any)")
    f.add_argument("--controller", default="hybrid", choices=("hybrid", "mpc", "pd"))
    f.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a paper.toml key for this flight (e.g. fuzzy.gain=0.7, "
                        "estimator.delay_compensation=true)")
    f.add_argument("--max-duration", type=float, default=600.0, help="land after this many seconds")
    f.add_argument("--gcs", metavar="CONNSTR", nargs="?", const="udpout:127.0.0.1:14550",
                   help="MAVLink ground-station face (default udpout:127.0.0.1:14550); without --mission, "
                        "wait on the ground for the ground station to arm, take off, move and land")
    f.add_argument("--json", metavar="FILE|-")
    f.add_argument("--log", metavar="F.mcap", help="MCAP log (default: [log] folder of flight.toml)")
    f.add_argument("--no-log", action="store_true", help="do not write the default log")
    f.add_argument("--log-raw", action="store_true", help="also log every raw datagram of the link (/link/raw)")
    f.add_argument("--foxglove", metavar="HOST:PORT", nargs="?", const=LIVE_ADDRESS,
                   help=f"serve the flight live over the Foxglove WebSocket protocol (default {LIVE_ADDRESS})")
    f.add_argument("--position", metavar="URI",
                   help="external position source fused with navdata, e.g. mavlink://udpin:127.0.0.1:14560 "
                        "(ODOMETRY, VISION_POSITION_ESTIMATE, ATT_POS_MOCAP; README \"External position\")")
    f.add_argument("--mavlink-key", metavar="F",
                   help="MAVLink 2 signing key (64 hex digits or 32 raw bytes) for --gcs and mavlink:// links")
    f.add_argument("--video", choices=("front", "bottom"),
                   help="stream this camera of the AR.Drone (ardrone:// only; one at a time) to the log, the live "
                        "view and the position source (default [video] camera of ardrone2.toml; "
                        "--position tags://bottom implies bottom)")
    f.set_defaults(func=cmd_fly)

    pf = sub.add_parser("preflight", help="connect, run the pre-flight checks without arming, print them "
                                         "(exit 0: all pass, 1: one fails)")
    pf.add_argument("--link", required=True, help=LINK_HELP)
    pf.add_argument("--position", metavar="URI", help="the position source, as for fly --position")
    pf.add_argument("--wait", type=float, default=2.0, metavar="S", help="listen this long first [s] (default 2)")
    pf.add_argument("--json", metavar="FILE|-")
    pf.set_defaults(func=cmd_preflight)

    t = sub.add_parser("sitl", help="run the SITL drone (AR.Drone protocol over UDP on 127.0.0.1)")
    t.add_argument("--ardrone", action="store_true", help="speak the AR.Drone AT/navdata protocol")
    t.add_argument("--host", default="127.0.0.1")
    t.add_argument("--at-port", type=int, default=5556)
    t.add_argument("--navdata-port", type=int, default=5554)
    t.add_argument("--full", action="store_true", help="full navdata mode by default (200 Hz)")
    t.add_argument("--plant", default="linear", choices=("linear", "nonlinear"))
    t.add_argument("--lockstep", type=int, metavar="PORT", help="lockstep MAVLink HIL face for `sim --link sitl://`")
    t.add_argument("--spin", type=float, metavar="S",
                   help="--lockstep: busy-poll window after each reply [s] (default 0.002; 0 = never poll)")
    t.add_argument("--mavlink-vehicle", metavar="CONNSTR", help="emulated MAVLink vehicle (for `fly --link mavlink://`)")
    t.add_argument("--mavlink-key", metavar="F", help="MAVLink 2 signing key for --mavlink-vehicle")
    t.add_argument("--can", metavar="IF/CH", help="emulated CAN vehicle, e.g. virtual/vcan0 or socketcan/can0")
    t.add_argument("--seed", type=int)
    t.add_argument("--impair", metavar="SPEC",
                   help="--ardrone: seeded link impairments, e.g. loss=0.1,delay=20ms,jitter=10ms,dup=0.01,"
                        "burst=4,outage=0.3s/5s (counts reported at exit and in the truth log)")
    t.add_argument("--truth-log", metavar="F.mcap",
                   help="--ardrone: record the true state at 100 Hz, the navdata sequence and the impairment's "
                        "counts (for `flightctl log summary FLIGHT.mcap --truth F.mcap`)")
    t.add_argument("--velocity-bias", metavar="VX,VY",
                   help="--ardrone: optical-flow velocity bias [m/s] on the navdata velocities, body frame "
                        "(x forward, y left), e.g. 0.03,0")
    t.add_argument("--mocap", metavar="CONNSTR",
                   help="--ardrone: send the true pose as MAVLink ODOMETRY, as a mocap bridge would, e.g. "
                        "udpout:127.0.0.1:14560 (for `fly --position mavlink://udpin:127.0.0.1:14560`)")
    t.add_argument("--mocap-rate", type=float, default=100.0, metavar="HZ", help="--mocap: poses per second (100)")
    t.add_argument("--mocap-noise", type=float, default=0.0, metavar="M", help="--mocap: position noise std [m] (0)")
    t.add_argument("--mocap-latency", type=float, default=0.0, metavar="S",
                   help="--mocap: time from measuring a pose to sending it [s] (0)")
    t.add_argument("--mocap-dropout", type=float, default=0.0, metavar="P",
                   help="--mocap: probability that a pose is not sent (0)")
    t.add_argument("--video", action="store_true",
                   help="--ardrone: serve the front/bottom camera, H.264 in PaVE frames, on TCP 5555 (docs/cameras.md)")
    t.add_argument("--video-port", type=int, metavar="PORT",
                   help="--video: TCP video port (default sitl.toml [video] port, 5555; 0 = any free port)")
    t.add_argument("--video-faults", metavar="LIST",
                   help="--video: stream faults for client tests: garbage_start,partial_header,long_headers,"
                        "truncate=N,corrupt=N,cover=START:SECONDS[:CAMERA] (the lens covered START s after the "
                        "take-off for SECONDS; repeatable)")
    t.add_argument("--video-latency", type=float, metavar="S",
                   help="--video: send each frame S seconds after its pose (default sitl.toml [video] latency, "
                        "0.075: about the drone's; 0: as soon as encoded)")
    t.set_defaults(func=cmd_sitl)

    from flightctl.logs.cli import add_parser as add_log_parser

    add_log_parser(sub)

    c = sub.add_parser("campaign", help="Monte-Carlo campaigns: many seeded sims, local cores or a Dask cluster")
    csub = c.add_subparsers(dest="campaign_command", required=True)
    cr = csub.add_parser("run", help="run a campaign file (a path, or a name in the configs' campaigns/); "
                                     "one Parquet row per run")
    cr.add_argument("config", metavar="CONFIG.toml")
    cr.add_argument("--out", required=True, metavar="DIR", help="results directory (results/*.parquet, campaign.json)")
    where = cr.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N",
                       help="N local worker processes (default: the cores; 0 = in this process, no Dask)")
    where.add_argument("--cluster", metavar="tcp://HOST:PORT", help="an existing Dask scheduler")
    cr.add_argument("--resume", action="store_true", help="run only the runs DIR does not hold yet")
    cr.add_argument("--json", metavar="FILE|-")
    cr.set_defaults(func=cmd_campaign)
    crep = csub.add_parser("report", help="per-condition percentiles, failure probabilities, best setting, plots")
    crep.add_argument("dir", metavar="DIR")
    crep.add_argument("--plot", metavar="DIR")
    crep.add_argument("--json", metavar="FILE|-")
    crep.set_defaults(func=cmd_campaign)

    b = sub.add_parser("bench", help="time the control step against its baselines")
    b.add_argument("--json", metavar="FILE|-")
    b.add_argument("--quick", action="store_true", help="fewer samples (smoke run)")
    b.add_argument("--record", action="store_true",
                   help="also write the run as a dated, machine-tagged record to bench/results/")
    b.set_defaults(func=cmd_bench)

    c = sub.add_parser("config", help="show where every setting comes from, or copy the defaults out for editing")
    csub = c.add_subparsers(dest="config_command", required=True)
    cs = csub.add_parser("show", help="every setting with the file it comes from (the config dir or the defaults); "
                                      "each file is read as the commands read it, and what they would refuse "
                                      "is listed as an ERROR")
    cs.add_argument("--json", metavar="FILE|-")
    ci = csub.add_parser("init", help="copy the default configs into DIR (then use --config-dir DIR)")
    ci.add_argument("dir", metavar="DIR", type=Path)
    ci.add_argument("--force", action="store_true", help="overwrite files that exist")
    ci.add_argument("--json", metavar="FILE|-")
    c.set_defaults(func=cmd_config)

    _config_dir_everywhere(p)
    return p


def _config_dir_everywhere(parser: argparse.ArgumentParser) -> None:
    """``--config-dir`` also after the (sub)command's name, on every subcommand at any depth (it
    leaves the global value alone unless given there)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases share a parser
                if "--config-dir" not in child._option_string_actions:
                    child.add_argument("--config-dir", metavar="DIR", default=argparse.SUPPRESS,
                                       help="your config folder (see flightctl --help)")
                _config_dir_everywhere(child)


def _error_doc(kind: str, message: str, json_to: str | None) -> None:
    from flightctl.report import error_doc

    error_doc(kind, message, json_to)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # --help, --version and usage errors end here, before any other import
    from flightctl.config import ConfigError

    json_to = getattr(args, "json", None)
    try:
        from flightctl.config import CONFIG_DIR_ENV, set_config_dir

        if args.config_dir is not None:
            set_config_dir(args.config_dir)  # also for the processes a command starts (the SITL)
        elif os.environ.get(CONFIG_DIR_ENV):  # the same as --config-dir: a misspelt folder is an error
            set_config_dir(os.environ[CONFIG_DIR_ENV], CONFIG_DIR_ENV)
        if args.command not in NO_BLAS:
            from sitl.blas import single_threaded_blas

            single_threaded_blas()  # small matrices only: BLAS threads would just spin beside the loop
        return int(args.func(args))
    except ConfigError as exc:
        print(f"flightctl: config error: {exc}", file=sys.stderr)
        _error_doc("config", str(exc), json_to)
        return 2
    except ModuleNotFoundError as exc:
        missing = (exc.name or "").split(".")[0]
        if not missing or missing in ("flightctl", "sitl", "protocols"):
            raise
        hint = {"matplotlib": "plots need matplotlib"}.get(missing, f"this command needs {missing}")
        print(f"flightctl: error: {hint}: pip install {missing}", file=sys.stderr)
        _error_doc("missing-module", f"{hint}: pip install {missing}", json_to)
        return 2
    except (ValueError, OSError) as exc:
        print(f"flightctl: error: {exc}", file=sys.stderr)
        _error_doc("error", str(exc), json_to)
        return 2
    except KeyboardInterrupt:  # Ctrl-C before a command's own handling began (imports, config): one line
        print("\nflightctl: interrupted", file=sys.stderr)
        _error_doc("aborted", "interrupted", json_to)
        return 130


if __name__ == "__main__":
    sys.exit(main())
