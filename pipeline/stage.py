"""The stage runtime: what every stage process does around its pure computation.

A stage module declares one :class:`StageSpec`: its parameters model, its
inputs (by producing stage and artifact pattern) and a ``run`` function that
maps (context, inputs, params) to named output payloads. :func:`run_stage`
does the rest: join the bus, hold a liveliness token, wait for the inputs
(live or, for a late joiner, by querying whoever holds them: the producer,
the recorder or a replay), publish each output with provenance, publish the
stage's index last, answer queries for its outputs, wait until the recorder
confirms it holds them, and report progress and errors on the status key.
"""

from __future__ import annotations

import fnmatch
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import zenoh

from pipeline import bus as zbus
from pipeline.errors import Interrupted, PipelineError, SchemaError, StageFailed, raise_interrupted
from pipeline.figures import Section
from pipeline.version import code_version
from schemas.base import FrozenModel, Payload, sha256_hex
from schemas.service import ErrorInfo, IndexEntry, StageIndex, StageState, StageStatus

RESERVED_ARTIFACTS = ("status", "index")
POLL_S = 0.25


class Params(FrozenModel):
    """Base of every stage's parameters (``extra="forbid"``, frozen)."""


@dataclass(frozen=True)
class Input:
    """One input of a stage.

    Attributes:
        name: Key of this input in the mapping ``run`` receives.
        stage: The producing stage.
        artifact: Artifact name, or a glob (``tracks/*``) for ``many`` inputs.
        model: Payload type expected.
        many: Deliver a tuple of every matching artifact, sorted by name.
    """

    name: str
    stage: str
    artifact: str
    model: type[Payload]
    many: bool = False

    def matches(self, artifact: str) -> bool:
        """Whether an artifact name of the producer is (one of) this input."""
        return fnmatch.fnmatchcase(artifact, self.artifact)


Outputs = Iterable[tuple[str, Payload]]


@dataclass(frozen=True)
class StageSpec:
    """Declaration of a stage: the one place its inputs, outputs and params are named.

    Attributes:
        name: Stage name (key chunk and CLI name).
        summary: One line for ``--help`` and the progress display.
        params: Pydantic parameters model.
        inputs: Bus inputs.
        run: ``run(ctx, inputs, params)`` yields ``(artifact_name, payload)``;
            it may call ``ctx.add_input`` before its first output and
            ``ctx.progress`` at any time.
        deterministic: Same inputs + params + code give the same output hashes.
        report: Builds this stage's report section from its artifacts (by name), or None.
    """

    name: str
    summary: str
    params: type[Params]
    inputs: tuple[Input, ...]
    run: Callable[[StageContext, Mapping[str, Any], Any], Outputs]
    deterministic: bool = True
    report: Callable[[Mapping[str, Payload]], Section] | None = None

    @property
    def upstream(self) -> tuple[str, ...]:
        """Producing stages, in declaration order, without repeats."""
        return tuple(dict.fromkeys(inp.stage for inp in self.inputs))


@dataclass
class StageContext:
    """What a stage's ``run`` may use besides its inputs: progress and extra input hashes."""

    run_id: str
    stage: str
    report: Callable[[float, str], None]
    inputs: dict[str, str] = field(default_factory=dict)
    _frozen: bool = field(default=False, init=False)

    def progress(self, fraction: float, message: str = "") -> None:
        """Report ``fraction`` (0..1) of the work done, with a short message."""
        self.report(min(max(fraction, 0.0), 1.0), message)

    def add_input(self, name: str, sha256: str) -> None:
        """Record an input that did not come over the bus (a file), by its hash.

        Raises:
            RuntimeError: Called after the first output (its provenance is fixed by then).
        """
        if self._frozen:
            raise RuntimeError("add_input must be called before the first output is yielded")
        self.inputs[name] = sha256

    def freeze_inputs(self) -> None:
        """Fix the input hashes: called by the runtime at the first output."""
        self._frozen = True


