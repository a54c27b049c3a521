"""The host's side of the operator link: frames of :mod:`pll_codegen.link_schema`
encoded and decoded (COBS by the ``cobs`` package, CRC-32 by ``zlib``), and
:class:`Link`, a client over any byte port with pyserial's ``write`` and ``read``.

>>> frame = encode("set_power", 7, p_w=600, q_var=0, ramp_w_s=2000)
>>> frame[-1], decode(frame).values["p_w"]
(0, 600)
>>> decode(frame[:4] + bytes([frame[4] ^ 0x10]) + frame[5:])   # one bit flipped
Traceback (most recent call last):
...
pll_codegen.link.FrameError: the CRC does not match (a corrupted frame)
"""
from __future__ import annotations

import math
import struct
import time
import zlib
from dataclasses import dataclass

from cobs import cobs

from . import abi
from .link_schema import (BY_CODE, BY_NAME, CRC_BYTES, CTYPES, HEADER_BYTES, PROTOCOL_VERSION, RESULTS,
                          body_size, frame_max)

__all__ = ["FrameError", "LinkError", "Refused", "Decoded", "encode", "decode", "physical", "Link"]

_FMT = {"u8": "B", "u16": "H", "u32": "I", "i32": "i"}
_RESULT_NAMES = {code: name for name, code, _ in RESULTS}


class FrameError(ValueError):
    """A frame that is not one: its COBS, length, version, code or CRC is wrong."""


class LinkError(RuntimeError):
    """The link failed: no answer in time, or an answer that does not belong."""


class Refused(LinkError):
    """The target refused a command; ``reason`` is a name of :data:`link_schema.RESULTS`."""

    def __init__(self, command: str, reason: str):
        self.command, self.reason = command, reason
        doc = next(d for n, _, d in RESULTS if n == reason) if reason in _RESULT_NAMES.values() else ""
        super().__init__(f"{command}: refused, {reason}" + (f" ({doc})" if doc else ""))


@dataclass(frozen=True)
class Decoded:
    """A decoded frame: the message's name, the sequence number and the raw field values."""
    name: str
    seq: int
    values: dict


def _struct(name: str) -> struct.Struct:
    return struct.Struct("<" + "".join(_FMT[f.type] for f in BY_NAME[name].fields))


def encode(name: str, seq: int, **values: int) -> bytes:
    """The frame of message ``name`` with its delimiter. Every field must be given, as an
    integer in its type's range."""
    msg = BY_NAME.get(name)
    if msg is None:
        raise ValueError(f"message {name!r}: no such message (known: {', '.join(BY_NAME)})")
    names = [f.name for f in msg.fields]
    if sorted(values) != sorted(names):
        raise ValueError(f"message {name!r}: fields {sorted(values)} given, {names} needed")
    for f in msg.fields:
        v = values[f.name]
        _, nbytes, signed = CTYPES[f.type]
        lo, hi = (-(1 << (8 * nbytes - 1)), (1 << (8 * nbytes - 1)) - 1) if signed else (0, (1 << (8 * nbytes)) - 1)
        if not isinstance(v, int) or not lo <= v <= hi:
            raise ValueError(f"message {name!r}: field {f.name} = {v!r} is not a {f.type} ({lo}..{hi})")
    if not 0 <= seq <= 255:
        raise ValueError(f"sequence number {seq!r} is not 0..255")
    payload = bytes((PROTOCOL_VERSION, seq, msg.code)) + _struct(name).pack(*(values[n] for n in names))
    return cobs.encode(payload + struct.pack("<I", zlib.crc32(payload))) + b"\x00"


