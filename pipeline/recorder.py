"""The recorder process: every message of a run into ``runs/<run>/recording.mcap``.

It subscribes to ``salamander/<run>/**``, checks each envelope's hash,
writes it to MCAP and flushes: artifacts and status at once, streams at
least every ``STREAM_FLUSH_S``. It also answers queries for what it holds,
so a stage started after its producer exited still gets its inputs, and
tells each stage which of its hashes are safely recorded.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

import zenoh

from pipeline import bus as zbus
from pipeline.errors import PipelineError
from pipeline.recording import RecordingWriter
from pipeline.version import code_version
from schemas.base import Provenance, sha256_hex, split_envelope

STREAM_FLUSH_S = 0.05
TEARDOWN_S = 5.0
"""How long the zenoh teardown (undeclaring, closing the session) may take once the file is
finished [s]: zenoh's undeclare can wedge on a busy runtime, and the recording must not wait."""


class Recorder:
    """Subscribes to one run and writes it to MCAP while the process lives.

    Args:
        session: An open zenoh session.
        run_id: The run to record.
        path: The MCAP file to write (its folder is created).
    """

    def __init__(self, session: zenoh.Session, run_id: str, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.run_id = run_id
        self.path = path
        self.lock = threading.Lock()
        self.writer = RecordingWriter(
            path, metadata={"run_id": run_id, "code_version": code_version()}
        )
        self.latest: dict[str, bytes] = {}
        self.hashes: dict[str, set[str]] = {}
        self.shapes: dict[str, tuple[Provenance, bytes, bytes]] = {}
        self.error: PipelineError | None = None
        self.dirty = False
        self.closed = False
        self.session = session
        self.subscriber = session.declare_subscriber(f"{zbus.ROOT}/{run_id}/**", self._on_sample)
        self.store = session.declare_queryable(f"{zbus.ROOT}/{run_id}/**", self._on_get)
        self.acks = session.declare_queryable(f"{zbus.ROOT}/{run_id}/@recorded/*", self._on_ack)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # An exception in a zenoh callback is only logged by zenoh: catch
        # everything here and stop the recorder with it instead of losing data.
        try:
            self._record(sample)
        except BaseException as exc:
            with self.lock:
                if self.error is None:
                    self.error = (
                        exc
                        if isinstance(exc, PipelineError)
                        else PipelineError(f"recorder failed on {sample.key_expr}: {exc!r}")
                    )

    def _record(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()
        now = time.time_ns()
        stamp = sample.timestamp
        published = now if stamp is None else stamp.get_time_as_ntp64().as_nanos()
        provenance, sha = self._provenance(key, data)
        with self.lock:
            if self.error is not None or self.closed:
                return
            self.writer.write(
                key,
                provenance,
                data,
                log_time_ns=now,
                publish_time_ns=published,
                flush=provenance.kind != "stream",
            )
            self.dirty = provenance.kind == "stream"
            self.latest[key] = data
            self.hashes.setdefault(provenance.stage, set()).add(sha)

    def _provenance(self, key: str, data: bytes) -> tuple[Provenance, str]:
        """(provenance, payload sha256) of a message, hash-checked.

        Successive messages on one key (a stream) usually differ in their
        provenance only by the payload hash. When the bytes around the hash
        are those of the key's last fully validated provenance, that one is
        reused and only the hash is checked: a third of the per-message cost.
        """
        shape = self.shapes.get(key)
        if shape is not None:
            provenance, head, tail = shape
            start = len(head)
            if data.startswith(head) and data.startswith(tail, start + 64):
                sha = data[start : start + 64].decode("ascii", "replace")
                if sha256_hex(data[start + 64 + len(tail) : -1]) == sha:
                    return provenance, sha
                # A mismatch falls through to the full check, which names it.
        provenance, payload = split_envelope(data, key)
        marker = f'"sha256":"{provenance.sha256}"'.encode()
        at = data.find(marker)
        if at != -1:
            head = data[: at + len('"sha256":"')]
            tail = data[at + len(marker) - 1 : len(data) - len(payload) - 1]
            self.shapes[key] = (provenance, head, tail)
        return provenance, provenance.sha256

    def _on_get(self, query: zenoh.Query) -> None:
        zbus.reply_held(query, self.latest, self.lock)

    def _on_ack(self, query: zenoh.Query) -> None:
        stage = str(query.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            held = " ".join(sorted(self.hashes.get(stage, ())))
        query.reply(str(query.key_expr), held.encode())

    def flush_streams(self) -> None:
        """Flush buffered stream messages (called periodically)."""
        with self.lock:
            if self.dirty and self.error is None:
                self.writer.flush()
                self.dirty = False

    def close(self) -> tuple[int, bool]:
        """Finish the file (summary + index), then stop listening.

        The file is finished first (later messages are dropped), so a zenoh
        teardown that does not return cannot leave it unfinished; the
        teardown gets :data:`TEARDOWN_S`.

        Returns:
            (messages written, whether the teardown finished in time).

        Raises:
            PipelineError: A message was refused during the run (after the file is finished).
        """
        with self.lock:
            self.closed = True
            self.writer.finish()
            count = self.writer.count
        clean = bounded(
            lambda: [e.undeclare() for e in (self.subscriber, self.store, self.acks)], TEARDOWN_S
        )
        if self.error is not None:
            raise self.error
        return count, clean


def bounded(teardown: Callable[[], object], timeout_s: float) -> bool:
    """Run ``teardown`` on a daemon thread; whether it returned within ``timeout_s``."""
    worker = threading.Thread(target=teardown, name="zenoh-teardown", daemon=True)
    worker.start()
    worker.join(timeout_s)
    return not worker.is_alive()


def run_recorder(run_id: str, bus: zbus.BusConfig, path: Path, station: str) -> tuple[int, bool]:
    """Record ``run_id`` until SIGTERM/SIGINT.

    Returns:
        (messages written, whether zenoh's teardown finished: if not, the caller
        should end the process without waiting for it; the file is finished either way).
    """
    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    session = zbus.open_session(bus)
    recorder = Recorder(session, run_id, path)
    token = session.liveliness().declare_token(zbus.live_key(station, "recorder"))
    try:
        while not stop.wait(STREAM_FLUSH_S):
            recorder.flush_streams()
            if recorder.error is not None:
                break
    finally:
        try:
            count, clean = recorder.close()
        finally:
            clean_exit = bounded(lambda: (token.undeclare(), session.close()), TEARDOWN_S)
    return count, clean and clean_exit
