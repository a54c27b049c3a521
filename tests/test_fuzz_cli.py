"""Requirement R12 (docs/design.md, "Requirements"): a fuzzer of the command line, in-process
through ``cli.main(argv)``.

Four generators (hypothesis, structure-aware):

* configuration documents built from the schema: known and unknown sections and keys,
  wrong types, extremes, NaN and infinities, values at and beyond the bounds;
* scenario documents built from the scenario format, required keys dropped;
* byte-level mutations of the real files (the embedded default, the built-in scenarios);
* argument vectors over every command and flag, with odd values and odd paths.

For every input: exit 0, or exit 2 with one line on stderr that names a field, a file
or a flag; never a traceback (any exception fails the test with it), never a stray
temporary file, never a command run through a path. The work behind a valid input
(simulation, range analysis, emission, make) is replaced by a stub that stops there, so
the fuzzer measures the validation that runs before any work and stays cheap.

The seed is fixed (``derandomize``). ``PLLC_FUZZ_EXAMPLES=N`` runs N examples per
generator instead of the CI default; ``PLLC_FUZZ_REPORT=FILE`` writes the figures as JSON.
The figures are printed at the end (``pytest -s tests/test_fuzz_cli.py``).
"""
from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import io
import json
import math
import os
import re
from importlib import resources
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from pll_codegen import cli
from pll_codegen.config import _SECTIONS, default_config_text
from pll_codegen.scenario import EVENT_KINDS, STRUCT_KINDS, builtin_names

N = int(os.environ.get("PLLC_FUZZ_EXAMPLES", "0"))
FIG = {"inputs": 0, "exit": collections.Counter(), "tracebacks": 0, "by_generator": collections.Counter(),
       "refused_by": collections.Counter(), "stale_checks": 0}

SETTINGS = dict(derandomize=True, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large, HealthCheck.large_base_example])


def examples(ci: int) -> int:
    return N or ci


class Reached(Exception):
    """The input passed every check and the work would start here."""


# --- running one input --------------------------------------------------------------------

