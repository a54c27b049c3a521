"""A sweep's specification, as data (TOML): what to vary, how to sample it, what to keep
and what passes.

::

    name = "tolerance"
    description = "component and sensor tolerances on the paper's power step"
    scenario = "paper_p_step"        # built-in name or a scenario file (beside the spec)
    config = "my.toml"               # optional: a configuration file (beside the spec)
    sampling = "lhs"                 # grid | monte_carlo | lhs
    runs = 1000                      # monte_carlo, lhs
    seed = 1
    metrics = ["events[1].current_settle_s", "final.phi_err_deg", "tripped"]

    [[parameter]]
    path = "scenario.plant.l_scale"  # the plant's L against the controller's
    uniform = [0.9, 1.1]             # or: values = [...], normal = [mean, std], tol_pct = 10

    [criteria]
    settles = "events[1].current_settle_s is not None and events[1].current_settle_s < 0.05"
    no_trip = "not tripped"

A parameter's ``path`` names a configuration field (``config.plant.lg_h``: the controller
is designed for it too) or a scenario field (``scenario.grid.frequency``,
``scenario.plant.lg_scale``, ``scenario.sensors.offset_lsb.ia``, ``scenario.event[1].grid_phase_jump``,
``scenario.p_ref``, ``scenario.enable_t``); without the prefix, a path that only one of them
has. ``tol_pct = x`` is uniform within +-x % of the base value. Every value is applied
to the base file's own table and validated as that file would be, so a point that
cannot be run is refused naming the field.

Samplings: ``grid`` (every combination of the parameters' ``values``), ``monte_carlo``
(independent draws from numpy's generator seeded with ``seed``) and ``lhs`` (a Latin
hypercube, ``scipy.stats.qmc.LatinHypercube``, seeded; mapped through each parameter's
inverse distribution). The same spec and seed give the same points.

Criteria are expressions over the keys of ``metrics.json`` (:mod:`host_sim.metrics`):
comparisons, ``and``/``or``/``not``, ``is None``, numbers, strings, ``abs()``, with
nested keys as ``events[1].current_settle_s``; nothing else is evaluated (no calls but
``abs``, no attributes of Python objects).
"""
from __future__ import annotations

import ast
import copy
import dataclasses
import difflib
import itertools
import math
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .config import _SECTIONS, Config, ConfigError, config_from_dict, load_config, read_toml
from .scenario import Scenario, parse_scenario, scenario_data

__all__ = ["SAMPLINGS", "DEFAULT_METRICS", "Parameter", "SweepSpec", "load_spec", "builtin_specs",
           "evaluate", "metric_value", "Criterion", "columns", "typed", "with_runs"]

SAMPLINGS = ("grid", "monte_carlo", "lhs")
DISTRIBUTIONS = ("values", "uniform", "normal", "tol_pct")
#: metrics kept when a spec names none
DEFAULT_METRICS = ("tripped", "final_state", "run_t_s", "trip_t_s", "faults", "final.phi_err_deg",
                   "final.f_hat_hz", "final.i_err_pct", "events[1].phase_settle_s", "events[1].current_settle_s")
_KNOWN = {"name", "description", "scenario", "config", "sampling", "runs", "seed", "metrics", "parameter",
          "criteria", "duration"}
_SCENARIO_TOP = {"p_ref", "enable_t", "duration", "grid", "plant", "sensors", "event"}
MAX_RUNS = 1_000_000


@dataclass(frozen=True)
class Parameter:
    """One swept parameter: ``path`` (as written), where it goes (``target``: ``config`` or
    ``scenario``; ``keys``: the path in that file's table, an event as ``("event", n, kind)``),
    its distribution and arguments, and the base value (for ``tol_pct``)."""
    path: str
    target: str
    keys: tuple
    dist: str
    args: tuple
    base: Any = None

    def value(self, u: float) -> Any:
        """The value at the quantile ``u`` in [0, 1) of its distribution."""
        if self.dist == "values":
            vals = self.args
            return vals[min(len(vals) - 1, int(u * len(vals)))]
        if self.dist == "uniform":
            lo, hi = self.args
            return lo + u * (hi - lo)
        if self.dist == "tol_pct":
            b, tol = self.base, self.args[0] / 100.0
            return b * (1.0 - tol + 2.0 * tol * u)
        from scipy.stats import norm
        mean, std = self.args
        return float(mean + std * norm.ppf(min(max(u, 1e-12), 1.0 - 1e-12)))


