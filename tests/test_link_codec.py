"""The operator link's codec (issue 15), host and target made from one schema
(pll_codegen.link_schema): round trips in both directions between the Python codec and
the generated C (built for the host with the undefined-behaviour sanitizer), and frames
that are random, truncated or corrupted never crash either decoder and are never acted on."""
from __future__ import annotations

import re
import struct
import zlib

import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from host_sim.cbuild import build_cffi
from pll_codegen import link
from pll_codegen.config import Config, ConfigError
from pll_codegen.emit import render_link_sources
from pll_codegen.link_schema import BY_NAME, CTYPES, MESSAGES, PROTOCOL_VERSION, RESULT_CODES, frame_max

SAN = ["-fsanitize=undefined", "-fno-sanitize-recover=all"]
CMDS = [m for m in MESSAGES if m.direction == "cmd"]
REPLIES = [m for m in MESSAGES if m.direction == "reply"]


def _cdef(header: str) -> str:
    """The header as a cffi declaration: no comments, no preprocessor but its constants,
    written out (an array's size must be a number for cffi)."""
    text = re.sub(r"/\*.*?\*/", "", header, flags=re.S)
    consts = {m.group(1): int(m.group(2), 0) for m in re.finditer(r"#define (PLLC_LINK_\w+) (0x[0-9a-f]+|\d+)u", text)}
    out = [f"#define {k} {v}" for k, v in consts.items()]
    out += [ln for ln in text.splitlines() if not ln.startswith("#")]
    text = "\n".join(out)
    for k, v in consts.items():
        text = re.sub(rf"\[{k}\]", f"[{v}]", text)
    return text


@pytest.fixture(scope="module")
def c(tmp_path_factory):
    src = render_link_sources(Config())
    d = tmp_path_factory.mktemp("link")
    for name, text in src.items():
        (d / name).write_text(text)
    ffi, lib = build_cffi(_cdef(src["pllc_link.h"]), src["pllc_link.c"].replace('#include "pllc_link.h"',
                                                                              src["pllc_link.h"]),
                          name="pllc_link", extra_compile_args=["-O1", "-Wall", "-Wextra", "-Werror", *SAN],
                          extra_link_args=SAN)
    return ffi, lib


def _field(t: str):
    _, n, signed = CTYPES[t]
    return st.integers(-(1 << (8 * n - 1)), (1 << (8 * n - 1)) - 1) if signed else st.integers(0, (1 << (8 * n)) - 1)


def _values(msg):
    return st.fixed_dictionaries({f.name: _field(f.type) for f in msg.fields})


def _feed(c, data: bytes):
    """Every byte into a fresh receiver: the commands it decoded, and the receiver."""
    ffi, lib = c
    rx = ffi.new("pllc_link_rx_t *")
    cmd = ffi.new("pllc_link_cmd_t *")
    lib.pllc_link_rx_init(rx)
    got = []
    for b in data:
        if lib.pllc_link_rx_byte(rx, b, cmd):
            m = link.BY_CODE[cmd.code]
            vals = {f.name: getattr(getattr(cmd.u, m.name), f.name) for f in m.fields} if m.fields else {}
            got.append((m.name, cmd.seq, vals))
    return got, rx


def test_crc_and_cobs_are_zlib_and_the_cobs_package(c):
    ffi, lib = c
    for data in (b"", b"123456789", bytes(range(256)) * 2, b"\x00" * 300):
        assert lib.pllc_link_crc32(data, len(data)) == zlib.crc32(data)
        out = ffi.new("uint8_t[]", len(data) + len(data) // 254 + 2)
        n = lib.pllc_link_cobs_encode(data, len(data), out)
        assert bytes(ffi.buffer(out, n)) == cobs.encode(data)
        back = ffi.new("uint8_t[]", max(1, len(data)))
        assert lib.pllc_link_cobs_decode(bytes(ffi.buffer(out, n)), n, back, len(data)) == len(data)
        assert bytes(ffi.buffer(back, len(data))) == data


@pytest.mark.parametrize("name", [m.name for m in CMDS])
@settings(max_examples=40, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255))
def test_a_command_from_the_host_decodes_on_the_target(c, name, data, seq):
    vals = data.draw(_values(BY_NAME[name]))
    got, rx = _feed(c, link.encode(name, seq, **vals))
    assert got == [(name, seq, vals)] and rx.bad_frames == 0


@pytest.mark.parametrize("name", [m.name for m in REPLIES])
@settings(max_examples=40, deadline=None)
@given(data=st.data(), seq=st.integers(0, 255))
def test_a_reply_from_the_target_decodes_on_the_host(c, name, data, seq):
    ffi, lib = c
    vals = data.draw(_values(BY_NAME[name]))
    m = ffi.new(f"pllc_link_{name}_t *", vals)
    out = ffi.new("uint8_t[]", frame_max())
    n = getattr(lib, f"pllc_link_encode_{name}")(seq, m, out)
    frame = bytes(ffi.buffer(out, n))
    assert frame == link.encode(name, seq, **vals)          # byte for byte the host's encoding
    d = link.decode(frame)
    assert (d.name, d.seq, d.values) == (name, seq, vals)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=3 * frame_max()))