#: what a one-line refusal may start with: a field (section.key, event[2].t, key), a flag,
#: a file-ish subject, or argparse's own wording about an argument
_SUBJECT = re.compile(r"^(--[a-z-]+|[A-Za-z_][\w.\[\]\\-]*|toolchain|firmware build[^=]*|argument [^:]+"
                      r"|the following arguments are required: .+|unrecognized arguments: .+"
                      r"|\S.*?) = |^(argument |the following arguments are required|unrecognized arguments)")


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working folder, and stubs where the work behind a valid input would begin."""
    import host_sim.runner
    import pll_codegen.battery
    import pll_codegen.bench
    import pll_codegen.emit
    import pll_codegen.firmware_build
    import pll_codegen.ranges
    import pll_codegen.report

    def stop(*_a, **_k):
        raise Reached()
    for mod, name in ((host_sim.runner, "run_scenario"), (pll_codegen.emit, "generate"),
                      (pll_codegen.firmware_build, "build_firmware"), (pll_codegen.battery, "run_battery"),
                      (pll_codegen.bench, "run_bench"), (pll_codegen.report, "build_report"),
                      (pll_codegen.ranges, "analyse")):
        monkeypatch.setattr(mod, name, stop)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder\n")
    return tmp_path


def run(argv: list[str], generator: str, where: Path) -> int:
    out, err = io.StringIO(), io.StringIO()
    FIG["inputs"] += 1
    FIG["by_generator"][generator] += 1
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = cli.main(argv)
            except Reached:
                rc = 0
    except BaseException:
        FIG["tracebacks"] += 1
        raise
    FIG["exit"][rc] += 1
    e = err.getvalue()
    # `ranges --check` says "stale" with exit 1 (and what changed, on stdout)
    assert rc in (0, 2) or (rc == 1 and argv[:1] == ["ranges"] and "--check" in argv), (argv, rc, e)
    if rc == 1:
        FIG["stale_checks"] += 1
    if rc == 2:
        assert e.count("\n") == 1 and e.startswith("pll-codegen: error: "), (argv, e)
        msg = e[len("pll-codegen: error: "):]
        m = _SUBJECT.match(msg)
        assert m and (m.group(1) or m.group(2)).strip(), (argv, e)
        FIG["refused_by"][(m.group(1) or m.group(2)).split("[")[0].split(":")[0].strip()[:40]] += 1
    assert "Traceback" not in e
    assert not list(where.rglob("*.tmp")) and not list(where.rglob("PWNED")), argv
    return rc


# --- TOML text from Python values (enough of TOML to say anything wrong) ----------------------

class Raw(str):
    """TOML text written as it is (date-times and the like, which Python values do not give)."""


def toml_value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def toml_doc(doc: dict) -> str:
    lines = []
    tables = []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(v)}")
    for k, v in tables:
        lines.append(f"[{json.dumps(str(k), ensure_ascii=False)}]")
        lines += [f"{json.dumps(str(kk), ensure_ascii=False)} = {toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


# --- strategies ------------------------------------------------------------------------------

EXTREMES = [0.0, -0.0, 1e308, -1e308, 1e-300, -1e-300, 5e-324, 2.0 ** 63, -1.0, 1.0]
wrong = st.one_of(st.text(max_size=6), st.booleans(), st.lists(st.integers(-3, 3), max_size=3),
                  st.dictionaries(st.text(max_size=3), st.integers(0, 3), max_size=2),
                  st.sampled_from([Raw("1979-05-27T07:32:00Z"), Raw("07:32:00"), Raw("1979-05-27"),
                                   Raw("0x7fffffffffffffff"), Raw("-0o17"), Raw("1_000.5e-3"), Raw("+inf"),
                                   Raw("[[1, 2], [\"a\"]]"), Raw("{}"), Raw("[]")]))


def value_for(f: dataclasses.Field):
    d, m = f.default, f.metadata
    bounds = [b for b in (m["gt"], m["ge"], m["lt"], m["le"]) if b is not None]
    near = [b * k for b in bounds for k in (1.0, 1.0000001, 0.9999999)] + bounds
    if isinstance(d, bool):
        return st.one_of(st.booleans(), wrong, st.integers(0, 1))
    if isinstance(d, float):
        plausible = st.floats(0.5, 1.5).map(lambda k: d * k)           # deep checks need valid values too
        return st.one_of(plausible, plausible, st.sampled_from(EXTREMES + near + [d * k for k in (0.1, 0.5, 1.5, 10.0, 1e3)]),
                         st.floats(allow_nan=True, allow_infinity=True), st.integers(-2 ** 63, 2 ** 63 - 1),
                         st.just(math.nan), st.just(math.inf), wrong)
    if isinstance(d, int):
        ints = [int(b) for b in near if math.isfinite(b)] + list(m["choices"] or ())
        return st.one_of(st.sampled_from(ints + [d, 0, -1, 2 ** 63 - 1, -2 ** 63]),
                         st.integers(-2 ** 63, 2 ** 63 - 1), st.floats(allow_nan=True), wrong)
    return st.one_of(st.sampled_from(list(m["choices"] or ()) + [d, "", d.upper(), d + "x"]),
                     st.text(max_size=12), wrong)


def misspell(name: str):
    return st.sampled_from([name[:-1], name + "s", name.replace("_", ""), name.upper(), name[1:] or "x"])


@st.composite
def config_docs(draw) -> dict:
    doc: dict = {}
    names = list(_SECTIONS)
    for _ in range(draw(st.integers(0, 5))):
        kind = draw(st.integers(0, 9))
        if kind == 0:                                               # unknown or misspelled section
            sec = draw(st.one_of(misspell(draw(st.sampled_from(names))), st.text(min_size=1, max_size=6)))
            doc[sec] = {"x": 1}
            continue
        sec = draw(st.sampled_from(names))
        if kind == 1:                                               # a section that is not a table
            doc[sec] = draw(st.one_of(st.integers(), st.text(max_size=4), st.lists(st.integers(), max_size=2)))
            continue
        table = doc.setdefault(sec, {})
        if not isinstance(table, dict):
            continue
        fs = dataclasses.fields(_SECTIONS[sec])
        for _ in range(draw(st.integers(1, 4))):
            f = draw(st.sampled_from(fs))
            if draw(st.integers(0, 7)) == 0:
                table[draw(misspell(f.name))] = 1.0                 # unknown key: did you mean
            else:
                table[f.name] = draw(value_for(f))
    return doc


num = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 6, 10 ** 6),
                st.sampled_from([0.0, 1e-300, 1e308, -1.0, 0.05, 0.3, 50.0, 310.0, 600.0]), wrong)


@st.composite
def scenario_docs(draw) -> dict:
    doc = {"name": draw(st.one_of(st.just("fz"), st.just("fz"), st.text(max_size=8), wrong)), "duration": draw(num),
           "p_ref": draw(num), "grid": {"frequency": draw(num), "amplitude": draw(num)}}
    if draw(st.booleans()):                                          # a plausible base, then break parts
        doc.update(duration=0.05, p_ref=600.0, grid={"frequency": 50.0, "amplitude": 310.0})
    for key in draw(st.lists(st.sampled_from(["name", "duration", "p_ref", "grid"]), max_size=2)):
        doc.pop(key, None)                                           # missing keys
    if draw(st.integers(0, 5)) == 0:
        doc[draw(st.sampled_from(["nmae", "durations", "pref", "evnt", "zz"]))] = 1
    if draw(st.integers(0, 4)) == 0:
        doc["plant"] = {draw(st.sampled_from(["lg_scale", "rg_scale", "lg"])): draw(num)}
    kinds = list(EVENT_KINDS) + list(STRUCT_KINDS) + ["grid_freq", "x"]
    events = []
    for _ in range(draw(st.integers(0, 4))):
        ev = {"t": draw(st.one_of(num, st.sampled_from([0.01, 0.02, 0.04])))}
        k = draw(st.sampled_from(kinds))
        ev[k] = draw(st.one_of(num, st.sampled_from(["va", "ia", "zz", True]),
                               st.just({"channel": "va", "value": 1.0}), st.just([[5, 5.0]]),
                               st.just([[3, 1.0]]), st.just({"channel": "q"})))
        if draw(st.booleans()):
            ev["duration"] = draw(num)
        if draw(st.integers(0, 6)) == 0:
            ev[draw(st.sampled_from(kinds))] = 1.0                  # two kinds in one event
        events.append(ev)
    if events:
        doc["event"] = events if draw(st.integers(0, 6)) else 3
    return doc


def mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for op, pos, blob in ops:
        if not b:
            b = bytearray(blob)
            continue
        i = pos % len(b)
        if op == 0:
            b[i] ^= (blob[0] if blob else 0xFF) or 1                   # flip bits
        elif op == 1:
            b[i:i] = blob                                            # insert bytes
        elif op == 2:
            del b[i:i + 1 + len(blob) * 8]                           # delete a run
        elif op == 3:
            b = b[:i]                                                # truncate
        elif op == 4:
            line_end = b.find(b"\n", i)
            b[i:i] = b[i:line_end + 1] if line_end > 0 else b"\n"      # duplicate a line's tail
        elif op == 5:
            b = bytearray(b"\xef\xbb\xbf") + b                       # byte-order mark
        elif op == 6:
            b[i:i] = b"[" * 2000                                     # deep nesting
    return bytes(b)


mutations = st.lists(st.tuples(st.integers(0, 6), st.integers(0, 10 ** 6), st.binary(max_size=4)),
                     min_size=1, max_size=5)
SCENARIO_TEXT = {n: resources.files("pll_codegen").joinpath(f"data/scenarios/{n}.toml").read_bytes()
                 for n in builtin_names()}


# --- the tests -------------------------------------------------------------------------------

@settings(max_examples=examples(500), **SETTINGS)
@given(doc=config_docs(), cmd=st.sampled_from([["config", "show"], ["config", "show"], ["stability"],
                                               ["generate", "--out", "g"], ["sim", "--scenario", "paper_p_step",
                                                                           "--out", "s"]]))
def test_fuzz_config_documents(sandbox, doc, cmd):
    p = sandbox / "c.toml"
    p.write_text(toml_doc(doc), encoding="utf-8", errors="surrogatepass")
    run([*cmd, "--config", str(p)], "config documents", sandbox)


@settings(max_examples=examples(400), **SETTINGS)
@given(doc=scenario_docs(), controller=st.sampled_from(["float", "fixed", "sil"]))
def test_fuzz_scenario_documents(sandbox, doc, controller):
    p = sandbox / "s.toml"
    p.write_text(toml_doc(doc), encoding="utf-8", errors="surrogatepass")
    run(["sim", "--scenario", str(p), "--controller", controller, "--out", "o", "--no-plots"],
        "scenario documents", sandbox)


@settings(max_examples=examples(500), **SETTINGS)
@given(ops=mutations, which=st.sampled_from(["config", *builtin_names()]))
def test_fuzz_byte_mutations_of_real_files(sandbox, ops, which):
    if which == "config":
        p = sandbox / "m.toml"
        p.write_bytes(mutate(default_config_text().encode(), ops))
        run(["config", "show", "--config", str(p)], "byte mutations", sandbox)
    else:
        p = sandbox / "ms.toml"
        p.write_bytes(mutate(SCENARIO_TEXT[which], ops))
        run(["sim", "--scenario", str(p), "--out", "o", "--no-plots"], "byte mutations", sandbox)


COMMANDS = [["config", "show"], ["config"], ["scenarios"], ["stability"], ["sim"], ["generate"], ["ranges"],
            ["firmware"], ["battery"], ["bench"], ["report"], ["demo"], ["console"], ["nope"], []]
PATHS = ["out", "a_file", "a_file/sub", "new/deep/dir", "x$(shell touch PWNED)", "a b", "x`touch PWNED`",
         "a;touch PWNED", "", ".", "/proc/pllc/x", "dir\nname", "x\x00y", "\u00e9t\u00e9", "-", "--out"]
ODD = ["", "-1", "0", "nan", "inf", "-inf", "1e308", "1e-300", "2", "0.5", "x", "\x00", "--", "1,2"]
FLAGS = {
    "--config": st.sampled_from(["a_file", "missing.toml", ".", "x\x00y", "/dev/null", "c.toml"]),
    "--scenario": st.sampled_from(builtin_names() + ["paper_p_stp", "a_file", ".", "", "x\x00y"]),
    "--controller": st.sampled_from(["float", "fixed", "sil", "pil", "pil-isr", "gpu", ""]),
    "--pll": st.sampled_from(["adaptive", "conventional", "srf", ""]),
    "--pll-gain-scale": st.sampled_from(ODD),
    "--out": st.sampled_from(PATHS),
    "--decimate": st.sampled_from(ODD + ["10"]),
    "--case": st.sampled_from(["phase_jump_p40", "stuck_ia", "nope", ""]),
    "--controllers": st.sampled_from(["float", "float,sil", "pil", ",", "", "float,gpu"]),
    "--ranges": st.sampled_from(["a_file", "missing.toml", ".", "x\x00y", "/dev/null", "c.toml"]),
    "--workers": st.sampled_from(ODD),
    "--analyse": st.none(), "--write": st.none(), "--check": st.none(),
    "--no-plots": st.none(), "--no-cache": st.none(), "--no-battery": st.none(), "--no-report": st.none(),
    "--version": st.none(), "--bogus": st.none(),
    # the console on ports that do not open (a port that opens waits for answers)
    "--port": st.sampled_from(["/dev/null", "missing", "", "a_file", ".", "x\x00y", "/dev/pts/99999"]),
    "--baud": st.sampled_from(ODD + ["921600"]), "--timeout": st.sampled_from(ODD),
}


def _flags_of(command: list[str]) -> list[str]:
    """The flags the parser gives ``command`` (structure: most draws use a flag it knows)."""
    p = cli.build_parser()
    for word in command:
        sub = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if not sub or word not in sub[0].choices:
            return []
        p = sub[0].choices[word]
    return sorted(o for a in p._actions for o in a.option_strings if o in FLAGS)


FLAGS_OF = {tuple(c): _flags_of(c) for c in COMMANDS}


@st.composite
def argvs(draw) -> list[str]:
    argv = list(draw(st.sampled_from(COMMANDS)))
    own = FLAGS_OF[tuple(argv)]
    if "--scenario" in own and draw(st.integers(0, 4)):
        argv += ["--scenario", draw(FLAGS["--scenario"])]
    for _ in range(draw(st.integers(0, 5))):
        flag = draw(st.sampled_from(own if own and draw(st.integers(0, 5)) else sorted(FLAGS)))
        argv.append(flag)
        if FLAGS[flag] is not None:
            v = draw(FLAGS[flag])
            if v is not None:
                argv.append(v)
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(["extra", "-x", "--help"])))
    return argv


@settings(max_examples=examples(600), **SETTINGS)
@given(argv=argvs())
def test_fuzz_argument_vectors(sandbox, argv):
    (sandbox / "c.toml").write_text("[pll]\nkp = 100.0\n")
    run(argv, "argument vectors", sandbox)


def test_fuzz_figures():
    """The figures of the runs above (pytest -s shows them); zero tracebacks by construction."""
    figs = {"inputs": FIG["inputs"], "exit_codes": dict(sorted(FIG["exit"].items())),
            "tracebacks": FIG["tracebacks"], "by_generator": dict(FIG["by_generator"]),
            "refusals_by_subject_top": dict(FIG["refused_by"].most_common(25))}
    print("\nfuzz figures:", json.dumps(figs, indent=1))
    if os.environ.get("PLLC_FUZZ_REPORT"):
        Path(os.environ["PLLC_FUZZ_REPORT"]).write_text(json.dumps(figs, indent=1) + "\n")
    if FIG["inputs"]:                                  # the generators ran in this session
        # exit 1 only from `ranges --check` saying "stale" (run() asserts it of each)
        assert FIG["tracebacks"] == 0 and set(FIG["exit"]) <= {0, 1, 2}
        assert FIG["exit"].get(1, 0) == FIG["stale_checks"]
        assert FIG["exit"][0] > 0 and FIG["exit"][2] > 0