def decode(frame: bytes) -> Decoded:
    """The message in ``frame`` (with or without its trailing delimiter).

    Raises
    ------
    FrameError
        With the reason, when the frame is not a valid one.
    """
    if frame.endswith(b"\x00"):
        frame = frame[:-1]
    if len(frame) > frame_max():
        raise FrameError(f"{len(frame)} bytes: longer than any frame ({frame_max()})")
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as e:
        raise FrameError(f"not a COBS frame ({e})") from None
    if len(raw) < HEADER_BYTES + CRC_BYTES:
        raise FrameError(f"{len(raw)} bytes: shorter than a header and a CRC")
    payload, crc = raw[:-CRC_BYTES], struct.unpack("<I", raw[-CRC_BYTES:])[0]
    if zlib.crc32(payload) != crc:
        raise FrameError("the CRC does not match (a corrupted frame)")
    version, seq, code = payload[0], payload[1], payload[2]
    if version != PROTOCOL_VERSION:
        raise FrameError(f"protocol version {version}, this host speaks {PROTOCOL_VERSION}")
    msg = BY_CODE.get(code)
    if msg is None:
        raise FrameError(f"no message has the code 0x{code:02x}")
    body = payload[HEADER_BYTES:]
    if len(body) != body_size(msg):
        raise FrameError(f"{msg.name}: a body of {len(body)} bytes, the message has {body_size(msg)}")
    vals = _struct(msg.name).unpack(body)
    return Decoded(msg.name, seq, {f.name: v for f, v in zip(msg.fields, vals)})


def physical(d: Decoded) -> dict:
    """The values of a decoded reply in their units (``Q16`` fields divided by 65536,
    binary angles in degrees, ``state`` and ``fault`` by name)."""
    out = {}
    for f in BY_NAME[d.name].fields:
        v = d.values[f.name]
        if f.fmt == "Q16":
            v = v / 65536.0
        elif f.fmt == "Q24":
            v = v / 16777216.0
        elif f.fmt == "bam":
            v = v * 180.0 / 2.0 ** 31
        out[f.name] = v
    if "zg_state" in out:
        z = out["zg_state"]
        out["zg_state"] = abi.ZG_STATES[z][0] if z < len(abi.ZG_STATES) else f"?{z}"
    if "state" in out:
        out["state"] = abi.STATES[out["state"]][0] if out["state"] < len(abi.STATES) else f"?{out['state']}"
    if "fault" in out:
        out["fault"] = [n for bit, n in abi.FAULT_NAMES.items() if d.values["fault"] & bit]
    if "result" in out:
        out["result"] = _RESULT_NAMES.get(out["result"], f"?{out['result']}")
    return out


