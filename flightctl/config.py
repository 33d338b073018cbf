"""Configuration: TOML files validated into frozen dataclasses.

Every number of the paper lives in ``paper.toml``; scenarios live in ``scenarios/``. The defaults ship
inside the package (``flightctl/configs/``, package data read through :mod:`importlib.resources`); a
user's own folder of the same layout (``--config-dir DIR`` or :data:`CONFIG_DIR_ENV`) overrides them
file by file: :func:`config_file` gives the user's file where it exists, else the shipped one.
A bad value raises :class:`ConfigError` naming the file, the dotted key and the allowed range, so a
user can fix the file without reading code. So does an unknown key, with the nearest valid one
(``<command line>: fuzzy.gian: unknown key; did you mean fuzzy.gain?``): each reader declares the
keys of the tables it reads (:meth:`Section.check_keys`), and overrides of ``paper.toml`` (a
scenario's ``[overrides.*]``, ``--set``) must name keys of the shipped file
(:func:`check_paper_overrides`).
"""

from __future__ import annotations

import contextlib
import math
import os
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

LOOPS = ("pitch", "roll", "vertical")
AXIS_OF_LOOP = {"pitch": "x", "roll": "y", "vertical": "z"}


CONFIG_DIR_ENV = "FLIGHTCTL_CONFIG_DIR"
"""The environment variable naming the user's config folder (``--config-dir`` sets it, so the
processes a command starts, such as the SITL, read the same files)."""


def configs_dir() -> Path:
    """The shipped defaults: the ``configs`` folder of the installed package (package data)."""
    from importlib.resources import files

    # a regular (unzipped) install or a checkout: the resource is a real folder on disk
    return Path(str(files("flightctl").joinpath("configs")))


def user_config_dir() -> Path | None:
    """The user's config folder (:data:`CONFIG_DIR_ENV`), or None."""
    value = os.environ.get(CONFIG_DIR_ENV, "")
    return Path(value) if value else None


def set_config_dir(path: str | Path, given_by: str = "--config-dir") -> Path:
    """Use the config folder ``path`` from now on, in this process and the ones it starts; a missing folder is a
    ConfigError naming ``given_by`` (the option or the environment variable), not the shipped defaults."""
    p = Path(path).expanduser().resolve()
    if not p.is_dir():
        raise ConfigError(p, "<folder>", f"{given_by}: no such folder")
    os.environ[CONFIG_DIR_ENV] = str(p)
    return p


def config_file(name: str | Path) -> Path:
    """The file ``name`` (relative, e.g. ``flight.toml`` or ``scenarios/hover.toml``) from the user's
    config folder when it holds one, else the shipped default."""
    user = user_config_dir()
    if user is not None and (user / name).is_file():
        return user / name
    return configs_dir() / name


def config_names(folder: str) -> list[str]:
    """The names (file stems) of the ``*.toml`` in ``folder`` of the shipped and the user's configs."""
    dirs = [configs_dir() / folder]
    user = user_config_dir()
    if user is not None:
        dirs.append(user / folder)
    return sorted({p.stem for d in dirs for p in d.glob("*.toml")})


class ConfigError(ValueError):
    """A config value is missing or out of range: names file, key and the allowed range."""

    def __init__(self, file: str | Path, key: str, problem: str) -> None:
        self.file = str(file)
        self.key = key
        self.problem = problem
        super().__init__(f"{file}: {key}: {problem}")


def _dotted(tree: Mapping[str, Any], prefix: str = "") -> set[str]:
    out: set[str] = set()
    for k, v in tree.items():
        key = f"{prefix}{k}"
        out |= _dotted(v, key + ".") if isinstance(v, Mapping) else {key}
    return out


def blame_overrides(exc: ConfigError, *sources: tuple[Mapping[str, Any] | None, str | Path]) -> ConfigError:
    """``exc`` (raised reading a merged paper.toml) blamed on where the bad value came from: the first
    of ``sources`` (``(overrides, where)``: ``--set`` and the command line, a scenario's
    ``[overrides]`` and its file) that set ``exc.key``; ``exc`` itself when none did (the file's own)."""
    for overrides, where in sources:
        if overrides and exc.key in _dotted(overrides):
            return ConfigError(where, exc.key, exc.problem)
    return exc