def test_random_bytes_never_crash_and_are_never_a_command(c, data):
    got, rx = _feed(c, data + b"\x00")
    # a random frame passes the CRC once in 2^32: anything decoded must be a frame the host accepts too
    for frame in data.split(b"\x00"):
        if frame:
            try:
                link.decode(frame)
            except link.FrameError:
                continue
            pytest.fail(f"random bytes made a valid frame: {frame!r}")
    assert got == []


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_a_corrupted_or_truncated_command_is_dropped_and_counted(c, data):
    msg = data.draw(st.sampled_from(CMDS))
    frame = link.encode(msg.name, data.draw(st.integers(0, 255)), **data.draw(_values(msg)))[:-1]
    how = data.draw(st.sampled_from(["flip", "truncate", "extend"]))
    if how == "flip":
        k = data.draw(st.integers(0, len(frame) - 1))
        bad = frame[:k] + bytes([frame[k] ^ data.draw(st.integers(1, 255))]) + frame[k + 1:]
    elif how == "truncate":
        bad = frame[:data.draw(st.integers(0, len(frame) - 1))]
    else:
        bad = frame + bytes(data.draw(st.lists(st.integers(1, 255), min_size=1, max_size=8)))
    got, rx = _feed(c, bad + b"\x00")
    assert got == []
    if bad and b"\x00" not in bad:
        assert rx.bad_frames == 1
    with pytest.raises(link.FrameError):
        link.decode(bad.split(b"\x00")[0])
    # the receiver finds the next good frame after the bad one
    good = link.encode("status", 9)
    got, rx = _feed(c, bad + b"\x00" + good)
    assert got == [("status", 9, {})]


def test_a_good_crc_with_a_wrong_length_or_code_can_be_refused(c):
    def raw_frame(code: int, body: bytes) -> bytes:
        payload = bytes((PROTOCOL_VERSION, 42, code)) + body
        return cobs.encode(payload + struct.pack("<I", zlib.crc32(payload))) + b"\x00"
    got, rx = _feed(c, raw_frame(BY_NAME["set_power"].code, b"\x01\x02"))
    assert got == [] and rx.bad_frames == 1
    assert (rx.last_result, rx.last_seq, rx.last_code) == (RESULT_CODES["bad_length"], 42, BY_NAME["set_power"].code)
    got, rx = _feed(c, raw_frame(0x7E, b""))
    assert got == [] and (rx.last_result, rx.last_seq) == (RESULT_CODES["unknown"], 42)
    # another protocol version: dropped without an answer
    payload = bytes((PROTOCOL_VERSION + 1, 1, BY_NAME["status"].code))
    got, rx = _feed(c, cobs.encode(payload + struct.pack("<I", zlib.crc32(payload))) + b"\x00")
    assert got == [] and rx.last_result == 0xFF


def test_host_encoder_refuses_what_is_not_a_message():
    with pytest.raises(ValueError, match="no such message"):
        link.encode("reboot", 1)
    with pytest.raises(ValueError, match="p_w = 3000000000 is not a i32"):
        link.encode("set_power", 1, p_w=3_000_000_000, q_var=0, ramp_w_s=1)
    with pytest.raises(ValueError, match="fields"):
        link.encode("set_power", 1, p_w=1)


class _Loopback:
    """A port whose target answers every command with ``result`` (and the reply)."""

    def __init__(self, refuse: str | None = None):
        self.out = bytearray()
        self.refuse = refuse

    def write(self, data: bytes):
        d = link.decode(data)
        code = BY_NAME[d.name].code
        res = RESULT_CODES[self.refuse] if self.refuse else 0
        self.out += link.encode("sample", 0, index=1, state=2, fault=0, f_hat=50 << 16, vg_hat=0, e_phi=0,
                                id=0, iq=0, id_ref=0, iq_ref=0, vdc=700 << 16)
        self.out += link.encode("result", (d.seq - 1) & 0xFF, command=code, result=0)   # a stale answer
        self.out += link.encode("result", d.seq, command=code, result=res)
        if d.name == "status" and not self.refuse:
            vals = {f.name: 0 for f in BY_NAME["status_reply"].fields}
            vals.update(state=2, fault=1 << 10, f_hat=int(50.5 * 65536), e_phi=1 << 29)
            self.out += b"\x00\x17garbage\x00" + link.encode("status_reply", d.seq, **vals)

    def read(self, n: int) -> bytes:
        chunk, self.out = bytes(self.out[:n]), self.out[n:]
        return chunk


def test_link_client_waits_for_its_own_answer():
    lk = link.Link(_Loopback())
    s = lk.status()
    assert s["state"] == "RUN" and s["fault"] == ["grid_overcurrent"]
    assert s["f_hat"] == 50.5 and s["e_phi"] == pytest.approx(45.0)
    assert lk.dropped == 1 and len(lk.samples) == 1
    lk.set_power(600.0)
    with pytest.raises(link.Refused, match="enable: refused, wrong_state"):
        link.Link(_Loopback("wrong_state")).enable()


def test_pq_power_flow_is_the_operating_point_at_its_own_q():
    # set_power's power flow (P and Q given, the PCC voltage free) through the rated one's
    # operating points (P given, the PCC voltage at the reference)
    from pll_codegen.powerflow import operating_point, pq_operating_point
    cfg = Config()
    for p in (0.0, 150.0, 300.0, 450.0, 600.0):
        op = operating_point(cfg, p)
        pq = pq_operating_point(cfg, p, op.q_var)
        assert pq.v_dq[0] == pytest.approx(cfg.v_ref_peak_v, rel=1e-12)
        assert pq.i_ref == pytest.approx(op.i_ref, abs=1e-12) and pq.phi_ref_rad == pytest.approx(op.phi_ref_rad)
        assert pq.q_var == pytest.approx(op.q_var, abs=1e-9) and pq.p_w == p
    # more reactive power out of the converter: a lower PCC voltage in this weak grid
    assert pq_operating_point(cfg, 600.0, 150.0).v_dq[0] < cfg.v_ref_peak_v < pq_operating_point(cfg, 600.0, -150.0).v_dq[0]
    with pytest.raises(ConfigError, match="no steady state"):
        pq_operating_point(cfg, 5000.0, 0.0)