@dataclass(frozen=True)
class Criterion:
    name: str
    expr: str
    tree: ast.Expression


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep specification (:func:`load_spec`)."""
    name: str
    description: str
    source: str
    scenario_ref: str
    config_ref: str | None
    scenario_table: dict
    scenario_source: str
    config_table: dict
    config_source: str
    sampling: str
    runs: int
    seed: int
    parameters: tuple
    metrics: tuple
    criteria: tuple
    duration: float | None = None

    @property
    def base_config(self) -> Config:
        return config_from_dict(self.config_table, self.config_source)

    @property
    def base_scenario(self) -> Scenario:
        return parse_scenario(self._scn_table({}), self.scenario_source)

    def points(self) -> list[dict]:
        """The sweep's points: ``{path: value}`` each, in run order (deterministic)."""
        import numpy as np
        ps = self.parameters
        if self.sampling == "grid":
            return [dict(zip((p.path for p in ps), combo)) for combo in itertools.product(*(p.args for p in ps))]
        if self.sampling == "lhs":
            from scipy.stats import qmc
            u = qmc.LatinHypercube(d=len(ps), seed=self.seed).random(self.runs)
        else:
            u = np.random.default_rng(self.seed).random((self.runs, len(ps)))
        return [{p.path: _plain(p.value(float(u[k, j]))) for j, p in enumerate(ps)} for k in range(self.runs)]

    def _scn_table(self, point: dict) -> dict:
        t = copy.deepcopy(self.scenario_table)
        if self.duration is not None:
            t["duration"] = self.duration
            t["event"] = [e for e in t.get("event", []) if isinstance(e, dict) and e.get("t", 0) <= self.duration]
        t["name"] = str(t.get("name", "sweep"))
        for p in self.parameters:
            if p.target == "scenario" and p.path in point:
                _put(t, p.keys, point[p.path])
        return t

    def apply(self, point: dict) -> tuple[Config, Scenario]:
        """The configuration and scenario of a point, validated (a :class:`ConfigError`
        names the field when a value cannot be run)."""
        ct = copy.deepcopy(self.config_table)
        for p in self.parameters:
            if p.target == "config" and p.path in point:
                _put(ct, p.keys, point[p.path])
        try:
            cfg = config_from_dict(ct, self.config_source)
            scn = parse_scenario(self._scn_table(point), self.scenario_source)
        except ConfigError as e:
            raise ConfigError(f"point {point}: {e.field}", e.value, e.reason) from None
        return cfg, scn

    def passed(self, metrics: dict) -> dict:
        """Each criterion's verdict on a run's metrics (False when it cannot be evaluated)."""
        out = {}
        for c in self.criteria:
            try:
                out[c.name] = bool(evaluate(c.tree, metrics))
            except (KeyError, TypeError, IndexError, ArithmeticError, RecursionError, ValueError):
                out[c.name] = False                     # a metric missing or None, a division by zero
        return out


def _plain(v):
    return float(v) if isinstance(v, float) or hasattr(v, "dtype") and v.dtype.kind == "f" else v


def _put(table: dict, keys: tuple, value) -> None:
    if keys[0] == "event":
        table["event"][keys[1]][keys[2]] = value
        return
    for k in keys[:-1]:
        table = table.setdefault(k, {})
    table[keys[-1]] = value


# --- criteria: a small evaluator over metrics.json -----------------------------------------

_CMP = {ast.Lt: lambda a, b: a < b, ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b,
        ast.GtE: lambda a, b: a >= b, ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b,
        ast.Is: lambda a, b: a is b, ast.IsNot: lambda a, b: a is not b,
        ast.In: lambda a, b: a in b, ast.NotIn: lambda a, b: a not in b}


