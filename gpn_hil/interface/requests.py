"""The operator-facing messages: throw requests, attempts and results, as typed JSON.

Operators (the CLI, the console, any client written from docs/contract.md) put a `ThrowRequest`
on planner/requests; the planner answers with one `AttemptReport` per attempt on
planner/attempts as it finishes, the obstacle evidence it inferred so far (`EvidenceReport`) on
planner/evidence before each of them, and one `RequestResult` on planner/results; a
`ClearEvidence` on planner/evidence/clear forgets the evidence a planner kept across requests.
Each message has
one `encode` (JSON bytes with a "version" field) and one `decode`, which refuses bad input with
`RequestError` naming the field: not JSON, another version, an unknown or missing field, or a
value of the wrong type or out of range. Outcomes and statuses are `StrEnum`s, so their JSON
form is the plain string (`"ball blocked"`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import Any, ClassVar

from gpn_hil.motion.obstacles import ObstacleMap, ObstacleMapError

VERSION = 1
# Bounds of a request: beyond these a request is refused, never half-served.
MAX_TOLERANCE_M = 5.0
MAX_ATTEMPTS = 100
# Every answer (and every evidence report, which bounds its text at 1,000 characters) carries it.
MAX_REQUEST_ID = 200


class RequestError(ValueError):
    """A message that cannot be used; the message names the field and what it must be."""


class AttemptOutcome(StrEnum):
    """How one attempt ended."""

    HIT = "hit"
    MISS = "miss"
    BALL_BLOCKED = "ball blocked"
    ROBOT_COLLISION = "robot collision"
    REFUSED = "refused"
    NOT_OBSERVED = "not observed"
    STOPPED = "stopped"
    NO_CANDIDATE = "no candidate"
    DRIVER_LOST = "driver not responding"


class RequestStatus(StrEnum):
    """How a request ended: a hit within τ, the budget spent, cancelled by the operator
    (planner/cancel), or refused/failed with a reason."""

    HIT = "hit"
    MISS = "miss"
    CANCELLED = "cancelled"
    ERROR = "error"


def _load(payload: bytes | str, kind: str) -> dict:
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise RequestError(f"{kind}: not JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise RequestError(f"{kind}: a JSON object is expected")
    version = data.pop("version", None)
    if type(version) is not int or version != VERSION:
        raise RequestError(f"{kind}: unsupported version {version!r} (expected {VERSION})")
    return data


def _check_fields(known: set[str], required: tuple[str, ...], data: dict, kind: str) -> None:
    unknown = sorted(set(data) - known)
    if unknown:
        raise RequestError(f"{kind}: unknown field(s) {unknown}; known: {sorted(known)}")
    missing = sorted(name for name in required if name not in data)
    if missing:
        raise RequestError(f"{kind}: missing field(s) {missing}")


def _finite(value: Any, field: str, kind: str) -> float:
    # bool is an int to Python, never a number to an operator.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RequestError(f"{kind}: {field} must be a finite number, got {value!r}")
    try:
        number = float(value)  # a JSON integer of 400 digits does not fit
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise RequestError(f"{kind}: {field} must be a finite number, got {value!r:.40}")
    return number


def _integer(value: Any, field: str, kind: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise RequestError(f"{kind}: {field} must be a whole number, got {value!r}")
    return value


def _point(value: Any, field: str, kind: str) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise RequestError(f"{kind}: {field} must be two numbers [x, y] in m, got {value!r}")
    return _finite(value[0], field, kind), _finite(value[1], field, kind)


def _optional_points(value: Any, length: int, field: str, kind: str) -> list[float] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != length:
        raise RequestError(f"{kind}: {field} must be null or {length} numbers, got {value!r}")
    return [_finite(v, field, kind) for v in value]


@dataclass(frozen=True)
class ThrowRequest:
    """Throw at `target` until the ball lands within `tolerance` or `max_attempts` are spent.

    Attributes:
        request_id: the client's name for the request; every answer carries it.
        target: (x, y) landing point on the floor, m, robot frame.
        tolerance: τ, m, in (0, 5].
        max_attempts: the attempt budget, 1…100.
        obstacles: the obstacles the planner should know (its fcl check avoids them), or None.
        adapt: learn from observed misses (the condition shift); False is the paper's loop.
        seed: makes the sampling repeatable, 0…2³¹−1; None draws fresh noise.
        keep_evidence: start from the obstacle evidence earlier such requests left in this
            planner session and leave this request's in it (cleared by `ClearEvidence`); False
            (default): this request's evidence is its own and forgotten when it ends.
    """

    REQUIRED: ClassVar[tuple[str, ...]] = ("request_id", "target")

    request_id: str
    target: tuple[float, float]
    tolerance: float = 0.1
    max_attempts: int = 10
    obstacles: ObstacleMap | None = None
    adapt: bool = True
    seed: int | None = None
    keep_evidence: bool = False

    def encode(self) -> bytes:
        return json.dumps(
            {
                "version": VERSION,
                "request_id": self.request_id,
                "target": list(self.target),
                "tolerance": self.tolerance,
                "max_attempts": self.max_attempts,
                "obstacles": None if self.obstacles is None else self.obstacles.to_dict(),
                "adapt": self.adapt,
                "seed": self.seed,
                "keep_evidence": self.keep_evidence,
            }
        ).encode()

    def checked(self) -> ThrowRequest:
        """This request as the planner will read it: through the same `decode`, so a client
        refuses what the planner would, before sending anything.

        Raises:
            RequestError: naming the field that is wrong.
        """
        return type(self).decode(self.encode())

    @classmethod
    def decode(cls, payload: bytes | str) -> ThrowRequest:
        """Raises: RequestError naming the field that is wrong."""
        data = _load(payload, "request")
        request_id = data.get("request_id")
        kind = "request" if not isinstance(request_id, str) else f"request {request_id!r}"
        _check_fields({f.name for f in fields(cls)}, cls.REQUIRED, data, kind)
        if not isinstance(request_id, str):
            raise RequestError(f"request: request_id must be a string, got {request_id!r}")
        if len(request_id) > MAX_REQUEST_ID:
            raise RequestError(
                f"request: request_id must be at most {MAX_REQUEST_ID} characters, got "
                f"{len(request_id)}"
            )
        tolerance = _finite(data.get("tolerance", 0.1), "tolerance", kind)
        if not 0 < tolerance <= MAX_TOLERANCE_M:
            raise RequestError(f"{kind}: tolerance must be in (0, {MAX_TOLERANCE_M:g}] m")
        max_attempts = _integer(data.get("max_attempts", 10), "max_attempts", kind)
        if not 1 <= max_attempts <= MAX_ATTEMPTS:
            raise RequestError(f"{kind}: max_attempts must be 1…{MAX_ATTEMPTS}")
        adapt = data.get("adapt", True)
        if not isinstance(adapt, bool):
            raise RequestError(f"{kind}: adapt must be true or false, got {adapt!r}")
        seed = data.get("seed")
        if seed is not None and not 0 <= _integer(seed, "seed", kind) < 2**31:
            raise RequestError(f"{kind}: seed must be null or 0…2³¹−1, got {seed!r}")
        keep_evidence = data.get("keep_evidence", False)
        if not isinstance(keep_evidence, bool):
            raise RequestError(
                f"{kind}: keep_evidence must be true or false, got {keep_evidence!r}"
            )
        obstacles = None
        if data.get("obstacles") is not None:
            try:
                obstacles = ObstacleMap.from_dict(data["obstacles"], "obstacles")
            except (ValueError, TypeError, ObstacleMapError) as exc:
                raise RequestError(f"{kind}: {exc}") from exc
        return cls(
            request_id,
            _point(data["target"], "target", kind),
            tolerance,
            max_attempts,
            obstacles,
            adapt,
            seed,
            keep_evidence,
        )


@dataclass(frozen=True)
class CancelRequest:
    """Stop serving request `request_id` (on planner/cancel): the planner makes no further
    attempt, and a throw in flight stops within the driver's watchdog window (0.25 s) because
    the planner stops its heartbeat. The request's result then says "cancelled"."""

    request_id: str

    def encode(self) -> bytes:
        return json.dumps({"version": VERSION, "request_id": self.request_id}).encode()

    @classmethod
    def decode(cls, payload: bytes | str) -> CancelRequest:
        """Raises: RequestError naming the field that is wrong."""
        data = _load(payload, "cancel")
        _check_fields({"request_id"}, ("request_id",), data, "cancel")
        if not isinstance(data["request_id"], str):
            raise RequestError(f"cancel: request_id must be a string, got {data['request_id']!r}")
        return cls(data["request_id"])


