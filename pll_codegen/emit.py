"""Emission: the generated C sources, from Jinja templates.

Templates lay out code; every number in them is computed here (or in
:mod:`pll_codegen.fixed_model` and :mod:`pll_codegen.board`). The environment
is strict (a missing variable fails), the output reproducible (no time stamps:
regenerating changes no byte), and every file carries a banner naming the
template and the configuration that made it.

Files (``pll-codegen generate --out DIR``, default ``firmware_stm32f407/generated``):

* ``pllc_params.h``: Q formats and every quantised constant, with its real
  value and quantisation error;
* ``pllc_controller.h``: input, output and state types, the step's prototype;
* ``pllc_controller.c``: ``ctrl_init``, ``ctrl_set_reference``, ``ctrl_step``;
* ``board_config.h``: clock, timer, ADC, pins, watchdog (:mod:`pll_codegen.board`).
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from . import abi
from .config import Config
from .cprinter import print_c
from .fixedpoint import FIXED_VERSION
from .quantise import FixedParams
from .provenance import write_text_atomic  # noqa: F401  (re-exported)
from .templating import comment_safe_name, template_environment  # noqa: F401  (re-exported)

__all__ = ["template_environment", "runtime_dir", "firmware_dir", "STATE_FIELDS", "render_sources",
           "render_link_sources", "render_batch_source",
           "generate", "GENERATED_FILES", "comment_safe_name", "write_text_atomic"]

#: (template, output file)
TEMPLATES = (
    ("pllc_params.h.jinja", "pllc_params.h"),
    ("pllc_controller.h.jinja", "pllc_controller.h"),
    ("pllc_controller.c.jinja", "pllc_controller.c"),
)
GENERATED_FILES = tuple(out for _, out in TEMPLATES) + ("board_config.h", "pllc_link.h", "pllc_link.c",
                                                        "pllc_refs.h", "pllc_refs.c")

#: ctrl_state_t as (name, C type, count, comment), from the table :data:`pll_codegen.abi.STATE`
STATE_FIELDS = tuple((f.name, f.ctype, f.n, f.comment()) for f in abi.STATE)


def c_struct(tag, name: str, fields) -> str:
    """A typedef of a struct of :class:`pll_codegen.abi.Field` with a comment per member."""
    decls = [(f"{f.ctype}", f"{f.name}{f'[{f.n}]' if f.n > 1 else ''};", f.comment()) for f in fields]
    wt = max(len(t) for t, _, _ in decls)
    wn = max(len(n) for _, n, _ in decls)
    lines = [f"typedef struct {tag + ' ' if tag else ''}{{"]
    lines += [f"    {t:<{wt}} {n:<{wn}}  /* {c} */" for t, n, c in decls]
    lines.append(f"}} {name};")
    return "\n".join(lines)


def firmware_dir() -> Path:
    """The hand-written firmware sources (shipped as ``pll_codegen.firmware``)."""
    return Path(str(resources.files("pll_codegen.firmware")))


def runtime_dir() -> Path:
    """The folder of the hand-written runtime header ``pllc_fixed.h``."""
    return firmware_dir() / "runtime"


def _banner(template: str, cfg: Config) -> str:
    from .provenance import banner       # the one banner and digest of every generated file
    return banner(template, cfg)


def _int_literal(name: str, k: int) -> str:
    if name in ("PHIREF", "ADV") or k > 0x7FFFFFFF:
        return f"{k}u"
    if k == -(1 << 31):
        return "(-2147483647 - 1)"
    return str(k)


def render_sources(cfg: Config, params: FixedParams) -> dict[str, str]:
    """The generated files' text, by file name."""
    from .board_header import render_board_config_h
    env = template_environment()
    ints = [dict(name=i.name, value=i.value, doc=i.doc, literal=_int_literal(i.name, i.k))
            for i in params.ints.values()]
    ctx = dict(formats=list(params.formats.values()), consts=list(params.consts.values()), ints=ints,
               fixed_version=FIXED_VERSION, arr=params.arr,
               states=[(code, name, doc) for code, (name, doc) in enumerate(abi.STATES)],
               zg_states=[(code, name.upper(), doc) for code, (name, doc) in enumerate(abi.ZG_STATES)],
               faults=abi.FAULTS, flags=abi.FLAGS, telemetry=abi.TELEMETRY,
               input=abi.INPUT, output=abi.OUTPUT, state=abi.STATE, struct=c_struct, step_c=print_c())
    out = {}
    for tpl, name in TEMPLATES:
        out[name] = env.get_template(tpl).render(banner=_banner(tpl, cfg), **ctx)
    out["board_config.h"] = render_board_config_h(cfg)
    import hashlib
    build = hashlib.sha256("".join(out[k] for k in sorted(out)).encode()).hexdigest()
    out.update(render_link_sources(cfg, params, build))
    return out


