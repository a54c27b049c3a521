"""The range file: the range analysis's result, kept beside the configuration.

``pll-codegen ranges --write`` runs the range analysis (:mod:`pll_codegen.ranges`,
about 40 s a configuration) for a configuration and for the configurations its
commands derive from it (the envelope's grid strengths, the battery's cases that
change the configuration), and writes what it found into a TOML file a person can
read and keep under version control, like a lock file:

* ``my.toml`` -> ``my.ranges.toml`` in the same folder; the embedded default
  configuration's is shipped with the package, ``pll_codegen/data/default.ranges.toml``;
* ``[sources]``: the sha256 of every module the analysis executes and of the built-in
  scenarios it runs (:func:`pll_codegen.ranges.source_digests`);
* ``[config]``: every configuration field the formats depend on, with its value
  (:func:`pll_codegen.ranges.relevant_config`);
* one ``[[design]]`` per analysed configuration: its name, the fields in which it
  differs from ``[config]`` (``overrides``) and, per signal group, the largest ``|x|``
  seen, the bound the format holds and the fraction bits.

Every command that emits or runs the integer controller reads the file instead of
simulating (:func:`formats_for`). A file whose sources differ from the installed ones,
or that holds no entry for the configuration, is stale; the error says which sources
and which fields (value now and in the file) changed. Nothing is simulated unless asked:
``pll-codegen ... --analyse`` on the command line, ``formats_for(cfg, analyse=True)``
or :func:`analyse_when_missing` for a library caller (a test session, a sweep over
configurations of its own), which then takes the analysis through the disk cache of
:func:`pll_codegen.ranges.analyse`.
"""
from __future__ import annotations

import math
import platform
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

from . import ranges as _ranges
from .config import Config, ConfigError
from .provenance import write_text_atomic
from .ranges import GROUPS, SignalRange, relevant_config, source_digests

__all__ = ["FILE_VERSION", "RangesUnavailable", "RangeEntry", "RangeFile", "default_path", "render_range_file",
           "write_range_file", "formats_for", "analyse_when_missing", "BASE_NAME"]

FILE_VERSION = 1
#: the name of the entry of the configuration itself
BASE_NAME = "configuration"

_ANALYSE_WHEN_MISSING = False
_MAX_BYTES = 1 << 20


class RangesUnavailable(ConfigError):
    """No range file holds a fresh analysis of the configuration.

    ``str(err)`` is one line naming the file and what is missing or changed; ``changes``
    lists the changes one by one (sources first, then configuration fields)."""

    def __init__(self, path: Path | str | None, reason: str, changes: Sequence[str] = ()):
        self.path = None if path is None else Path(path)
        self.changes = tuple(changes)
        super().__init__("range file", "(none)" if path is None else str(path), reason)


def analyse_when_missing(on: bool = True) -> None:
    """Library opt-in for this process: where no range file holds a fresh analysis of a
    configuration, :func:`formats_for` runs it (through the disk cache) instead of raising.
    The command line never uses it (``--analyse`` is its own opt-in)."""
    global _ANALYSE_WHEN_MISSING
    _ANALYSE_WHEN_MISSING = bool(on)


def default_path(cfg: Config) -> Path | None:
    """The range file of ``cfg``: ``F.ranges.toml`` beside a configuration file ``F.toml``,
    the shipped one for the embedded default, None for a configuration made in memory."""
    if cfg.source == "<default>":
        return Path(str(resources.files("pll_codegen.data").joinpath("default.ranges.toml")))
    p = Path(cfg.source)
    if cfg.source.startswith("<") or not p.is_file():
        return None
    return p.with_name((p.stem if p.suffix == ".toml" else p.name) + ".ranges.toml")


@dataclass(frozen=True)
class RangeEntry:
    """One analysed configuration of a range file."""
    name: str
    overrides: dict[str, Any]        #: fields that differ from the file's ``[config]``
    config: dict[str, Any]           #: its relevant configuration (``[config]`` and ``overrides``)
    formats: dict[str, SignalRange]