def unknown_key(file: str | Path, key: str, known: Iterable[str]) -> ConfigError:
    """The error for an unknown dotted ``key``: names the nearest of ``known`` (the valid names at
    that level, difflib) or, when none is close, lists them."""
    import difflib  # only for the error message

    *parent, name = key.split(".")
    names = sorted(set(known))
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    prefix = ".".join(parent) + "." if parent else ""
    if close:
        hint = f"did you mean {prefix}{close[0]}?"
    else:
        hint = f"valid keys{' of ' + '.'.join(parent) if parent else ''}: {', '.join(names) or 'none'}"
    return ConfigError(file, key, f"unknown key; {hint}")


def check_keys(data: Mapping[str, Any], known: Iterable[str], file: str | Path, path: str = "") -> None:
    """Every key of the table ``data`` (at dotted ``path``) must be one of ``known``."""
    names = tuple(known)
    for key in data:
        if key not in names:
            raise unknown_key(file, f"{path}.{key}" if path else str(key), names)


def check_tree(data: Mapping[str, Any], schema: Mapping[str, Any], file: str | Path, path: str = "") -> None:
    """Every key of ``data``, at any depth, must exist in ``schema`` (a table of the same shape, e.g.
    a shipped config file): tables are compared key by key, anything else is a value."""
    check_keys(data, schema.keys(), file, path)
    for key, value in data.items():
        dotted = f"{path}.{key}" if path else str(key)
        ref = schema[key]
        if isinstance(ref, Mapping):
            if isinstance(value, Mapping):
                check_tree(value, ref, file, dotted)
        elif isinstance(value, Mapping):
            raise ConfigError(file, dotted, "is a value, not a table")


class ValueCheck(Protocol):
    """The rule :meth:`Section.checked` applies: ``problem(value)`` is "" for an allowed value, else what
    is wrong, naming what is allowed; ``allowed()`` says what is allowed."""

    def problem(self, value: Any) -> str: ...

    def allowed(self) -> str: ...