def _check_tree(node: ast.AST, where: str, expr: str) -> None:
    allowed = (ast.Expression, ast.BoolOp, ast.And, ast.Or, ast.UnaryOp, ast.Not, ast.USub, ast.Compare,
               ast.Name, ast.Load, ast.Constant, ast.Subscript, ast.Attribute, ast.Call, ast.BinOp,
               ast.Add, ast.Sub, ast.Mult, ast.Div, ast.List, ast.Tuple, *_CMP)
    for n in ast.walk(node):
        if not isinstance(n, allowed):
            raise ConfigError(where, expr, f"{type(n).__name__} is not allowed in a criterion (comparisons, "
                              "and/or/not, numbers, strings, metric names, abs())")
        if isinstance(n, ast.Call) and not (isinstance(n.func, ast.Name) and n.func.id == "abs" and len(n.args) == 1):
            raise ConfigError(where, expr, "the only call a criterion may make is abs(x)")


def evaluate(node: ast.AST, m: dict) -> Any:
    """The value of a checked criterion's tree on the metrics ``m``."""
    if isinstance(node, ast.Expression):
        return evaluate(node.body, m)
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name):
        if node.id in ("None", "True", "False"):
            return {"None": None, "True": True, "False": False}[node.id]
        return m[node.id]
    if isinstance(node, ast.Attribute):
        return evaluate(node.value, m)[node.attr]
    if isinstance(node, ast.Subscript):
        return evaluate(node.value, m)[evaluate(node.slice, m)]
    if isinstance(node, ast.BoolOp):
        vals = (evaluate(v, m) for v in node.values)
        return all(vals) if isinstance(node.op, ast.And) else any(vals)
    if isinstance(node, ast.UnaryOp):
        v = evaluate(node.operand, m)
        return (not v) if isinstance(node.op, ast.Not) else -v
    if isinstance(node, ast.Compare):
        left = evaluate(node.left, m)
        for op, right in zip(node.ops, node.comparators):
            r = evaluate(right, m)
            if not _CMP[type(op)](left, r):
                return False
            left = r
        return True
    if isinstance(node, ast.Call):
        return abs(evaluate(node.args[0], m))
    if isinstance(node, ast.BinOp):
        a, b = evaluate(node.left, m), evaluate(node.right, m)
        op = type(node.op)
        return a + b if op is ast.Add else a - b if op is ast.Sub else a * b if op is ast.Mult else a / b
    if isinstance(node, (ast.List, ast.Tuple)):
        return [evaluate(e, m) for e in node.elts]
    raise TypeError(type(node).__name__)


def metric_value(m: dict, path: str) -> Any:
    """A metric by its path (``events[1].current_settle_s``); None when the run has none."""
    try:
        return evaluate(ast.parse(path, mode="eval"), m)
    except (KeyError, IndexError, TypeError, SyntaxError, ArithmeticError, RecursionError, ValueError):
        return None


def columns(spec: "SweepSpec") -> list[str]:
    """The columns of a sweep's rows (results.csv, results.parquet), in order."""
    return (["run"] + [p.path for p in spec.parameters] + list(spec.metrics)
            + [f"pass.{c.name}" for c in spec.criteria] + ["pass", "error", "wall_s"])



def typed(spec: "SweepSpec", rows: list[dict]) -> dict[str, list]:
    """The rows' columns with their types back (numbers, booleans, None for empty cells)."""
    def conv(v):
        if v is None or v == "":
            return None
        if isinstance(v, (int, float, bool)):
            return v
        if v in ("True", "False"):
            return v == "True"
        try:
            return int(v)
        except ValueError:
            pass
        try:
            return float(v)
        except ValueError:
            return v
    cols = columns(spec)
    return {c: [conv(r.get(c)) for r in rows] for c in cols}



# --- the loader -----------------------------------------------------------------------------

def _config_table(cfg_ref: str | None, where: Path | None) -> tuple[dict, str]:
    import tomllib

    from .config import _merge, _section_dict, default_config_text
    base = {name: _section_dict(cls) for name, cls in _SECTIONS.items()}
    base = _merge(base, tomllib.loads(default_config_text()))
    if cfg_ref is None:
        return base, "<default>"
    p = Path(cfg_ref)
    if not p.is_absolute() and where is not None:
        p = where / p
    load_config(p)                                   # the file's own checks first
    return _merge(base, read_toml(p, "config")), str(p)