#: the operator link's codec (pll_codegen.link_schema) and the references of a power set
#: point on the target: (template, output file)
LINK_TEMPLATES = (("pllc_link.h.jinja", "pllc_link.h"), ("pllc_link.c.jinja", "pllc_link.c"),
                  ("pllc_refs.h.jinja", "pllc_refs.h"), ("pllc_refs.c.jinja", "pllc_refs.c"))


def _f32(x: float) -> str:
    """A C float literal that round-trips ``x`` to single precision (``600.0f``, ``1.5e-06f``)."""
    t = f"{x:.9g}"
    return (t if any(c in t for c in ".e") else t + ".0") + "f"


def _refs_context(cfg: Config, params: FixedParams) -> dict:
    """The constants of ``pllc_refs.c``: the power flow's (powerflow.pq_operating_point) and
    the set point's limits."""
    import math
    from .config import grid_code_values
    from .link_schema import RESULT_CODES
    pl, w, vg = cfg.plant, cfg.omega_nom, cfg.grid.vg_v
    gc = grid_code_values(cfg)
    i_max = 0.8 * cfg.protection.i_trip_a
    f_i = params.F["i"]
    v_lo, v_hi = gc["uv1_pu"] * vg, gc["ov1_pu"] * vg
    p_min, p_max, q_max = cfg.envelope.p_min_w, cfg.reference.p_ref_w, cfg.reference.q_max_var
    p_init = min(max(cfg.reference.p_ref_w, p_min), p_max)
    from .facts import facts_for
    op = facts_for(cfg).operating_point(cfg.reference.p_ref_w)
    q_init = -1.5 * op.v_dq[0] * op.ig_ref[1]            # Q = 3/2 (v_q ig_d - v_d ig_q), v_q = 0
    return dict(f_i=f_i, rg=_f32(pl.rg_ohm), xg=_f32(w * pl.lg_h), vg2=_f32(vg * vg), wc=_f32(w * pl.c_f),
                p_min=p_min, p_max=p_max, q_max=q_max, p_min_lit=_f32(p_min), p_max_lit=_f32(p_max),
                q_max_lit=_f32(q_max), p_init_lit=_f32(p_init), q_init_lit=_f32(q_init), v_lo=v_lo, v_hi=v_hi, v_lo_lit=_f32(v_lo), v_hi_lit=_f32(v_hi),
                i_max=i_max, i_max2=_f32(i_max * i_max), i_scale=_f32(2.0 ** f_i), bam=_f32(2.0 ** 31 / math.pi),
                out_of_range=f"{RESULT_CODES['out_of_range']}", adaptive=cfg.pll.kind.startswith("adaptive"))


def _fw_version() -> int:
    from . import __version__
    major, minor, patch = (int(x) for x in __version__.split(".")[:3])
    return major << 16 | minor << 8 | patch


def render_link_sources(cfg: Config, params: FixedParams | None = None, build: str = "0" * 8) -> dict[str, str]:
    """The operator link's C codec (from :mod:`pll_codegen.link_schema`) and the target's
    power-flow references (``pllc_refs``), by file name. ``build``: the hexadecimal digest
    of the controller's generated sources that ``info`` reports (its first 32 bits)."""
    from . import link_schema as L
    from .provenance import config_digest
    if params is None:
        from .quantise import params_for
        params = params_for(cfg)
    env = template_environment()
    msgs = [dict(name=m.name, code=m.code, direction=m.direction, doc=m.doc, fields=m.fields,
                 size=L.body_size(m)) for m in L.MESSAGES]
    ctx = dict(version=L.PROTOCOL_VERSION, frame_max=L.frame_max(),
               raw_max=L.HEADER_BYTES + max(L.body_size(m) for m in L.MESSAGES) + L.CRC_BYTES,
               header=L.HEADER_BYTES, crc=L.CRC_BYTES, messages=msgs, results=L.RESULTS, ctypes=L.CTYPES,
               fw_version=f"0x{_fw_version():06X}u", config_digest=f"0x{config_digest(cfg)[:8].upper()}u",
               build=f"0x{build[:8].upper()}u", f_pwm=f"{int(round(1.0 / cfg.ts_s))}u",
               **_refs_context(cfg, params))
    return {name: env.get_template(tpl).render(banner=_banner(tpl, cfg), **ctx) for tpl, name in LINK_TEMPLATES}


def render_batch_source(cfg: Config) -> str:
    """``pllc_batch.c``: the host-only batch entry point ``ctrl_step_batch`` (the sweeps'
    batched SIL), compiled with ``pllc_controller.c`` into the host's library."""
    return template_environment().get_template("pllc_batch.c.jinja").render(
        banner=_banner("pllc_batch.c.jinja", cfg))


def generate(cfg: Config, out_dir: Path, params: FixedParams | None = None) -> list[Path]:
    """Write the generated sources into ``out_dir``; returns the paths written.
    Files whose content is unchanged are not rewritten (their times stay)."""
    if params is None:
        from .quantise import params_for
        params = params_for(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in render_sources(cfg, params).items():
        p = out_dir / name
        if not p.is_file() or p.read_text(encoding="utf-8") != text:
            write_text_atomic(p, text)
        paths.append(p)
    return paths