class _Inbox:
    """Collects a run's artifacts of the upstream stages, live and by query."""

    def __init__(self, session: zenoh.Session, run_id: str, spec: StageSpec) -> None:
        self.session = session
        self.run_id = run_id
        self.spec = spec
        self.received: dict[str, bytes] = {}
        self.cond = threading.Condition()
        self.subscribers = [
            session.declare_subscriber(f"{zbus.ROOT}/{run_id}/{up}/**", self._on_sample)
            for up in spec.upstream
        ]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.received[str(sample.key_expr)] = sample.payload.to_bytes()
            self.cond.notify_all()

    def close(self) -> None:
        for sub in self.subscribers:
            sub.undeclare()

    def _query(self, key: str) -> None:
        for reply_key, data in zbus.get_all(self.session, key, timeout_s=2.0):
            with self.cond:
                self.received.setdefault(reply_key, data)

    def _check_upstream_failed(self, up: str) -> None:
        data = self.received.get(zbus.artifact_key(self.run_id, up, "status"))
        if data is None:
            return
        _, status = zbus.decode(zbus.artifact_key(self.run_id, up, "status"), data)
        if isinstance(status, StageStatus) and status.state in ("failed", "stopped"):
            reason = status.error.message if status.error else status.message
            raise StageFailed(up, f"upstream of '{self.spec.name}': {reason}")

    def gather(
        self, timeout_s: float | None, waiting: Callable[[str], None]
    ) -> tuple[dict[str, Any], dict[str, str]]:
        """Block until every input is here; return (inputs by name, input hashes by key).

        Raises:
            StageFailed: An upstream stage reported failure.
            PipelineError: ``timeout_s`` passed first.
            SchemaError: An input's hash differs from its producer's index.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        indexes: dict[str, StageIndex] = {}
        last_query: dict[str, float] = {}
        while True:
            missing: list[str] = []
            for up in self.spec.upstream:
                idx_key = zbus.artifact_key(self.run_id, up, "index")
                if up not in indexes and idx_key in self.received:
                    _, index = zbus.decode(idx_key, self.received[idx_key])
                    if not isinstance(index, StageIndex):
                        raise SchemaError(
                            idx_key, f"expected a StageIndex, got {type(index).__name__}"
                        )
                    indexes[up] = index
                if up not in indexes:
                    self._check_upstream_failed(up)
                    missing.append(idx_key)
                    continue
                for entry in indexes[up].outputs:
                    key = zbus.artifact_key(self.run_id, up, entry.artifact)
                    wanted = any(
                        i.stage == up and i.matches(entry.artifact) for i in self.spec.inputs
                    )
                    if wanted and key not in self.received:
                        missing.append(key)
            if not missing:
                break
            now = time.monotonic()
            if deadline is not None and now > deadline:
                raise PipelineError(
                    f"stage '{self.spec.name}' timed out waiting for {', '.join(missing[:3])}",
                    hint="is the upstream stage running on this run id, and a recorder or replay up?",
                )
            waiting(missing[0])
            for key in missing:
                if now - last_query.get(key, 0.0) > 1.0:
                    last_query[key] = now
                    self._query(key)
            with self.cond:
                self.cond.wait(POLL_S)
        return assemble_inputs(self.spec, self.run_id, indexes, self.received)


def assemble_inputs(
    spec: StageSpec,
    run_id: str,
    indexes: Mapping[str, StageIndex],
    received: Mapping[str, bytes],
) -> tuple[dict[str, Any], dict[str, str]]:
    """A stage's inputs from its producers' indexes and their artifacts' wire bytes (by key).

    Returns:
        (inputs by name, as ``run`` receives them; input hashes by ``stage/artifact``).

    Raises:
        SchemaError: An artifact's hash differs from its index, or it is of the wrong type.
        PipelineError: An input is missing, or matches several artifacts where one is expected.
    """
    values: dict[str, Any] = {}
    hashes: dict[str, str] = {}
    for inp in spec.inputs:
        found = []
        for entry in sorted(indexes[inp.stage].outputs, key=lambda e: e.artifact):
            if not inp.matches(entry.artifact):
                continue
            key = zbus.artifact_key(run_id, inp.stage, entry.artifact)
            provenance, payload = zbus.decode(key, received[key])
            if provenance.sha256 != entry.sha256:
                raise SchemaError(
                    key,
                    f"hash {provenance.sha256[:12]}… differs from the index's {entry.sha256[:12]}…",
                    hint="two runs published under the same run id; use a fresh --run id",
                )
            if not isinstance(payload, inp.model):
                raise SchemaError(
                    key,
                    f"input '{inp.name}' expects {inp.model.schema_id()}, got {provenance.schema_id}",
                )
            hashes[f"{inp.stage}/{entry.artifact}"] = entry.sha256
            found.append(payload)
        if not found:
            raise PipelineError(
                f"stage '{spec.name}': input '{inp.name}' ({inp.stage}/{inp.artifact}) "
                f"is not among what '{inp.stage}' published",
            )
        if not inp.many and len(found) > 1:
            raise PipelineError(
                f"stage '{spec.name}': input '{inp.name}' matches {len(found)} artifacts, expected one"
            )
        values[inp.name] = tuple(found) if inp.many else found[0]
    return values, hashes


class _Outbox:
    """Publishes a stage's messages and answers queries for its artifacts."""

    def __init__(self, session: zenoh.Session, run_id: str, stage: str, station: str) -> None:
        self.session = session
        self.run_id = run_id
        self.stage = stage
        self.station = station
        self.held: dict[str, bytes] = {}
        self.lock = threading.Lock()
        self.queryable = session.declare_queryable(
            f"{zbus.ROOT}/{run_id}/{stage}/**", self._on_query
        )
        self.last_status_sha = ""

    def _on_query(self, query: zenoh.Query) -> None:
        zbus.reply_held(query, self.held, self.lock)

    def publish(self, key: str, data: bytes) -> None:
        with self.lock:
            self.held[key] = data
        zbus.put(self.session, key, data)

    def status(
        self,
        state: StageState,
        progress: float = 0.0,
        message: str = "",
        error: ErrorInfo | None = None,
    ) -> None:
        payload = StageStatus(
            stage=self.stage,
            station=self.station,
            pid=os.getpid(),
            state=state,
            progress=progress,
            message=message,
            error=error,
        )
        key, data, provenance = zbus.encode(
            self.run_id, self.stage, "status", payload, kind="status"
        )
        self.publish(key, data)
        self.last_status_sha = provenance.sha256

    def close(self) -> None:
        self.queryable.undeclare()


