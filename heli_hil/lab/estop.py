"""The remote E-stop (docs/estop.md): its bytes, signing them with an operator's Ed25519
key, and the rig's intake that verifies them in Zenoh's callback without ever blocking
the loop, as MAVLink 2 signs its messages (a key per sender, a 48-bit timestamp and an
order against replay).

The message is a fixed binary layout, big-endian (docs/estop.md, byte by byte):

    0   4  magic b"HEST"
    4   1  version (1)
    5   1  R: the rig's name length (1-63)
    6   1  O: the operator's name length (1-63)
    7   1  flags (0)
    8   6  timestamp, unsigned 48 bits: units of 10 us since 2015-01-01T00:00:00Z (MAVLink 2)
    14  8  counter, unsigned 64 bits
    22  R  the rig's name (ASCII, service.rig)
    22+R O  the operator's name (the CN of their certificate)
    22+R+O 64  Ed25519 signature over bytes 0 to 22+R+O

The intake takes a message only when, in this order: it is within the rate limit (a
flood is dropped unread), it parses, it names this rig, its operator is one of the
trusted ones, its signature verifies with that operator's key, it is not older than
`estop.max_age_s` (nor that far ahead), it was signed after this run started, and its
(timestamp, counter) is past the last one taken from that operator. Everything else is
refused and counted by reason.
"""

from __future__ import annotations

import re
import struct
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.x509.oid import NameOID

from heli_hil.config import Config
from heli_hil.errors import HeliError
from heli_hil.safety import SafetyFault
from heli_hil.telemetry import key

MAGIC = b"HEST"
VERSION = 1
HEADER = struct.Struct(">4sBBBB6sQ")  # magic, version, R, O, flags, timestamp, counter
SIG_LEN = 64
NAME = re.compile(r"[A-Za-z0-9_.-]{1,63}")  # whole names only: fullmatch
MAX_LEN = HEADER.size + 63 + 63 + SIG_LEN  # 212: anything longer is malformed unread
EPOCH_2015 = 1420070400.0  # 2015-01-01T00:00:00Z, MAVLink 2's timestamp origin, Unix s
TICK_S = 1e-5  # the timestamp's unit
TS_MAX = (1 << 48) - 1
OPERATOR_OU = "operator"
REASONS = (
    "flood", "malformed", "wrong_rig", "unknown_operator", "bad_signature", "stale", "replayed",
)  # fmt: skip


class EstopError(HeliError, ValueError):
    """A certificate, key or message that cannot be used, in one line."""


@dataclass(frozen=True)
class Estop:
    """One E-stop: for `rig`, by `operator`, at `timestamp` (10 us since 2015) with
    `counter` (their order within one timestamp and across)."""

    rig: str
    operator: str
    timestamp: int
    counter: int

    def body(self) -> bytes:
        """The signed bytes (0 to 22+R+O of the layout)."""
        for what, name in (("rig", self.rig), ("operator", self.operator)):
            if not NAME.fullmatch(name):
                raise EstopError(f"{what} name {name!r}: 1-63 of A-Z a-z 0-9 _ . -")
        if not 0 <= self.timestamp <= TS_MAX or not 0 <= self.counter < 1 << 64:
            raise EstopError("timestamp or counter out of range")
        r, o = self.rig.encode(), self.operator.encode()
        ts = self.timestamp.to_bytes(6, "big")
        return HEADER.pack(MAGIC, VERSION, len(r), len(o), 0, ts, self.counter) + r + o

    @property
    def unix_s(self) -> float:
        return EPOCH_2015 + self.timestamp * TICK_S


def timestamp_now(now: float | None = None) -> int:
    """Wall-clock time as the message's timestamp (10 us since 2015-01-01)."""
    return round(((time.time() if now is None else now) - EPOCH_2015) / TICK_S)


def sign(estop: Estop, signer: Ed25519PrivateKey) -> bytes:
    """The message: the body and its Ed25519 signature."""
    body = estop.body()
    return body + signer.sign(body)


def parse(data: bytes) -> tuple[Estop, bytes, bytes]:
    """(the E-stop, its signed body, its signature); EstopError when it is not one."""
    if not HEADER.size + 2 + SIG_LEN <= len(data) <= MAX_LEN:
        raise EstopError(f"{len(data)} bytes is no E-stop's length")
    magic, version, r, o, flags, ts, counter = HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION or flags != 0:
        raise EstopError("not an E-stop of version 1")
    end = HEADER.size + r + o
    if not (1 <= r <= 63 and 1 <= o <= 63) or len(data) != end + SIG_LEN:
        raise EstopError("name lengths do not match the message's length")
    try:
        rig = data[HEADER.size : HEADER.size + r].decode("ascii")
        operator = data[HEADER.size + r : end].decode("ascii")
    except UnicodeDecodeError:
        raise EstopError("names are not ASCII") from None
    if not (NAME.fullmatch(rig) and NAME.fullmatch(operator)):
        raise EstopError("names hold characters outside A-Z a-z 0-9 _ . -")
    return Estop(rig, operator, int.from_bytes(ts, "big"), counter), data[:end], data[end:]