@dataclass(frozen=True)
class Attempt:
    """What one attempt did.

    Attributes:
        number: 1, 2, … within the request. throw_id: the driver's throw (0: nothing thrown).
        condition: (x, y) the model was sampled for, m (the target, or shifted by adaptation).
        policy: the 15-D policy thrown, or None. predicted: its forward-model landing, or None.
        observed: where the tracker saw the ball land or stop, or None.
        error_m: distance from observed to the target, or None.
        outcome: how it ended. reason: detail for a failure ("" for a landing).
    """

    REQUIRED: ClassVar[tuple[str, ...]] = (
        "number",
        "throw_id",
        "condition",
        "policy",
        "predicted",
        "observed",
        "error_m",
        "outcome",
    )

    number: int
    throw_id: int
    condition: list[float]
    policy: list[float] | None
    predicted: list[float] | None
    observed: list[float] | None
    error_m: float | None
    outcome: AttemptOutcome
    reason: str = ""

    def summary(self) -> str:
        """One line for an operator's terminal: number, outcome, error, landing, reason."""
        error = "" if self.error_m is None else f"{self.error_m * 100:6.1f} cm"
        where = ""
        if self.observed is not None:
            where = f"landed ({self.observed[0]:+.2f}, {self.observed[1]:+.2f})"
        return (
            f"  attempt {self.number:>2}: {self.outcome:<16} {error:>9}  {where}"
            f"  {self.reason}".rstrip()
        )


