"""The operator link's messages, defined once (issue 15): the target's C codec
(``templates/pllc_link.*.jinja``) and the host's (:mod:`pll_codegen.link`) are both made
from these tables.

Why a table of ours and not a ``.proto`` with nanopb: every message is a handful of
fixed-width integers, the same fixed-width integers the controller's ABI
(:mod:`pll_codegen.abi`) already defines once, in the same way; a fixed little-endian
layout needs no varint decoder on the target (none of nanopb's code, no protoc in the
build), decodes in constant time, and gives every message a fixed length that the
decoder checks. What a protobuf schema would add, optional and repeated fields and
evolution by field numbers, the protocol version byte covers for a link whose two ends
are generated together.

A frame on the wire::

    COBS( version u8 | seq u8 | code u8 | body | CRC-32 of the preceding bytes, LE u32 ) 0x00

COBS (consistent-overhead byte stuffing) leaves 0x00 as the only delimiter, so a receiver
finds the next frame after any loss; the CRC is CRC-32 (IEEE 802.3, reflected, as
``zlib.crc32``). The body of each message has a fixed length; a frame whose length,
version, code or CRC is wrong is counted and dropped, never acted on. Every command is
answered by ``result`` (accepted, or refused with a reason from :data:`RESULTS`) with the
command's code and sequence number; ``info`` and ``status`` then send their reply.
"""
from __future__ import annotations

from typing import NamedTuple

__all__ = ["PROTOCOL_VERSION", "LField", "Message", "MESSAGES", "BY_NAME", "BY_CODE", "RESULTS", "RESULT_CODES",
           "CTYPES", "HEADER_BYTES", "CRC_BYTES", "body_size", "frame_max"]

#: the protocol's version: the first byte of every frame; a frame of another version is refused
PROTOCOL_VERSION = 1
#: version, seq, code
HEADER_BYTES = 3
CRC_BYTES = 4

#: field type -> (C type, bytes, signed)
CTYPES = {"u8": ("uint8_t", 1, False), "u16": ("uint16_t", 2, False), "u32": ("uint32_t", 4, False),
          "i32": ("int32_t", 4, True)}


class LField(NamedTuple):
    """One field of a message body: its wire type, unit and format (``Q16``: the value
    times 65536; ``bam``: a binary angle, 2^32 = 360 deg, signed), and its meaning."""
    name: str
    type: str
    unit: str
    fmt: str
    doc: str


class Message(NamedTuple):
    """A message: ``cmd`` (host -> target) or ``reply`` (target -> host)."""
    name: str
    code: int
    direction: str
    fields: tuple
    doc: str


#: a command's result (the ``result`` reply): (name, code, meaning)
RESULTS = (
    ("ok", 0, "accepted"),
    ("bad_length", 1, "the body's length is not the message's"),
    ("unknown", 2, "no command has this code"),
    ("out_of_range", 3, "a value outside its limits (set_power: P or |Q| beyond its limits, a set point "
                        "without a steady state, a PCC voltage outside the grid code's first stages or a "
                        "current above 80 % of the trip)"),
    ("wrong_state", 4, "not in this state (enable while in FAULT: acknowledge first)"),
    ("busy", 5, "the previous command has not been taken by the controller yet"),
)
RESULT_CODES = {name: code for name, code, _ in RESULTS}