@dataclass(frozen=True)
class RangeFile:
    """A range file, read (:meth:`load`)."""
    path: Path
    configuration: str
    sources: dict[str, str]
    config: dict[str, Any]
    entries: tuple[RangeEntry, ...]

    @classmethod
    def load(cls, path: Path | str) -> "RangeFile":
        """Read and check the layout; :class:`RangesUnavailable` if it is not a range file."""
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                raw = fh.read(_MAX_BYTES + 1)
            if len(raw) > _MAX_BYTES:
                raise RangesUnavailable(path, "is larger than 1 MiB: not a range file")
            data = tomllib.loads(raw.decode("utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
            raise RangesUnavailable(path, f"cannot be read as TOML: {exc}") from None
        try:
            return cls._from_data(path, data)
        except (KeyError, TypeError, ValueError) as exc:
            raise RangesUnavailable(path, f"is not a range file of version {FILE_VERSION}: {exc}") from None

    @classmethod
    def _from_data(cls, path: Path, data: dict) -> "RangeFile":
        if data.get("version") != FILE_VERSION:
            raise ValueError(f"version = {data.get('version')!r}")
        sources = {str(k): str(v) for k, v in _table(data, "sources").items()}
        config = dict(_table(data, "config"))
        entries = []
        for d in data["design"]:
            over = dict(_table(d, "overrides"))
            signals = _table(d, "signals")
            formats = {}
            for name, (unit, rule, _) in GROUPS.items():
                s = signals[name]
                frac = s["frac"]
                if not isinstance(frac, int) or isinstance(frac, bool) or not 0 <= frac <= 31:
                    raise ValueError(f"signals.{name}.frac = {frac!r}")
                formats[name] = SignalRange(name=name, unit=unit, rule=rule, seen=float(s["seen"]),
                                            bound=float(s["bound"]), frac=frac)
            entries.append(RangeEntry(name=str(d["name"]), overrides=over, config={**config, **over},
                                      formats=formats))
        if not entries:
            raise ValueError("no [[design]]")
        return cls(path=path, configuration=str(data.get("configuration", "")), sources=sources, config=config,
                   entries=tuple(entries))

    # -- staleness --------------------------------------------------------------------
    def source_changes(self, now: Mapping[str, str] | None = None) -> list[str]:
        """The analysis's sources that differ from the file's, one line each."""
        now = source_digests() if now is None else now
        out = [f"{k} changed" for k in now if k in self.sources and self.sources[k] != now[k]]
        out += [f"{k} is new" for k in now if k not in self.sources]
        out += [f"{k} is gone" for k in self.sources if k not in now]
        return out

    def entry_for(self, cfg: Config) -> RangeEntry | None:
        """The entry analysed for ``cfg`` (equal relevant configuration), or None."""
        rel = relevant_config(cfg)
        for e in self.entries:
            if e.config == rel:
                return e
        return None

    def config_changes(self, cfg: Config) -> tuple[str, list[str]]:
        """(the nearest entry's name, its fields that differ from ``cfg``'s: value now and in the file)."""
        rel = relevant_config(cfg)

        def diff(e: RangeEntry) -> list[str]:
            out = [f"{k} = {_show(v)} (the file: {_show(e.config[k])})" for k, v in rel.items()
                   if k in e.config and e.config[k] != v]
            out += [f"{k} = {_show(v)} (not in the file)" for k, v in rel.items() if k not in e.config]
            out += [f"{k} (in the file, not a field now)" for k in e.config if k not in rel]
            return out
        best = min(self.entries, key=lambda e: (len(diff(e)), e.name != BASE_NAME))
        return best.name, diff(best)

    def formats(self, cfg: Config, sources: Mapping[str, str] | None = None) -> dict[str, SignalRange]:
        """The formats analysed for ``cfg``; :class:`RangesUnavailable` naming what changed when stale."""
        src = self.source_changes(sources)
        entry = self.entry_for(cfg)
        if entry is not None and not src:
            return dict(entry.formats)
        changes = list(src)
        if entry is None:
            name, fields = self.config_changes(cfg)
            changes += fields
            what = f"holds no analysis of this configuration (nearest: its {name!r}, which differs in " \
                   f"{_enum(fields)})"
            if src:
                what += f", and the analysis's sources changed since it was written ({_enum(src)})"
        else:
            what = f"is stale: the analysis's sources changed since it was written ({_enum(src)})"
        raise RangesUnavailable(self.path, what, changes)


def _table(d: Mapping, key: str) -> Mapping:
    t = d[key]
    if not isinstance(t, Mapping):
        raise TypeError(f"{key} is not a table")
    return t


def _show(v: Any) -> str:
    return repr(v) if isinstance(v, str) else _toml_value(v)


def _enum(items: Sequence[str], most: int = 6) -> str:
    items = list(items)
    if len(items) > most:
        return "; ".join(items[:most]) + f"; and {len(items) - most} more"
    return "; ".join(items)


# --- writing ---------------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in v) + '"'
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    raise TypeError(f"no TOML literal for {v!r}")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else _toml_value(k)


def _versions() -> str:
    import numpy
    import scipy
    return (f'{{ python = "{platform.python_version()}", numpy = "{numpy.__version__}", '
            f'scipy = "{scipy.__version__}" }}')


def render_range_file(base: Config, designs: Sequence[tuple[str, Config, Mapping[str, SignalRange]]],
                      sources: Mapping[str, str] | None = None) -> str:
    """The text of the range file of ``base`` holding ``designs``: (name, configuration, formats),
    the first of them ``base`` itself."""
    sources = source_digests() if sources is None else sources
    config = relevant_config(base)
    src = "".join(c if c.isprintable() else "?" for c in base.source)
    lines = [
        f"# Range analysis of the configuration {src}: the Q format of every signal group.",
        "# Written by `pll-codegen ranges --write`: keep it under version control beside the configuration,",
        "# like a lock file, and do not edit it. `generate`, `sim` and the other commands take the formats",
        "# from here instead of simulating, after checking the file against the configuration and the",
        "# analysis's sources below; when either changed they refuse it and say what changed.",
        "",
        f"version = {FILE_VERSION}",
        f"configuration = {_toml_value(src)}",
        f"made_with = {_versions()}  # for the record, not checked",
        "",
        "# sha256 of every module the range analysis executes and of the built-in scenarios it runs",
        "[sources]",
    ]
    lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in sources.items()]
    lines += ["", "# the configuration fields the formats depend on (pll: a PLL on the PCC voltage is analysed as the",
              "# default adaptive ATAN-PLL; the fields left out: pll_codegen.ranges.IRRELEVANT_FIELDS)",
              "[config]"]
    lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in config.items()]
    lines += ["", "# one entry per analysed configuration: this one and those its commands derive from it",
              "# (overrides: the fields in which it differs from [config]); per signal group: the largest |x|",
              "# seen in the float model's runs, the bound the format holds, the fraction bits of Q(31 - frac).frac"]
    for name, cfg, formats in designs:
        rel = relevant_config(cfg)
        over = {k: v for k, v in rel.items() if config.get(k, _MISSING) != v}
        lines += ["", "[[design]]", f"name = {_toml_value(name)}",
                  "overrides = { " + ", ".join(f"{_key(k)} = {_toml_value(v)}" for k, v in over.items()) + " }"
                  if over else "overrides = {}", "", "[design.signals]"]
        for g, r in formats.items():
            lines.append(f"{g} = {{ seen = {_toml_value(float(r.seen))}, bound = {_toml_value(float(r.bound))}, "
                         f"frac = {r.frac} }}  # Q{31 - r.frac}.{r.frac}" + (f" [{r.unit}]" if r.unit else "")
                         + f", {r.rule}")
    return "\n".join(lines) + "\n"