def wait_recorded(
    session: zenoh.Session, run_id: str, stage: str, hashes: set[str], timeout_s: float
) -> bool:
    """Whether the recorder confirms it holds every hash in ``hashes`` for ``stage``."""
    deadline = time.monotonic() + timeout_s
    key = zbus.recorded_key(run_id, stage)
    while time.monotonic() < deadline:
        held: set[str] = set()
        for _, data in zbus.get_all(session, key, timeout_s=1.0):
            held.update(data.decode().split())
        if hashes <= held:
            return True
        time.sleep(0.05)
    return False


def run_stage(
    spec: StageSpec,
    params: Params,
    *,
    run_id: str,
    bus: zbus.BusConfig,
    station: str,
    input_timeout_s: float | None = None,
    linger_s: float = 10.0,
) -> None:
    """Run one stage once for ``run_id``: gather inputs, compute, publish, confirm.

    Raises:
        PipelineError: Anything that made the stage fail; it has been published
            on the status key (and recorded) before this returns.
    """
    signal.signal(signal.SIGTERM, raise_interrupted)
    session = zbus.open_session(bus)
    token = session.liveliness().declare_token(zbus.live_key(station, spec.name))
    try:
        _run_once(spec, params, session, run_id, station, input_timeout_s, linger_s)
    finally:
        token.undeclare()
        session.close()


def serve_stage(
    spec: StageSpec,
    params: Params,
    *,
    bus: zbus.BusConfig,
    station: str,
    linger_s: float = 10.0,
    first_run: str | None = None,
) -> None:
    """Run ``spec`` for every run whose inputs appear, one run after another, until SIGTERM.

    A run is noticed when its first upstream stage publishes its index. A
    failing run is reported on its own status key (and so recorded); the
    stage then waits for the next run.
    """
    signal.signal(signal.SIGTERM, raise_interrupted)
    session = zbus.open_session(bus)
    token = session.liveliness().declare_token(zbus.live_key(station, spec.name))
    pending: list[str] = [first_run] if first_run else []
    done: set[str] = set()
    cond = threading.Condition()

    def on_index(sample: zenoh.Sample) -> None:
        run_id = str(sample.key_expr).split("/")[1]
        with cond:
            if run_id not in done and run_id not in pending:
                pending.append(run_id)
                cond.notify()

    watcher = session.declare_subscriber(f"{zbus.ROOT}/*/{spec.upstream[0]}/index", on_index)
    try:
        while True:
            with cond:
                while not pending:
                    cond.wait(1.0)
                run_id = pending.pop(0)
                done.add(run_id)
            try:
                _run_once(spec, params, session, run_id, station, None, linger_s)
            except Interrupted:
                raise
            except PipelineError as exc:
                print(f"run {run_id} failed: {exc}", file=sys.stderr, flush=True)
    finally:
        watcher.undeclare()
        token.undeclare()
        session.close()