@dataclass(frozen=True)
class AttemptReport:
    """An `Attempt` on planner/attempts, tagged with its request."""

    REQUIRED: ClassVar[tuple[str, ...]] = ("request_id", *Attempt.REQUIRED)

    request_id: str
    attempt: Attempt

    def encode(self) -> bytes:
        fields_ = {f.name: getattr(self.attempt, f.name) for f in fields(Attempt)}
        return json.dumps({"version": VERSION, "request_id": self.request_id, **fields_}).encode()

    @classmethod
    def decode(cls, payload: bytes | str) -> AttemptReport:
        """Raises: RequestError naming the field that is wrong."""
        data = _load(payload, "attempt")
        known = {"request_id", *(f.name for f in fields(Attempt))}
        _check_fields(known, cls.REQUIRED, data, "attempt")
        request_id = data.pop("request_id")
        if not isinstance(request_id, str):
            raise RequestError(f"attempt: request_id must be a string, got {request_id!r}")
        try:
            outcome = AttemptOutcome(data["outcome"])
        except ValueError as exc:
            raise RequestError(f"attempt: unknown outcome {data['outcome']!r}") from exc
        error = data["error_m"]
        attempt = Attempt(
            _integer(data["number"], "number", "attempt"),
            _integer(data["throw_id"], "throw_id", "attempt"),
            [*_point(data["condition"], "condition", "attempt")],
            _optional_points(data["policy"], 15, "policy", "attempt"),
            _optional_points(data["predicted"], 2, "predicted", "attempt"),
            _optional_points(data["observed"], 2, "observed", "attempt"),
            None if error is None else _finite(error, "error_m", "attempt"),
            outcome,
            str(data.get("reason", "")),
        )
        return cls(request_id, attempt)


@dataclass(frozen=True)
class RequestResult:
    """The one answer to a request, on planner/results.

    Attributes:
        request_id: the request's ("" when a request was too malformed to carry one).
        status: hit, miss (budget spent), cancelled, or error (refused or failed; see reason).
        attempts: how many attempts were made. hit_attempt: the number of the hit, or None.
        reason: why it missed or failed ("" for a hit).
    """

    REQUIRED: ClassVar[tuple[str, ...]] = ("request_id", "status")

    request_id: str
    status: RequestStatus
    attempts: int = 0
    hit_attempt: int | None = None
    reason: str = ""

    def encode(self) -> bytes:
        return json.dumps(
            {
                "version": VERSION,
                "request_id": self.request_id,
                "status": self.status,
                "attempts": self.attempts,
                "hit_attempt": self.hit_attempt,
                "reason": self.reason,
            }
        ).encode()

    def describe(self) -> str:
        """One line for an operator: "hit on attempt 2 of 2", "miss after 10 attempts: …"."""
        if self.status == RequestStatus.HIT:
            return f"hit on attempt {self.hit_attempt} of {self.attempts}"
        made = f" after {self.attempts} attempt{'s' if self.attempts != 1 else ''}"
        said = self.reason and self.reason != self.status  # a miss's reason may be just "miss"
        return f"{self.status}{made}" + (f": {self.reason}" if said else "")

    @classmethod
    def decode(cls, payload: bytes | str) -> RequestResult:
        """Raises: RequestError naming the field that is wrong."""
        data = _load(payload, "result")
        _check_fields({f.name for f in fields(cls)}, cls.REQUIRED, data, "result")
        if not isinstance(data["request_id"], str):
            raise RequestError(f"result: request_id must be a string, got {data['request_id']!r}")
        try:
            status = RequestStatus(data["status"])
        except ValueError as exc:
            raise RequestError(f"result: unknown status {data['status']!r}") from exc
        hit = data.get("hit_attempt")
        return cls(
            data["request_id"],
            status,
            _integer(data.get("attempts", 0), "attempts", "result"),
            None if hit is None else _integer(hit, "hit_attempt", "result"),
            str(data.get("reason", "")),
        )