def _resolve(path: str, cfg_table: dict, scn_table: dict) -> tuple[str, tuple]:
    """(target, keys) of a parameter path."""
    m = re.fullmatch(r"(?:(config|scenario)\.)?(.+)", path)
    prefix, rest = m.group(1), m.group(2)
    ev = re.fullmatch(r"event\[(\d+)\]\.(\w+)", rest)
    if ev:
        if prefix == "config":
            raise ConfigError("parameter.path", path, "the configuration has no events")
        n, kind = int(ev.group(1)), ev.group(2)
        events = scn_table.get("event", [])
        if n >= len(events):
            raise ConfigError("parameter.path", path, f"the scenario has {len(events)} events (event[0].."
                              f"event[{len(events) - 1}])")
        if kind not in events[n]:
            raise ConfigError("parameter.path", path, f"event[{n}] has no {kind!r} (it has: "
                              + ", ".join(events[n]) + ")")
        return "scenario", ("event", n, kind)
    keys = tuple(rest.split("."))
    in_cfg = len(keys) == 2 and keys[0] in cfg_table and keys[1] in cfg_table[keys[0]]
    in_scn = (keys[0] in _SCENARIO_TOP and keys[0] != "event" and (
        (len(keys) == 1 and keys[0] in ("p_ref", "enable_t", "duration")) or
        (len(keys) == 2 and keys[0] == "grid" and keys[1] in ("frequency", "amplitude")) or
        (len(keys) == 2 and keys[0] == "plant" and keys[1] in ("lg_scale", "rg_scale", "l_scale", "c_scale",
                                                              "vdc_scale")) or
        (len(keys) == 3 and keys[0] == "sensors" and keys[1] in ("gain_pct", "offset_lsb"))))
    if prefix == "config" and not in_cfg or prefix == "scenario" and not in_scn or not (in_cfg or in_scn):
        known = [f"config.{s}.{f}" for s in cfg_table for f in cfg_table[s]]
        near = difflib.get_close_matches(rest, [k.split(".", 1)[1] for k in known], n=1)
        raise ConfigError("parameter.path", path, "neither a configuration field (section.field) nor a scenario "
                          "field (grid.frequency, plant.lg_scale, sensors.offset_lsb.ia, event[n].kind, p_ref, ...)"
                          + (f"; did you mean {near[0]}?" if near else ""))
    if in_cfg and in_scn and prefix is None:
        raise ConfigError("parameter.path", path, "both the configuration and the scenario have it: write "
                          f"config.{rest} or scenario.{rest}")
    return ("config" if (prefix == "config" or (prefix is None and in_cfg)) else "scenario"), keys


def _base_value(target: str, keys: tuple, cfg_table: dict, scn_table: dict):
    if keys[0] == "event":
        return scn_table["event"][keys[1]][keys[2]]
    t = cfg_table if target == "config" else scn_table
    for k in keys:
        if not isinstance(t, dict) or k not in t:
            return 1.0 if keys[-1].endswith("_scale") else (0.0 if target == "scenario" and keys[0] == "sensors"
                                                             else None)
        t = t[k]
    return t