_F = LField
#: the estimates and references that status_reply and sample both carry
_ESTIMATES = (
        _F("f_hat", "i32", "Hz", "Q16", "frequency estimate"),
        _F("vg_hat", "i32", "V", "Q16", "grid-voltage amplitude estimate"),
        _F("e_phi", "i32", "deg", "bam", "phase-error estimate"),
        _F("id", "i32", "A", "Q16", "converter current, d (the controller's frame)"),
        _F("iq", "i32", "A", "Q16", "converter current, q"),
        _F("id_ref", "i32", "A", "Q16", "d current reference"),
        _F("iq_ref", "i32", "A", "Q16", "q current reference"),
        _F("vdc", "i32", "V", "Q16", "DC-link voltage"),
)
MESSAGES = (
    Message("info", 0x01, "cmd", (), "the firmware's identity (reply: info_reply)"),
    Message("status", 0x02, "cmd", (), "the controller's state (reply: status_reply)"),
    Message("enable", 0x03, "cmd", (), "operator enable (ORed with the enable pin)"),
    Message("disable", 0x04, "cmd", (), "operator disable: RUN ramps down (STOP), then READY"),
    Message("set_power", 0x05, "cmd", (
        _F("p_w", "i32", "W", "", "active power reference at the PCC"),
        _F("q_var", "i32", "var", "", "reactive power reference at the PCC"),
        _F("ramp_w_s", "u32", "W/s", "", "rate at which the set point moves to the new values (var/s for Q); "
                                         "0: a step"),
    ), "new power references, taken at a control period's boundary"),
    Message("ack", 0x06, "cmd", (), "fault acknowledge: FAULT -> READY when no fault is present"),
    Message("stream", 0x07, "cmd", (
        _F("decimation", "u16", "periods", "", "one sample every this many control periods; 0 stops"),
    ), "telemetry samples (reply: sample, until stopped)"),
    Message("impedance", 0x08, "cmd", (), "the grid impedance in use and its identification's outcome (reply: "
                                          "impedance_reply)"),
    Message("result", 0x80, "reply", (
        _F("command", "u8", "", "", "the code of the command answered"),
        _F("result", "u8", "", "", "RESULTS: 0 accepted, else the reason of the refusal"),
    ), "every command's answer"),
    Message("info_reply", 0x81, "reply", (
        _F("fw_version", "u32", "", "", "firmware version, major << 16 | minor << 8 | patch"),
        _F("protocol", "u8", "", "", "PROTOCOL_VERSION of the firmware"),
        _F("config_digest", "u32", "", "", "first 32 bits of the SHA-256 of the configuration"),
        _F("build", "u32", "", "", "first 32 bits of the SHA-256 of the generated sources"),
        _F("f_pwm_hz", "u32", "Hz", "", "control (PWM) frequency"),
    ), "the answer to info"),
    Message("status_reply", 0x82, "reply", (
        _F("state", "u8", "", "", "abi.STATES code"),
        _F("fault", "u32", "", "", "fault word (abi.FAULTS bits)"),
        _F("reset_cause", "u32", "", "", "RCC_CSR at the last boot"),
        *_ESTIMATES,
        _F("p_ref_w", "i32", "W", "", "the active power reference in force"),
        _F("q_ref_var", "i32", "var", "", "the reactive power reference in force"),
        _F("sync_tries", "u16", "", "", "synchronisation attempts"),
        _F("isr_count", "u32", "", "", "control periods since the boot"),
        _F("bad_frames", "u16", "", "", "frames dropped (COBS, length, version or CRC)"),
    ), "the answer to status"),
    Message("sample", 0x87, "reply", (
        _F("index", "u32", "", "", "control period of the sample (a gap: samples lost)"),
        _F("state", "u8", "", "", "abi.STATES code"),
        _F("fault", "u32", "", "", "fault word"),
        *_ESTIMATES,
    ), "one telemetry sample of the stream"),
    Message("impedance_reply", 0x88, "reply", (
        _F("zg_state", "u8", "", "", "abi.ZG_STATES code: the identification's outcome"),
        _F("rg_hat", "i32", "ohm", "Q16", "grid resistance in use (the configured, or the identified)"),
        _F("lg_hat", "i32", "H", "Q24", "grid inductance in use"),
    ), "the answer to impedance"),
)
BY_NAME = {m.name: m for m in MESSAGES}
BY_CODE = {m.code: m for m in MESSAGES}


def body_size(msg: Message) -> int:
    """The body's length in bytes."""
    return sum(CTYPES[f.type][1] for f in msg.fields)


def frame_max() -> int:
    """The longest frame on the wire: COBS adds one byte per 254 and the leading one,
    plus the delimiter."""
    n = HEADER_BYTES + max(body_size(m) for m in MESSAGES) + CRC_BYTES
    return n + n // 254 + 2


def _check() -> None:
    codes = [m.code for m in MESSAGES]
    assert len(set(codes)) == len(codes) and len(BY_NAME) == len(MESSAGES)
    for m in MESSAGES:
        assert (m.direction == "cmd") == (m.code < 0x80), m.name
        assert all(f.type in CTYPES for f in m.fields), m.name
        assert len({f.name for f in m.fields}) == len(m.fields), m.name
    assert len(set(RESULT_CODES.values())) == len(RESULTS)


_check()