# Bounds of an evidence message: the free-text fields and the notes on failures that gave no
# region (a request makes at most `MAX_ATTEMPTS` attempts).
MAX_TEXT = 1000
MAX_NOTES = MAX_ATTEMPTS
# What an inferred region can be inferred from.
EVIDENCE_SOURCES = (AttemptOutcome.BALL_BLOCKED, AttemptOutcome.ROBOT_COLLISION)


def _text(value: Any, field: str, kind: str) -> str:
    if not isinstance(value, str) or len(value) > MAX_TEXT:
        raise RequestError(f"{kind}: {field} must be a string of at most {MAX_TEXT} characters")
    return value


@dataclass(frozen=True)
class InferredRegion:
    """What one inferred obstacle region of an `EvidenceReport` was inferred from.

    Attributes:
        name: its box in the report's obstacle map ("inferred/…").
        source: the failure, "ball blocked" or "robot collision".
        request_id, attempt, throw_id: the attempt that failed.
        point: (x, y, z) m: where the tracker saw the ball stop (blocked), or the touching
            link's origin at the contact time (collision).
        detail: that attempt's reason.
        excluded: candidates kept out of the region so far: sampled ones whose flight passes
            through it (dropped, or moved out of it by a refining planner) and ones python-fcl
            refused for touching it.
    """

    REQUIRED: ClassVar[tuple[str, ...]] = (
        "name",
        "source",
        "request_id",
        "attempt",
        "throw_id",
        "point",
        "detail",
        "excluded",
    )

    name: str
    source: AttemptOutcome
    request_id: str
    attempt: int
    throw_id: int
    point: tuple[float, float, float]
    detail: str
    excluded: int = 0

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)} | {"point": list(self.point)}

    @classmethod
    def from_dict(cls, data: Any, kind: str) -> InferredRegion:
        """Raises: RequestError naming the field that is wrong."""
        if not isinstance(data, dict):
            raise RequestError(f"{kind}: a region must be a JSON object")
        _check_fields({f.name for f in fields(cls)}, cls.REQUIRED, data, kind)
        if data["source"] not in EVIDENCE_SOURCES:
            raise RequestError(
                f"{kind}: source must be one of {[str(s) for s in EVIDENCE_SOURCES]}, "
                f"got {data['source']!r}"
            )
        point = data["point"]
        if not isinstance(point, list) or len(point) != 3:
            raise RequestError(f"{kind}: point must be three numbers [x, y, z] in m")
        attempt = _integer(data["attempt"], "attempt", kind)
        throw_id = _integer(data["throw_id"], "throw_id", kind)
        excluded = _integer(data["excluded"], "excluded", kind)
        if attempt < 1 or throw_id < 0 or excluded < 0:
            raise RequestError(f"{kind}: attempt must be ≥ 1, throw_id and excluded ≥ 0")
        x, y, z = (_finite(v, "point", kind) for v in point)
        return cls(
            _text(data["name"], "name", kind),
            AttemptOutcome(data["source"]),
            _text(data["request_id"], "request_id", kind),
            attempt,
            throw_id,
            (x, y, z),
            _text(data["detail"], "detail", kind),
            excluded,
        )

    def summary(self) -> str:
        """One line for an operator's terminal: what it kept out, where, and from what."""
        what = "blocked" if self.source == AttemptOutcome.BALL_BLOCKED else "keep-out"
        x, y, z = self.point
        plural = "" if self.excluded == 1 else "s"
        return (
            f"kept {self.excluded} candidate{plural} out of the {what} region at "
            f"({x:+.2f}, {y:+.2f}, {z:.2f}) m  [{self.name}: attempt {self.attempt}, "
            f"{self.detail}]"
        )