def _number(field: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(field, v, "must be a finite number")
    return float(v)


def _parameter(n: int, raw: Any, cfg_table: dict, scn_table: dict, sampling: str) -> Parameter:
    where = f"parameter[{n}]"
    if not isinstance(raw, dict):
        raise ConfigError(where, raw, "must be a table with path and one of " + ", ".join(DISTRIBUTIONS))
    for k in raw:
        if k not in ("path", *DISTRIBUTIONS):
            raise ConfigError(f"{where}.{k}", raw[k], "unknown field (expected path, " + ", ".join(DISTRIBUTIONS)
                              + ")")
    if not isinstance(raw.get("path"), str):
        raise ConfigError(f"{where}.path", raw.get("path"), "missing, or not a string")
    dists = [d for d in DISTRIBUTIONS if d in raw]
    if len(dists) != 1:
        raise ConfigError(where, raw, "must have exactly one of " + ", ".join(DISTRIBUTIONS))
    dist = dists[0]
    target, keys = _resolve(raw["path"], cfg_table, scn_table)
    a = raw[dist]
    f = f"{where}.{dist}"
    if sampling == "grid" and dist != "values":
        raise ConfigError(f, a, "a grid sampling takes values = [...] for every parameter")
    if dist == "values":
        if not isinstance(a, list) or not a:
            raise ConfigError(f, a, "must be a non-empty array")
        args = tuple(a)
    elif dist in ("uniform", "normal"):
        if not isinstance(a, list) or len(a) != 2:
            raise ConfigError(f, a, "must be [lo, hi]" if dist == "uniform" else "must be [mean, std]")
        args = (_number(f"{f}[0]", a[0]), _number(f"{f}[1]", a[1]))
        if dist == "uniform" and not args[0] < args[1]:
            raise ConfigError(f, a, "must be [lo, hi] with lo < hi")
        if dist == "normal" and not args[1] > 0:
            raise ConfigError(f"{f}[1]", a[1], "the standard deviation must be > 0")
    else:
        tol = _number(f, a)
        if not 0 < tol < 100:
            raise ConfigError(f, a, "must be in (0, 100) [%]")
        args = (tol,)
    base = _base_value(target, keys, cfg_table, scn_table)
    if dist == "tol_pct" and (isinstance(base, bool) or not isinstance(base, (int, float))):
        raise ConfigError(f, a, f"{raw['path']} has no numeric base value to take a tolerance of ({base!r})")
    if dist == "tol_pct" and base == 0:
        raise ConfigError(f, a, f"{raw['path']} is 0 in the base: a tolerance in % of it is nothing")
    return Parameter(path=raw["path"], target=target, keys=keys, dist=dist, args=args, base=base)


def load_spec(path_or_name: str | Path, data: dict | None = None) -> SweepSpec:
    """A sweep specification: a built-in one by name (:func:`builtin_specs`) or a TOML file
    (``data``: its table, already read). Every field is checked, and one point is applied
    (the base values) so that a spec that cannot run is refused before any work.

    Raises
    ------
    ConfigError
        Naming the field, the value and the reason.
    """
    s = str(path_or_name)
    where: Path | None
    if data is None:
        if s in builtin_specs():
            data = __import__("tomllib").loads(_builtin_dir().joinpath(s + ".toml").read_text(encoding="utf-8"))
            source, where = f"<builtin sweep {s}>", None
        else:
            p = Path(s)
            if not p.is_file():
                near = difflib.get_close_matches(s, builtin_specs(), n=1)
                raise ConfigError("SPEC", s, "neither a built-in sweep (" + ", ".join(builtin_specs())
                                  + ") nor a readable file" + (f"; did you mean {near[0]}?" if near else ""))
            data, source, where = read_toml(p, "SPEC"), str(p), p.parent
    else:
        source, where = s, Path(s).parent
    if not isinstance(data, dict):
        raise ConfigError("SPEC", data, "must be a table")
    for k in data:
        if k not in _KNOWN:
            near = difflib.get_close_matches(str(k), sorted(_KNOWN), n=1)
            raise ConfigError(k, data[k], "unknown field" + (f" (did you mean {near[0]}?)" if near else
                                                              " (expected one of " + ", ".join(sorted(_KNOWN)) + ")"))
    name = data.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise ConfigError("name", name, "missing, or not letters, digits, _ - .")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError("description", desc, "must be a string")
    scn_ref = data.get("scenario")
    if not isinstance(scn_ref, str):
        raise ConfigError("scenario", scn_ref, "missing: a built-in scenario name or a scenario file")
    from .scenario import builtin_names
    if scn_ref not in builtin_names() and where is not None and not Path(scn_ref).is_absolute():
        scn_path = where / scn_ref
        scn_table, scn_source = scenario_data(scn_path if scn_path.is_file() else scn_ref, "scenario")
    else:
        scn_table, scn_source = scenario_data(scn_ref, "scenario")
    parse_scenario(scn_table, scn_source)
    cfg_ref = data.get("config")
    if cfg_ref is not None and not isinstance(cfg_ref, str):
        raise ConfigError("config", cfg_ref, "must be a configuration file's path")
    cfg_table, cfg_source = _config_table(cfg_ref, where)
    sampling = data.get("sampling", "lhs")
    if sampling not in SAMPLINGS:
        raise ConfigError("sampling", sampling, "must be one of " + ", ".join(SAMPLINGS))
    runs = data.get("runs", 100)
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise ConfigError("runs", runs, f"must be an integer in 1..{MAX_RUNS}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ConfigError("seed", seed, "must be an integer >= 0")
    duration = data.get("duration")
    if duration is not None:
        duration = _number("duration", duration)
        if not 0 < duration <= 100:
            raise ConfigError("duration", duration, "must be in (0, 100] [s]")
    if duration is not None:                        # the events the duration keeps are the ones a path names
        scn_table = dict(scn_table, event=[e for e in scn_table.get("event", [])
                                           if isinstance(e, dict) and e.get("t", 0) <= duration])
    raw_params = data.get("parameter", [])
    if not isinstance(raw_params, list) or not raw_params:
        raise ConfigError("parameter", raw_params, "missing: at least one [[parameter]]")
    params = tuple(_parameter(n, r, cfg_table, scn_table, sampling) for n, r in enumerate(raw_params))
    paths = [p.path for p in params]
    dup = {p for p in paths if paths.count(p) > 1}
    if dup:
        raise ConfigError("parameter.path", sorted(dup)[0], "swept twice")
    if sampling == "grid":
        runs = math.prod(len(p.args) for p in params)
        if runs > MAX_RUNS:
            raise ConfigError("parameter", len(params), f"the grid has {runs} points (at most {MAX_RUNS})")
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not all(isinstance(m, str) and m for m in metrics):
        raise ConfigError("metrics", metrics, "must be an array of metric paths (keys of metrics.json)")
    for m in metrics:
        try:
            if len(m) > 200:
                raise SyntaxError(m)
            ast.parse(m, mode="eval")
        except (SyntaxError, RecursionError, MemoryError, ValueError):
            raise ConfigError("metrics", m, "not a metric path (e.g. events[1].current_settle_s)") from None
    crit_raw = data.get("criteria", {})
    if not isinstance(crit_raw, dict):
        raise ConfigError("criteria", crit_raw, "must be a table: name = \"expression\"")
    criteria = []
    for cname, expr in crit_raw.items():
        f = f"criteria.{cname}"
        if not isinstance(expr, str):
            raise ConfigError(f, expr, "must be an expression in a string")
        if len(expr) > 2000:
            raise ConfigError(f, expr, "longer than 2000 characters")
        try:
            tree = ast.parse(expr, mode="eval")
        except SyntaxError as e:
            raise ConfigError(f, expr, f"not an expression ({e.msg})") from None
        except (RecursionError, MemoryError, ValueError):
            raise ConfigError(f, expr, "nested too deeply") from None
        _check_tree(tree, f, expr)
        criteria.append(Criterion(cname, expr, tree))
    spec = SweepSpec(name=name, description=desc, source=source, scenario_ref=scn_ref, config_ref=cfg_ref,
                     scenario_table=scn_table, scenario_source=scn_source, config_table=cfg_table,
                     config_source=cfg_source, sampling=sampling, runs=runs, seed=seed, parameters=params,
                     metrics=tuple(metrics), criteria=tuple(criteria), duration=duration)
    base = {p.path: (p.args[0] if p.dist == "values" else p.base if p.base is not None else p.value(0.5))
            for p in params}
    spec.apply(base)                                 # the base point must run
    return spec


def _builtin_dir():
    return resources.files("pll_codegen").joinpath("data/sweeps")


def builtin_specs() -> list[str]:
    """Names of the built-in sweeps (``pll-codegen sweep --list``)."""
    d = _builtin_dir()
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".toml")) if d.is_dir() else []


def with_runs(spec: SweepSpec, runs: int) -> SweepSpec:
    """The spec with another number of runs (monte_carlo, lhs)."""
    if spec.sampling == "grid":
        raise ConfigError("--runs", runs, "a grid sweep has the runs of its grid")
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise ConfigError("--runs", runs, f"must be an integer in 1..{MAX_RUNS}")
    return dataclasses.replace(spec, runs=runs)