def _run_once(
    spec: StageSpec,
    params: Params,
    session: zenoh.Session,
    run_id: str,
    station: str,
    input_timeout_s: float | None,
    linger_s: float,
) -> None:
    outbox = _Outbox(session, run_id, spec.name, station)
    published: set[str] = set()
    try:
        _execute(spec, params, session, outbox, run_id, input_timeout_s, published)
        if not wait_recorded(session, run_id, spec.name, published, linger_s):
            print(
                f"warning: no recorder confirmed '{spec.name}' outputs of run {run_id} within "
                f"{linger_s:.0f} s; they are not recorded",
                file=sys.stderr,
            )
    except BaseException as exc:
        error = _error_info(exc)
        state: StageState = (
            "stopped" if isinstance(exc, Interrupted | KeyboardInterrupt) else "failed"
        )
        outbox.status(state, message=error.message, error=error)
        # Give the recorder a moment to take the error down with the rest.
        wait_recorded(
            session, run_id, spec.name, published | {outbox.last_status_sha}, min(linger_s, 3.0)
        )
        if isinstance(exc, PipelineError):
            raise
        if isinstance(exc, KeyboardInterrupt):
            raise Interrupted("stopped by Ctrl-C") from exc
        raise PipelineError(f"stage '{spec.name}' crashed: {error.message}") from exc
    finally:
        outbox.close()


def _execute(
    spec: StageSpec,
    params: Params,
    session: zenoh.Session,
    outbox: _Outbox,
    run_id: str,
    input_timeout_s: float | None,
    published: set[str],
) -> None:
    outbox.status("waiting", message="waiting for inputs" if spec.inputs else "starting")
    inbox = _Inbox(session, run_id, spec)
    try:
        values, hashes = inbox.gather(
            input_timeout_s, lambda key: outbox.status("waiting", message=f"waiting for {key}")
        )
    finally:
        inbox.close()
    params_json = params.model_dump_json()
    params_sha = sha256_hex(params_json.encode())
    version = code_version()

    def emit(artifact: str, payload: Payload) -> IndexEntry:
        key, data, provenance = zbus.encode(
            run_id,
            spec.name,
            artifact,
            payload,
            inputs=ctx.inputs,
            params_sha256=params_sha,
            code_version=version,
        )
        outbox.publish(key, data)
        published.add(provenance.sha256)
        return IndexEntry(
            artifact=artifact, schema_id=provenance.schema_id, sha256=provenance.sha256
        )

    ctx = StageContext(
        run_id=run_id,
        stage=spec.name,
        report=lambda fraction, message: outbox.status("running", fraction, message),
        inputs=dict(hashes),
    )
    outbox.status("running", 0.0, "computing")
    entries: list[IndexEntry] = []
    for artifact, payload in spec.run(ctx, values, params):
        ctx.freeze_inputs()
        if artifact.split("/")[0] in RESERVED_ARTIFACTS:
            raise PipelineError(
                f"stage '{spec.name}' may not publish an artifact named '{artifact}'"
            )
        entries.append(emit(artifact, payload))
    ctx.freeze_inputs()
    index = StageIndex(
        stage=spec.name,
        outputs=tuple(entries),
        inputs=dict(sorted(ctx.inputs.items())),
        params_json=params_json,
    )
    emit("index", index)
    outbox.status("done", 1.0, f"{len(entries)} artifacts")
    published.add(outbox.last_status_sha)


def _error_info(exc: BaseException) -> ErrorInfo:
    if isinstance(exc, PipelineError):
        return ErrorInfo(type=type(exc).__name__, message=str(exc), exit_code=exc.exit_code)
    if isinstance(exc, KeyboardInterrupt):
        return ErrorInfo(type="Interrupted", message="stopped by Ctrl-C", exit_code=130)
    last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" at {last.filename}:{last.lineno}" if last else ""
    return ErrorInfo(
        type=type(exc).__name__, message=f"{type(exc).__name__}: {exc}{where}", exit_code=1
    )
