"""MAVLink signing at the edge: the key file and the timestamp file (``KEY.timestamp``), and the wall clock
the signatures are stamped with.

The signing itself is sans-IO in :mod:`protocols.mavlink_signing` (bytes, values and a clock passed in);
this module does the file system and clock part for flightctl's two MAVLink faces, the GCS face
(:mod:`flightctl.gcs.bridge`) and the ``mavlink://`` vehicle link (:mod:`flightctl.links.mavlink`), and
for ``flightctl fly --mavlink-key``. It sits below both (it imports nothing from flightctl).

* Key file: :func:`load_key` reads it and hands the bytes to :func:`protocols.mavlink_signing.parse_key`
  (64 hex digits or 32 raw bytes); :func:`save_key` writes 64 hex digits + newline (SETUP_SIGNING). The
  file should be mode 0600; :func:`key_file_warning` names a group/world readable one.
* Timestamp file (:func:`state_path`: ``KEY.timestamp`` next to the key file): the
  :class:`~protocols.mavlink_signing.SigningState` as JSON, mode 0600, written atomically (tmp file +
  rename) by :class:`SigningStateStore` at most every ``min_interval_s`` and on close, restored at start.
  A flight hands the store the newest state (:meth:`SigningStateStore.post`) and a thread of the
  store's own writes it, so the loop that posts it never waits for the disk. Residual window: frames
  accepted in the last ``min_interval_s`` before a crash (a clean close always saves).
* :func:`wall_timestamp`: the signing timestamp of the wall clock now, the ``timestamp_fn`` a live
  endpoint signs with.
"""

from __future__ import annotations

import binascii
import contextlib
import os
import stat
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

from protocols.mavlink_signing import KEY_LEN, SigningKeyError, SigningState, parse_key, signing_timestamp

__all__ = [
    "SigningStateStore",
    "key_file_warning",
    "load_key",
    "load_state",
    "save_key",
    "save_state",
    "state_path",
    "wall_timestamp",
]


def wall_timestamp() -> int:
    """The MAVLink signing timestamp (10 us units since 2015-01-01 UTC) of the wall clock now."""
    return signing_timestamp(time.time())


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (hex or raw, :func:`protocols.mavlink_signing.parse_key`) -> the 32-byte secret.

    Raises :class:`~protocols.mavlink_signing.SigningKeyError` naming the file."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"cannot read MAVLink key file {os.fspath(path)!r}: {exc}") from exc
    return parse_key(data, os.fspath(path))


def key_file_warning(path: str | os.PathLike[str]) -> str | None:
    """A warning text if the key file is readable by group or others, else None."""
    try:
        mode = Path(path).stat().st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return f"MAVLink key file {os.fspath(path)} is readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 it"
    return None


def state_path(key_path: str | os.PathLike[str]) -> Path:
    """``KEY.timestamp``: where the signing state of the key file ``key_path`` is kept."""
    p = Path(key_path)
    return p.with_name(p.name + ".timestamp")


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def load_state(path: str | os.PathLike[str]) -> SigningState:
    """The state saved at ``path``; an empty state when the file is missing or unreadable."""
    try:
        return SigningState.from_json(Path(path).read_text())
    except (OSError, ValueError, TypeError, AttributeError):
        return SigningState()


def save_state(path: str | os.PathLike[str], state: SigningState) -> None:
    """Write ``state`` atomically (tmp file + rename, mode 0600)."""
    _atomic_write(Path(path), state.to_json().encode())


def save_key(path: str | os.PathLike[str], key: bytes) -> None:
    """Write a 32-byte key as 64 hex digits + newline, atomically, mode 0600 (SETUP_SIGNING)."""
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    _atomic_write(Path(path), binascii.hexlify(key) + b"\n")


class SigningStateStore:
    """Saves a :class:`~protocols.mavlink_signing.SigningState` to ``path`` at most every ``min_interval_s``
    (on the caller's clock, :meth:`maybe_save`), or now (:meth:`save`); merges with what was saved.

    In a flight the saving is done by a thread of the store's own (:meth:`start`): :meth:`due` says
    whether ``min_interval_s`` has passed since the last hand-over, :meth:`post` hands the thread the
    newest state and returns at once. At most one state waits: a newer one replaces it (the last
    state wins; states only grow, so the newest holds all the older ones did). :meth:`close` stops
    the thread and writes the last state on the caller's thread. ``before_write``: called on the
    store's thread before each write (e.g. to wait for the loop's sleep); ``writing``: a write is
    under way."""

    def __init__(self, path: str | os.PathLike[str], min_interval_s: float = 5.0,
                 before_write: Callable[[], object] | None = None) -> None:
        self.path = Path(path)
        self.min_interval_s = float(min_interval_s)
        self.saved = load_state(self.path)
        self._last_save: float | None = None
        self.writes = 0
        self.errors = 0
        self.before_write = before_write
        self.writing = False
        self._pending: SigningState | None = None
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._lock = threading.Lock()  # one write at a time (the store's thread, close)

    def load(self) -> SigningState:
        return self.saved

    def maybe_save(self, state: SigningState, now_s: float) -> bool:
        """Save when ``min_interval_s`` passed since the last save and something moved; True if written."""
        if self._last_save is not None and now_s - self._last_save < self.min_interval_s:
            return False
        self._last_save = now_s
        return self.save(state)

    def save(self, state: SigningState) -> bool:
        with self._lock:
            merged = self.saved.merge(state)
            if merged == self.saved and self.path.exists():
                return False
            try:
                save_state(self.path, merged)
            except OSError:
                self.errors += 1
                return False
            self.saved = merged
            self.writes += 1
            return True

    # -- saved by the store's thread -------------------------------------------------------------
    def start(self) -> SigningStateStore:
        """Start the store's thread (once; start it before the loop raises its own priority, so the
        thread does not inherit it)."""
        if self._thread is None and not self._closed:
            self._thread = threading.Thread(target=self._run, name="flightctl-signing-store", daemon=True)
            self._thread.start()
        return self

    @property
    def native_thread_id(self) -> int | None:
        """The store thread's id for the OS (None before :meth:`start`)."""
        return self._thread.native_id if self._thread is not None else None

    def due(self, now_s: float) -> bool:
        """``min_interval_s`` has passed since the last :meth:`post` (or none was made)."""
        return self._last_save is None or now_s - self._last_save >= self.min_interval_s

    def post(self, state: SigningState, now_s: float | None = None) -> None:
        """Hand ``state`` to the store's thread (it replaces a state still waiting) and return at once;
        ``now_s``: the caller's clock, for :meth:`due`. Without a started thread it is saved here."""
        if self._closed:
            raise RuntimeError(f"signing state store {self.path} is closed")
        if now_s is not None:
            self._last_save = now_s
        if self._thread is None:
            self.save(state)
            return
        with self._cond:
            self._pending = state
            self._cond.notify()

    def close(self, state: SigningState | None = None) -> None:
        """Stop the store's thread and write the last state (``state``, else the one still waiting)
        on the caller's thread; idempotent."""
        if self._closed:
            return
        with self._cond:
            self._closed = True
            pending, self._pending = self._pending, None
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        last = state if state is not None else pending
        if last is not None:
            self.save(last if pending is None else pending.merge(last))

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                state, self._pending = self._pending, None
                if self._closed or state is None:
                    return
            if self.before_write is not None:
                self.before_write()
            self.writing = True
            try:
                self.save(state)
            finally:
                self.writing = False