class Link:
    """A client of the operator link over ``port`` (an object with ``write(bytes)`` and
    ``read(n) -> bytes`` that returns what arrived within its timeout, as
    ``serial.Serial``). Each command waits ``timeout`` [s] for its ``result``; a refusal
    raises :class:`Refused` with the reason."""

    def __init__(self, port, timeout: float = 0.5):
        self.port, self.timeout = port, timeout
        self.seq = 0
        self.rx = bytearray()
        self.dropped = 0                  #: frames received that did not decode
        self.samples: list[Decoded] = []  #: stream samples received while waiting for answers

    @classmethod
    def open(cls, device: str, baud: int = 921600, timeout: float = 0.5) -> "Link":
        """A link on a serial device (pyserial)."""
        import serial
        return cls(serial.Serial(device, baud, timeout=0.02), timeout)

    def _frames(self, deadline: float):
        while time.monotonic() < deadline:
            chunk = self.port.read(256)
            if chunk:
                self.rx += chunk
            while b"\x00" in self.rx:
                k = self.rx.index(0)
                frame, self.rx = bytes(self.rx[:k]), self.rx[k + 1:]
                if not frame:
                    continue
                try:
                    yield decode(frame)
                except FrameError:
                    self.dropped += 1

    def _answer(self, name: str, seq: int, reply: str | None) -> Decoded | None:
        code = BY_NAME[name].code
        result = None
        for d in self._frames(time.monotonic() + self.timeout):
            if d.name == "sample":
                self.samples.append(d)
            elif d.seq != seq:
                continue                                  # an answer to an earlier command
            elif d.name == "result" and d.values["command"] == code:
                if d.values["result"] != 0:
                    raise Refused(name, _RESULT_NAMES.get(d.values["result"], str(d.values["result"])))
                result = d
                if reply is None:
                    return d
            elif reply is not None and d.name == reply and result is not None:
                return d
        raise LinkError(f"{name}: no {'answer' if result is None else reply} within {self.timeout} s")

    def command(self, name: str, reply: str | None = None, **values: int) -> Decoded:
        """Send a command; its result (or, with ``reply``, the reply that follows it)."""
        self.seq = (self.seq + 1) & 0xFF
        self.port.write(encode(name, self.seq, **values))
        return self._answer(name, self.seq, reply)

    def info(self) -> dict:
        return physical(self.command("info", "info_reply"))

    def status(self) -> dict:
        return physical(self.command("status", "status_reply"))

    def impedance(self) -> dict:
        """The grid impedance in use (rg [ohm], Lg [H]) and the identification's outcome
        (``zg_state`` by name: abi.ZG_STATES)."""
        return physical(self.command("impedance", "impedance_reply"))

    def enable(self) -> None:
        self.command("enable")

    def disable(self) -> None:
        self.command("disable")

    def ack(self) -> None:
        self.command("ack")

    def set_power(self, p_w: float, q_var: float = 0.0, ramp_w_s: float = 0.0) -> None:
        """New P [W] and Q [var] set points (whole watts and var), reached at ``ramp_w_s``
        [W/s, var/s] (0: a step, taken at the next control period)."""
        for name, v, lo, hi in (("p_w", p_w, -2 ** 31, 2 ** 31 - 1), ("q_var", q_var, -2 ** 31, 2 ** 31 - 1),
                                ("ramp_w_s", ramp_w_s, 0, 2 ** 32 - 1)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= round(v) <= hi):
                raise ValueError(f"set_power: {name} = {v!r} is not a number in {lo}..{hi}")
        self.command("set_power", p_w=int(round(p_w)), q_var=int(round(q_var)), ramp_w_s=int(round(ramp_w_s)))

    def stream(self, seconds: float, decimation: int = 30, f_pwm_hz: float | None = None,
               timeout: float | None = None) -> list[dict]:
        """Telemetry samples over ``seconds`` of the target's time (by their period index),
        one every ``decimation`` control periods; the stream is stopped afterwards. Each
        sample in its units (:func:`physical`) with ``t_s`` (index / f_pwm) and ``lost``
        (samples missing before it: the link could not carry them). ``timeout``: wall
        seconds to wait at most (default 20 x ``seconds`` + 5: an emulated target runs
        slower than real time)."""
        if not 1 <= decimation <= 0xFFFF:
            raise ValueError(f"stream: decimation = {decimation!r} is not 1..65535")
        if not seconds > 0:
            raise ValueError(f"stream: seconds = {seconds!r} must be > 0")
        if f_pwm_hz is None:
            f_pwm_hz = self.info()["f_pwm_hz"]
        n_span = int(round(seconds * f_pwm_hz))
        self.samples.clear()
        self.command("stream", decimation=decimation)
        out: list[dict] = []
        first = prev = None
        deadline = time.monotonic() + (20.0 * seconds + 5.0 if timeout is None else timeout)
        try:
            pending = list(self.samples)
            self.samples.clear()
            frames = self._frames(deadline)
            while True:
                d = pending.pop(0) if pending else next(frames, None)
                if d is None:
                    raise LinkError(f"stream: {len(out)} samples in {seconds} s of the target's time did not "
                                    f"arrive in time")
                if d.name != "sample":
                    continue
                idx = d.values["index"]
                if first is None:
                    first = idx
                if idx - first >= n_span:
                    break
                row = physical(d)
                row["t_s"] = idx / f_pwm_hz
                row["lost"] = 0 if prev is None else max(0, (idx - prev) // decimation - 1)
                prev = idx
                out.append(row)
        finally:
            self.command("stream", decimation=0)
        return out