# -- certificates --------------------------------------------------------------------
def load_certificate(path: Path) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except OSError as exc:
        raise EstopError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except ValueError:
        raise EstopError(f"{path}: not a PEM certificate") from None


def load_signing_key(path: Path) -> Ed25519PrivateKey:
    """An operator's Ed25519 private key (PKCS#8 PEM, unencrypted)."""
    try:
        signer = serialization.load_pem_private_key(path.read_bytes(), password=None)
    except OSError as exc:
        raise EstopError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, TypeError):
        raise EstopError(f"{path}: not an unencrypted PEM private key") from None
    if not isinstance(signer, Ed25519PrivateKey):
        raise EstopError(f"{path}: not an Ed25519 key (an E-stop is signed with Ed25519)")
    return signer


def _attr(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> str:
    values = cert.subject.get_attributes_for_oid(oid)
    return str(values[0].value) if values else ""


Operators = dict[str, Ed25519PublicKey]  # the trusted operators' signing keys, by name


def operator_of(
    cert: x509.Certificate, ca: x509.Certificate, where: Path
) -> tuple[str, Ed25519PublicKey]:
    """(name, signing key) of an operator's certificate: issued by the lab CA (its
    signature checks), valid now, OU=operator, with an Ed25519 key; EstopError if not."""
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise EstopError(f"{where}: not issued by the lab CA") from None
    now = datetime.now(UTC)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise EstopError(f"{where}: not valid now (valid {cert.not_valid_before_utc:%Y-%m-%d} "
                         f"to {cert.not_valid_after_utc:%Y-%m-%d})")  # fmt: skip
    ou = _attr(cert, NameOID.ORGANIZATIONAL_UNIT_NAME)
    if ou != OPERATOR_OU:
        raise EstopError(f"{where}: OU={ou or '(none)'}, not an operator's certificate")
    public = cert.public_key()
    if not isinstance(public, Ed25519PublicKey):
        raise EstopError(f"{where}: its key is not Ed25519 (give the operator's .sign.pem)")
    name = _attr(cert, NameOID.COMMON_NAME)
    if not NAME.fullmatch(name):
        raise EstopError(f"{where}: CN {name!r} is no operator name")
    return name, public


def certificate_files(paths: Iterable[Path]) -> list[Path]:
    """The files given, and the *.pem of the folders given."""
    files: list[Path] = []
    for p in paths:
        files += sorted(p.glob("*.pem")) if p.is_dir() else [p]
    return files


def trusted_operators(paths: Iterable[Path], ca_path: Path) -> tuple[Operators, list[str]]:
    """The operators to take an E-stop from, by name, from their certificates (files or
    folders of *.pem) checked against the lab CA; and a note for each file skipped. A
    folder's certificate with a key other than Ed25519 (a TLS certificate of ECDSA) is
    skipped when the same operator's Ed25519 one is there; a file named alone must be
    an operator's."""
    ca = load_certificate(ca_path)
    operators: dict[str, Ed25519PublicKey] = {}
    notes: list[str] = []
    given = list(paths)
    for f in certificate_files(given):
        named = f in given
        try:
            name, public = operator_of(load_certificate(f), ca, f)
        except EstopError as exc:
            if named:
                raise
            notes.append(str(exc))
            continue
        operators[name] = public
    if not operators:
        raise EstopError(f"no operator certificate issued by {ca_path} in "
                         f"{', '.join(map(str, given)) or 'estop.operators (empty)'}")  # fmt: skip
    return operators, notes


# -- the rig's intake ----------------------------------------------------------------
class TokenBucket:
    """At most `rate` a second on average, `burst` at once: the flood guard, before
    any parsing or signature check."""

    def __init__(self, rate: float, burst: int):
        self.rate, self.burst = rate, float(burst)
        self.tokens, self.t = float(burst), time.monotonic()

    def take(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + max(0.0, now - self.t) * self.rate)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


@dataclass(frozen=True)
class Taken:
    """An E-stop the intake took: who sent it, and when it arrived (time.monotonic)."""

    estop: Estop
    arrived: float


class Intake:
    """The rig's E-stop intake: `offer` is Zenoh's callback (bounded work, never a
    wait); the loop reads `taken` (the latch, set once) each cycle. `refused` counts the
    refusals by reason (REASONS)."""

    def __init__(self, rig: str, operators: dict[str, Ed25519PublicKey], *,
                 max_age_s: float, rate_hz: float, burst: int,
                 started: float | None = None):  # fmt: skip
        self.rig, self.operators, self.max_age_s = rig, operators, max_age_s
        self.started = time.time() if started is None else started  # this run's start, wall s
        self.bucket = TokenBucket(rate_hz, burst)
        self.refused = dict.fromkeys(REASONS, 0)
        self.accepted = 0
        self.last_refusal = ""
        self.taken: Taken | None = None
        self._last: dict[str, tuple[int, int]] = {}  # operator: (timestamp, counter) taken
        self._lock = threading.Lock()  # Zenoh may call from more than one thread

    def offer(self, data: bytes | zenoh.ZBytes, now: float | None = None,
              wall: float | None = None) -> bool:  # fmt: skip
        """Take or refuse one message (a Zenoh payload is copied only once it is within
        the rate limit and the length); True when it was taken."""
        arrived = time.monotonic() if now is None else now
        with self._lock:
            reason = self._check(data, arrived, time.time() if wall is None else wall)
            if reason is not None:
                self.refused[reason[0]] += 1
                self.last_refusal = reason[1]
                return False
            return True

    def _check(
        self, data: bytes | zenoh.ZBytes, arrived: float, wall: float
    ) -> tuple[str, str] | None:
        if not self.bucket.take(arrived):
            return "flood", "over the rate limit"
        if len(data) > MAX_LEN:
            return "malformed", f"{len(data)} bytes is no E-stop's length"
        try:
            e, body, sig = parse(data if isinstance(data, bytes) else data.to_bytes())
        except EstopError as exc:
            return "malformed", str(exc)
        if e.rig != self.rig:
            return "wrong_rig", f"for rig {e.rig!r}"
        public = self.operators.get(e.operator)
        if public is None:
            return "unknown_operator", f"operator {e.operator!r} is not trusted"
        try:
            public.verify(sig, body)
        except InvalidSignature:
            return "bad_signature", f"signature of {e.operator!r} does not verify"
        age = wall - e.unix_s
        if abs(age) > self.max_age_s:
            return "stale", f"{age:+.1f} s old (estop.max_age_s {self.max_age_s:g})"
        if e.unix_s < self.started:
            return "replayed", "signed before this run started"
        order = (e.timestamp, e.counter)
        if order <= self._last.get(e.operator, (-1, -1)):
            return "replayed", f"not newer than the last of {e.operator!r}"
        self._last[e.operator] = order
        self.accepted += 1
        if self.taken is None:
            self.taken = Taken(e, arrived)
        return None

    def report(self) -> dict[str, object]:
        """The status stream's `estop` (docs/telemetry.md)."""
        taken = self.taken
        return {
            "accepted": self.accepted,
            "refused": dict(self.refused),
            "last_refusal": self.last_refusal,
            "taken_monotonic_s": 0.0 if taken is None else taken.arrived,
        }


# -- the loop's gate -----------------------------------------------------------------
class RemoteEstop(SafetyFault):
    """An operator's E-stop ended the run; the rig latches the stop (`latch`)."""

    latch = True


class EstopGate:
    """The remote E-stop as a gate of the cycle (heli_hil.cycle): Zenoh's callback
    offers each put on heli/<rig>/estop to the intake; the gate reads its latch."""

    name = "estop"

    def __init__(self, intake: Intake, session: zenoh.Session):
        self.intake = intake
        self._sub = session.declare_subscriber(
            key(intake.rig, "estop"), lambda s: intake.offer(s.payload)
        )

    @classmethod
    def from_config(cls, cfg: Config, session: zenoh.Session,
                    operators: dict[str, Ed25519PublicKey]) -> EstopGate:  # fmt: skip
        e = cfg.estop
        intake = Intake(cfg.service.rig, operators, max_age_s=e.max_age_s, rate_hz=e.rate_hz,
                        burst=e.burst)  # fmt: skip
        return cls(intake, session)

    def gate(self, t: float) -> None:
        taken = self.intake.taken
        if taken is not None:
            raise RemoteEstop(f"remote E-stop by {taken.estop.operator} at t={t:.3f} s")

    def report(self) -> dict[str, object]:
        return self.intake.report()

    def notes(self) -> list[str]:
        """The E-stops this run refused, by reason, and the last one's why."""
        i = self.intake
        if not (n := sum(i.refused.values())):
            return []
        by = ", ".join(f"{k} {v}" for k, v in i.refused.items() if v)
        return [f"E-stop: refused {n} message(s) ({by}); the last: {i.last_refusal}"]

    def close(self) -> None:
        self._sub.undeclare()


def send(session: zenoh.Session, message: bytes, rig: str) -> None:
    """Put one E-stop on the rig's key, reliably (it must arrive)."""
    session.put(key(rig, "estop"), message, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME, express=True)  # fmt: skip