@dataclass(frozen=True)
class EvidenceReport:
    """The obstacle evidence a planner holds, on planner/evidence: the regions it inferred from
    failed attempts, which it keeps its candidates out of (`gpn_hil.planning.evidence`).

    Sent before each `AttemptReport` of a request (as it stands after that attempt), at the
    start of a request that inherits kept evidence (attempt 0), and once after each
    `ClearEvidence` (request_id "", nothing in it).

    Attributes:
        request_id: the request it serves ("" for the answer to a `ClearEvidence`).
        attempt: the attempt it stands after (0: before the first).
        kept: the regions outlive the request (it asked for keep_evidence).
        obstacles: the inferred regions as an obstacle map, boxes named "inferred/…"; never
            the obstacles the planner was given.
        regions: what each box was inferred from, in the map's order.
        notes: failures that gave no region, and why.
    """

    REQUIRED: ClassVar[tuple[str, ...]] = ("request_id", "attempt", "obstacles", "regions")

    request_id: str
    attempt: int
    obstacles: ObstacleMap
    regions: tuple[InferredRegion, ...] = ()
    kept: bool = False
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = [box.name for box in self.obstacles.obstacles]
        if names != [region.name for region in self.regions]:
            raise RequestError("evidence: regions must name the map's boxes, in order")

    def encode(self) -> bytes:
        return json.dumps(
            {
                "version": VERSION,
                "request_id": self.request_id,
                "attempt": self.attempt,
                "kept": self.kept,
                "obstacles": self.obstacles.to_dict(),
                "regions": [region.to_dict() for region in self.regions],
                "notes": list(self.notes),
            }
        ).encode()

    @classmethod
    def decode(cls, payload: bytes | str) -> EvidenceReport:
        """Raises: RequestError naming the field that is wrong."""
        data = _load(payload, "evidence")
        _check_fields({f.name for f in fields(cls)}, cls.REQUIRED, data, "evidence")
        request_id = _text(data["request_id"], "request_id", "evidence")
        attempt = _integer(data["attempt"], "attempt", "evidence")
        if not 0 <= attempt <= MAX_ATTEMPTS:
            raise RequestError(f"evidence: attempt must be 0…{MAX_ATTEMPTS}")
        kept = data.get("kept", False)
        if not isinstance(kept, bool):
            raise RequestError(f"evidence: kept must be true or false, got {kept!r}")
        try:
            obstacles = ObstacleMap.from_dict(data["obstacles"], "evidence obstacles")
        except (ValueError, TypeError, ObstacleMapError) as exc:
            raise RequestError(f"evidence: {exc}") from exc
        entries, notes = data["regions"], data.get("notes", [])
        if not isinstance(entries, list) or not isinstance(notes, list):
            raise RequestError("evidence: regions and notes must be lists")
        if len(notes) > MAX_NOTES:
            raise RequestError(f"evidence: at most {MAX_NOTES} notes")
        regions = tuple(
            InferredRegion.from_dict(entry, f"evidence region {i}")
            for i, entry in enumerate(entries[: len(obstacles.obstacles) + 1])
        )
        return cls(
            request_id,
            attempt,
            obstacles,
            regions,
            kept,
            tuple(_text(note, "notes", "evidence") for note in notes),
        )

    def summary(self) -> list[str]:
        """Lines for an operator's terminal: one per region, then the notes."""
        if not self.regions and not self.notes:
            return ["  no obstacle evidence: no failure showed an obstacle"]
        lines = [f"  {region.summary()}" for region in self.regions]
        return lines + [f"  no region: {note}" for note in self.notes]


@dataclass(frozen=True)
class ClearEvidence:
    """Forget the obstacle evidence the planner kept across requests (on
    planner/evidence/clear: `{"version": 1}`). The planner answers with an empty
    `EvidenceReport` (request_id "") once it has; a request being served finishes first."""

    def encode(self) -> bytes:
        return json.dumps({"version": VERSION}).encode()

    @classmethod
    def decode(cls, payload: bytes | str) -> ClearEvidence:
        """Raises: RequestError naming the field that is wrong."""
        _check_fields(set(), (), _load(payload, "clear evidence"), "clear evidence")
        return cls()


def request_id_of(payload: bytes) -> str:
    """The request_id of a request that failed to decode, if it has a readable one (else "")."""
    try:
        data = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return ""
    request_id = data.get("request_id") if isinstance(data, dict) else None
    return request_id if isinstance(request_id, str) else ""