_MISSING = object()


def write_range_file(path: Path | str, base: Config,
                     designs: Sequence[tuple[str, Config, Mapping[str, SignalRange]]]) -> Path:
    """Write the range file (through a temporary file and a rename: never half a file)."""
    path = Path(path)
    text = render_range_file(base, designs)
    RangeFile._from_data(path, tomllib.loads(text))          # what is written reads back
    write_text_atomic(path, text)
    return path


# --- resolution ------------------------------------------------------------------------

def formats_for(cfg: Config, *, file: Path | str | None = None, analyse: bool | None = None
                ) -> dict[str, SignalRange]:
    """The Q formats of ``cfg`` from its range file (``file``, else :func:`default_path`).

    When no file holds a fresh analysis of ``cfg``: with ``analyse`` (or, when ``analyse``
    is None, after :func:`analyse_when_missing`) the analysis runs through the disk cache of
    :func:`pll_codegen.ranges.analyse`; else :class:`RangesUnavailable` says why (the file is
    missing, or stale: which sources and which fields changed)."""
    path = Path(file) if file is not None else default_path(cfg)
    try:
        if path is None:
            raise RangesUnavailable(None, f"the configuration {cfg.source} is not a file, so it has no range file")
        if not path.is_file():
            raise RangesUnavailable(path, "is not a file" if path.exists() else "does not exist")
        return RangeFile.load(path).formats(cfg)
    except RangesUnavailable:
        if analyse or (analyse is None and _ANALYSE_WHEN_MISSING):
            return analyse_cached(cfg)
        raise


def analyse_cached(cfg: Config) -> dict[str, SignalRange]:
    """The analysis of ``cfg`` (simulated, about 40 s, unless the disk cache has it)."""
    return _ranges.analyse(cfg, use_cache=True)