class Section:
    """Read-only view of a TOML table that knows its file and dotted path, for error messages."""

    def __init__(self, data: Mapping[str, Any], file: str | Path, path: str = "") -> None:
        self._data = data
        self.file = file
        self.path = path

    def _key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self._data

    def keys(self) -> list[str]:
        return list(self._data.keys())

    def check_keys(self, *known: str) -> Section:
        """Reject any key of this table that is not one of ``known`` (the names its reader reads):
        ConfigError naming the file, the dotted key and the nearest valid key. Returns ``self``."""
        check_keys(self._data, known, self.file, self.path)
        return self

    def sub(self, name: str, required: bool = True) -> Section:
        value = self._data.get(name)
        if value is None:
            if required:
                raise ConfigError(self.file, self._key(name), "missing table")
            value = {}
        if not isinstance(value, Mapping):
            raise ConfigError(self.file, self._key(name), "must be a table")
        return Section(value, self.file, self._key(name))

    def number(
        self,
        name: str,
        default: float | None = None,
        lo: float = -math.inf,
        hi: float = math.inf,
        lo_open: bool = False,
    ) -> float:
        if name not in self._data:
            if default is None:
                raise ConfigError(self.file, self._key(name), f"missing; allowed range {_rng(lo, hi, lo_open)}")
            return float(default)
        value = self._data[name]
        if isinstance(value, str) and value.lower() in ("inf", "+inf", "-inf"):
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(self.file, self._key(name), f"must be a number in {_rng(lo, hi, lo_open)}, got {value!r}")
        v = float(value)
        if math.isnan(v) or v < lo or v > hi or (lo_open and v <= lo):
            raise ConfigError(self.file, self._key(name), f"{v} outside allowed range {_rng(lo, hi, lo_open)}")
        return v

    def integer(self, name: str, default: int | None = None, lo: int = -(2**31), hi: int = 2**31) -> int:
        if name not in self._data:
            if default is None:
                raise ConfigError(self.file, self._key(name), f"missing; allowed range [{lo}, {hi}]")
            return default
        value = self._data[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(self.file, self._key(name), f"must be an integer in [{lo}, {hi}], got {value!r}")
        if value < lo or value > hi:
            raise ConfigError(self.file, self._key(name), f"{value} outside allowed range [{lo}, {hi}]")
        return value

    def string(self, name: str, default: str | None = None, choices: tuple[str, ...] | None = None) -> str:
        if name not in self._data:
            if default is None:
                raise ConfigError(self.file, self._key(name), f"missing; one of {choices}")
            return default
        value = self._data[name]
        if not isinstance(value, str):
            raise ConfigError(self.file, self._key(name), f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise ConfigError(self.file, self._key(name), f"{value!r} not one of {list(choices)}")
        return value

    def boolean(self, name: str, default: bool) -> bool:
        value = self._data.get(name, default)
        if not isinstance(value, bool):
            raise ConfigError(self.file, self._key(name), f"must be true or false, got {value!r}")
        return value

    def numbers(self, name: str, min_len: int = 1, max_len: int = 64) -> tuple[float, ...]:
        value = self._data.get(name)
        if not isinstance(value, list) or not (min_len <= len(value) <= max_len):
            raise ConfigError(self.file, self._key(name), f"must be a list of {min_len}..{max_len} numbers")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, int | float) or not math.isfinite(item):
                raise ConfigError(self.file, f"{self._key(name)}[{i}]", f"must be a finite number, got {item!r}")
            out.append(float(item))
        return tuple(out)

    def checked(self, name: str, check: ValueCheck, default: Any = None) -> Any:
        """The value of ``name`` as given (``default`` when absent), refused unless ``check`` allows it:
        ConfigError naming the file, the dotted key and ``check.problem(value)`` (which names the allowed
        values). For values of a shape the typed reads do not cover (a list of tables, a word or a
        number), checked by the reader's own rule (:class:`sitl.config.Spec`)."""
        if name not in self._data:
            return default
        value = self._data[name]
        problem = check.problem(value)
        if problem:
            raise ConfigError(self.file, self._key(name), problem)
        return value

    def raw(self) -> dict[str, Any]:
        return dict(self._data)


def _rng(lo: float, hi: float, lo_open: bool = False) -> str:
    left = "(" if lo_open else "["
    return f"{left}{lo:g}, {hi:g}]"


def load_toml(path: str | Path) -> Section:
    """Parse a TOML file; a syntax error becomes a ConfigError naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(p, "<file>", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(p, "<file>", f"TOML syntax error: {exc}") from None
    return Section(data, p)


def paper_path() -> Path:
    """``paper.toml``: every number of the paper (models, MPC, FIS, estimator, studies)."""
    return config_file("paper.toml")


PAPER_TABLES = ("model", "mpc", "estimator", "fuzzy", "pd", "robustness", "fis_arx", "paper_poles")
"""The tables of ``paper.toml``. Each reader checks the keys of the tables it reads (model:
``flightctl.model.tf``; mpc, estimator, fuzzy, pd: ``flightctl.control``; robustness, fis_arx,
paper_poles: ``flightctl.analysis``)."""


PAPER_SET_ENV = "FLIGHTCTL_PAPER_SET"
"""The environment variable carrying ``analyze --set``'s overrides of ``paper.toml`` (JSON) to the
study and to the worker processes it starts; :func:`paper_overrides` sets it for one command."""


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, table by table (a new dict; neither input changes)."""
    import copy

    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


@contextlib.contextmanager
def paper_overrides(overrides: Mapping[str, Any] | None) -> Iterator[None]:
    """Within the block, :func:`paper_config` (the default file) reads ``paper.toml`` with
    ``overrides`` merged in, in this process and in the processes it starts (``analyze --set``)."""
    old = os.environ.get(PAPER_SET_ENV)
    if overrides:
        import json

        os.environ[PAPER_SET_ENV] = json.dumps(overrides)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(PAPER_SET_ENV, None)
        else:
            os.environ[PAPER_SET_ENV] = old


def paper_set() -> dict[str, Any]:
    """The overrides of :func:`paper_overrides` in force ({} outside one)."""
    text = os.environ.get(PAPER_SET_ENV)
    if not text:
        return {}
    import json

    value = json.loads(text)
    return value if isinstance(value, dict) else {}


def paper_config(path: str | Path | None = None) -> Section:
    """``paper.toml`` (:func:`paper_path`, or ``path``) parsed (freshly, each call) and validated like
    :func:`load_toml`; a table that is not one of :data:`PAPER_TABLES` is an error. The default file
    has the overrides of :func:`paper_overrides` merged in."""
    root = load_toml(paper_path() if path is None else path)
    over = paper_set() if path is None else {}
    if over:
        root = Section(deep_merge(root.raw(), over), root.file)
    return root.check_keys(*PAPER_TABLES)


def check_paper_overrides(overrides: Mapping[str, Any], file: str | Path, path: str = "") -> None:
    """Overrides of ``paper.toml`` (a scenario's ``[overrides.*]``, ``--set``): every dotted key must
    name a key of the shipped ``paper.toml`` (the schema: its readers reject any key they do not
    read). ConfigError names ``file``, the dotted key (under ``path``) and the nearest valid key."""
    check_tree(overrides, paper_config(configs_dir() / "paper.toml").raw(), file, path)


def paper_data() -> dict[str, Any]:
    """The tables of ``paper.toml`` as a plain dict (a new one each call: callers may merge into it)."""
    return paper_config().raw()


def no_such_config(given: str | Path, folder: str, kind: str) -> ConfigError:
    """The error for a ``kind`` (scenario, mission, campaign) that is neither a file nor a name under
    ``folder`` of the configs: it names the nearest name (did you mean) and those that exist."""
    import difflib  # only for the error message

    p = Path(given)
    names = config_names(folder) if folder else []
    close = difflib.get_close_matches(p.stem, names, n=1, cutoff=0.6)
    listed = f"the {kind}s: {', '.join(names)}" if names else f"no {kind} is shipped"
    hint = f"did you mean {close[0]}? ({listed})" if close else listed
    return ConfigError(p, "<file>", f"no such {kind} file or name; {hint}")


def resolve_config(name_or_path: str | Path, folder: str = "") -> Path:
    """A config given by path, or by bare name under ``<folder>`` of the configs (:func:`config_file`)."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    candidate = config_file(Path(folder) / (p.name if p.suffix == ".toml" else f"{p.name}.toml"))
    if candidate.exists():
        return candidate
    raise no_such_config(p, folder, folder.rstrip("s") or "config")


@dataclass(frozen=True, slots=True)
class TFConfig:
    """A continuous transfer function num(s)/den(s), coefficients highest power first."""

    num: tuple[float, ...]
    den: tuple[float, ...]


def read_tf(sec: Section) -> TFConfig:
    num = sec.numbers("num", 1, 8)
    den = sec.numbers("den", 2, 9)
    if len(num) >= len(den):
        raise ConfigError(sec.file, f"{sec.path}.num", "must have lower degree than den (strictly proper)")
    if den[0] == 0.0:
        raise ConfigError(sec.file, f"{sec.path}.den[0]", "leading coefficient must be non-zero")
    return TFConfig(num, den)


def _flatten(table: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out.extend(_flatten(value, dotted))
        else:
            out.append((dotted, value))
    return out


def _tomls(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*.toml")) if folder.is_dir() else []


ConfigCheck = Callable[[str, Path], object]
"""``check(name, path)``: read the config file ``name`` (e.g. ``paper.toml``, ``scenarios/hover.toml``) at
``path`` with the reader the commands use; raises ValueError (ConfigError) for what that reader refuses."""


def config_sources(check: ConfigCheck | None = None) -> dict[str, Any]:
    """Where every setting comes from: each config file (the user's or the shipped one, by
    :func:`config_file`) and every setting of the top-level files with the file it was read from.
    ``unused`` lists top-level files of the user's folder that no reader reads (a misspelt name).

    With ``check``, every file is also read as the commands read it: each of ``files`` has ``error``
    (the message of what its reader refuses, or None) and ``errors`` lists the files that have one."""
    shipped = configs_dir()
    user = user_config_dir()
    names = _tomls(shipped)
    extra = [n for n in _tomls(user) if n not in names] if user is not None else []
    files = []
    settings = []
    errors = []
    for name in names + extra:
        path = config_file(name)
        source = "default" if path == shipped / name else "user"
        error: str | None = None
        if check is not None and (name in names or "/" in name):  # a user's own scenario, mission, ... too
            try:
                check(name, path)
            except ValueError as exc:
                error = str(exc)
        if "/" not in name and name in names:
            try:
                table = load_toml(path).raw()
            except ConfigError as exc:  # a TOML syntax error: no settings to list
                error = error or str(exc)
                table = {}
            for key, value in _flatten(table):
                settings.append({"file": name, "key": key, "value": value, "from": str(path), "source": source})
        files.append({"name": name, "file": str(path), "source": source}
                     | ({"error": error} if check is not None else {}))
        if error is not None:
            errors.append({"name": name, "file": str(path), "error": error})
    doc: dict[str, Any] = {
        "defaults": str(shipped),
        "config_dir": str(user) if user is not None else None,
        "files": files,
        "settings": settings,
        "unused": [n for n in extra if "/" not in n],
    }
    if check is not None:
        doc["errors"] = errors
    return doc


def init_config_dir(folder: str | Path, force: bool = False) -> list[Path]:
    """Copy the shipped configs into ``folder`` (same layout) for editing; an existing file is an
    error unless ``force``. Returns the files written."""
    src = configs_dir()
    dst = Path(folder)
    names = _tomls(src)
    clash = [n for n in names if (dst / n).exists()]
    if clash and not force:
        raise ConfigError(dst / clash[0], "<file>", "exists (config init --force overwrites)")
    written = []
    for name in names:
        target = dst / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((src / name).read_bytes())
        written.append(target)
    return written
