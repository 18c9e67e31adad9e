"""Tello SDK 2.0 text codec, pure: command datagrams <-> `Command`, and the 10 Hz state string <-> `StateReport`.

Commands are ASCII words with integer arguments (`rc a b c d`, `forward 50`, `battery?`). `parse_command`
checks the word, the arity and the SDK 2.0 ranges and raises `InputError` naming the culprit; a Tello answers
those with `error`. The state string is the SDK's `mid:…;x:…;…;agz:…;\\r\\n` (units as the SDK: cm, dm/s, °,
cm/s², metres for baro, seconds for time).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from planner.errors import InputError

MAX_DATAGRAM = 1024  # djitellopy reads 1024 bytes; longer commands are not Tello commands

NO_ARG_WORDS = frozenset({"command", "takeoff", "land", "emergency", "stop", "keepalive"})
READ_WORDS = frozenset({"battery?", "speed?", "time?", "height?", "wifi?", "sdk?", "sn?"})
MOVE_WORDS = frozenset({"up", "down", "left", "right", "forward", "back"})
TURN_WORDS = frozenset({"cw", "ccw"})
FLIP_DIRECTIONS = frozenset({"l", "r", "f", "b"})
RC_FIELDS = ("a", "b", "c", "d")  # a = +right, b = +forward, c = +up, d = +clockwise
GO_FIELDS = ("x", "y", "z", "speed")  # body frame cm: x forward, y left, z up; speed cm/s

#  word -> (argument names, inclusive range of each)
_RANGES: dict[str, tuple[tuple[str, ...], tuple[int, int]]] = {
    "rc": (RC_FIELDS, (-100, 100)),
    "speed": (("speed",), (10, 100)),
    **{w: (("distance",), (20, 500)) for w in MOVE_WORDS},
    **{w: (("angle",), (1, 360)) for w in TURN_WORDS},
}


@dataclass(frozen=True)
class Command:
    """One parsed SDK command: the word (`rc`, `forward`, `battery?`, …) and its arguments (ints; flip: a letter)."""

    word: str
    args: tuple[int | str, ...] = ()

    def encode(self) -> bytes:
        """The datagram a controller sends for this command."""
        return " ".join([self.word, *map(str, self.args)]).encode("ascii")


def format_rc(a: int, b: int, c: int, d: int) -> bytes:
    """`rc a b c d` as sent on the wire (a = +right, b = +forward, c = +up, d = +clockwise, each −100…100)."""
    return Command("rc", (int(a), int(b), int(c), int(d))).encode()


def _ints(word: str, names: tuple[str, ...], tokens: list[str]) -> tuple[int, ...]:
    if len(tokens) != len(names):
        raise InputError(f"tello command {word!r}: expected {len(names)} argument(s) {names}, got {len(tokens)}")
    out = []
    for name, tok in zip(names, tokens, strict=True):
        try:
            out.append(int(tok, 10))
        except ValueError:
            raise InputError(f"tello command {word!r}: argument {name!r} must be an integer, got {tok!r}") from None
    return tuple(out)


def _check_range(word: str, names: tuple[str, ...], values: tuple[int, ...], lo: int, hi: int) -> None:
    for name, value in zip(names, values, strict=True):
        if not lo <= value <= hi:
            raise InputError(f"tello command {word!r}: argument {name!r}={value} out of range {lo}..{hi}")


def parse_command(data: bytes) -> Command:
    """Parse one command datagram; raise `InputError` naming the word or argument a Tello would refuse."""
    if len(data) > MAX_DATAGRAM:
        raise InputError(f"tello command: datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise InputError("tello command: datagram is not ASCII text") from None
    tokens = text.split()
    if not tokens:
        raise InputError("tello command: empty datagram")
    word, rest = tokens[0].lower(), tokens[1:]
    if word in NO_ARG_WORDS or word in READ_WORDS:
        if rest:
            raise InputError(f"tello command {word!r}: takes no argument, got {rest}")
        return Command(word)
    if word in _RANGES:
        names, (lo, hi) = _RANGES[word]
        values = _ints(word, names, rest)
        _check_range(word, names, values, lo, hi)
        return Command(word, values)
    if word == "go":
        values = _ints(word, GO_FIELDS, rest)
        _check_range(word, GO_FIELDS[:3], values[:3], -500, 500)
        _check_range(word, GO_FIELDS[3:], values[3:], 10, 100)
        if all(abs(v) <= 20 for v in values[:3]):
            raise InputError(f"tello command 'go': x, y, z {values[:3]} are all within ±20 cm")
        return Command(word, values)
    if word == "flip":
        if len(rest) != 1 or rest[0] not in FLIP_DIRECTIONS:
            raise InputError(f"tello command 'flip': direction must be one of l r f b, got {rest}")
        return Command(word, (rest[0],))
    raise InputError(f"tello command: unknown word {tokens[0][:32]!r}")


@dataclass(frozen=True)
class StateReport:
    """One Tello state string (SDK 2.0 p. 7). Units as on the wire.

    pitch, roll, yaw : deg (yaw CW-positive, zeroed at power-on, ±180)
    vgx, vgy, vgz    : ground speed in the power-on frame (x forward, y right, z down) [dm/s]
    templ, temph     : °C;  tof, h : cm;  bat : %;  baro : m;  time : motor-on s
    agx, agy, agz    : specific force in the body frame (forward, right, down) [mg ≈ cm/s²]; agz ≈ −1000 at rest
    mid, x, y, z, mpry : mission-pad fields; −2 / −200 when pads are off
    """

    pitch: int = 0
    roll: int = 0
    yaw: int = 0
    vgx: int = 0
    vgy: int = 0
    vgz: int = 0
    templ: int = 60
    temph: int = 63
    tof: int = 10
    h: int = 0
    bat: int = 100
    baro: float = 100.0
    time: int = 0
    agx: float = 0.0
    agy: float = 0.0
    agz: float = -1000.0
    mid: int = -2
    x: int = -200
    y: int = -200
    z: int = -200
    mpry: tuple[int, int, int] = (0, 0, 0)

    def encode(self) -> bytes:
        """The state datagram, in the SDK's field order and number formats."""
        m = self.mpry
        return (
            f"mid:{self.mid};x:{self.x};y:{self.y};z:{self.z};mpry:{m[0]},{m[1]},{m[2]};"
            f"pitch:{self.pitch};roll:{self.roll};yaw:{self.yaw};vgx:{self.vgx};vgy:{self.vgy};vgz:{self.vgz};"
            f"templ:{self.templ};temph:{self.temph};tof:{self.tof};h:{self.h};bat:{self.bat};baro:{self.baro:.2f};"
            f"time:{self.time};agx:{self.agx:.2f};agy:{self.agy:.2f};agz:{self.agz:.2f};\r\n"
        ).encode("ascii")


_STATE_TYPES = {f.name: f.type for f in fields(StateReport)}


def parse_state(data: bytes) -> StateReport:
    """Parse a state datagram; raise `InputError` naming a missing or malformed field."""
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise InputError("tello state: datagram is not ASCII text") from None
    pairs = dict(item.split(":", 1) for item in text.split(";") if ":" in item)
    values: dict[str, object] = {}
    for name, kind in _STATE_TYPES.items():
        if name not in pairs:
            raise InputError(f"tello state: field {name!r} missing")
        raw = pairs[name]
        try:
            if name == "mpry":
                values[name] = tuple(int(v) for v in raw.split(","))
                if len(values[name]) != 3:  # type: ignore[arg-type]
                    raise ValueError
            else:
                values[name] = float(raw) if kind == "float" else int(raw)
        except ValueError:
            raise InputError(f"tello state: field {name!r} malformed: {raw!r}") from None
    return StateReport(**values)  # type: ignore[arg-type]
