"""The sweep spec (TOML): what to vary, over which data, with which seeds, ranked by what.

::

    kind = "detector"            # detector | train | sim
    data = "../data/default"     # dataset root, relative to this file
    seeds = [0]                  # every point runs once per seed (default [0])
    metric = "accuracy"          # rank by this (default: the kind's first metric)
    split = "train"              # a kind option (detector: train | test | all)

    [fixed]                      # settings held at one value (optional)
    "otsu.bins" = 128

    [grid]                       # every combination, in this order ...
    "otsu.min_threshold_m_s2" = [0.1, 0.2]
    "otsu.overflow" = ["ignore", "last_bin"]

    # ... or, instead of [grid], seeded random samples:
    # [random]
    # samples = 16
    # seed = 7
    # [random.space]
    # "otsu.min_threshold_m_s2" = { uniform = [0.0, 0.3] }
    # "otsu.memory_samples" = { int = [10000, 90000] }     # inclusive
    # "train.lr" = { log_uniform = [1e-4, 1e-2] }         # (a train spec)
    # "otsu.overflow" = { choice = ["ignore", "last_bin"] }

Trial ``i`` is point ``i // len(seeds)`` with seed ``seeds[i % len(seeds)]``.
Every trial's settings are built into the kind's dataclasses at load, so a
value out of range is refused before anything runs. A trial's key hashes the
kind, its options, its full resolved settings, its seed and the data's
identity (:func:`data_identity`), so it does not depend on the trial's
position, the backend or the order of completion. Every problem raises
:class:`ConfigError` (or :class:`RecordingFormatError` for the data) naming the
file and the field.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pluto.runtime.errors import ConfigError, PlutoError
from pluto.sweep.kinds import TrialKind, Value, kind

COMMON_KEYS = ("kind", "data", "seeds", "metric", "fixed", "grid", "random")
DRAWS = ("uniform", "log_uniform", "int", "choice")


@dataclass(frozen=True)
class Trial:
    """One trial: its position, the settings it sets (fixed + swept), its seed and key."""

    index: int
    values: dict[str, Value]
    seed: int
    key: str


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated spec (see the module doc)."""

    path: Path
    kind: str
    data: Path
    options: dict[str, Any]
    seeds: tuple[int, ...]
    metric: str
    goal: str
    fixed: dict[str, Value]
    swept: tuple[str, ...]
    points: tuple[dict[str, Value], ...]

    def trial_kind(self) -> TrialKind:
        """The :class:`TrialKind` this spec runs."""
        return kind(self.kind)

    def trials(self, data_id: str) -> list[Trial]:
        """Every trial, in order, keyed with the data's identity ``data_id``."""
        k = self.trial_kind()
        out = []
        for i, (point, seed) in enumerate(itertools.product(self.points, self.seeds)):
            values = {**self.fixed, **point}
            ident = {"kind": self.kind, "options": self.options, "seed": seed, "data": data_id,
                     "settings": k.resolved(values, seed, self.options)}
            key = hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]
            out.append(Trial(i, values, seed, key))
        return out


def _table(doc: dict[str, Any], name: str, where: str) -> dict[str, Any]:
    value = doc.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: {name} must be a table ([{name}])")
    return value


def _int_list(value: object, where: str) -> tuple[int, ...]:
    if not isinstance(value, list) or not value or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        raise ConfigError(f"{where}={value!r}: expected a non-empty list of ints")
    return tuple(value)


def _grid(table: dict[str, Any], k: TrialKind, where: str) -> list[dict[str, Value]]:
    if not table:
        raise ConfigError(f"{where}: [grid] is empty; expected at least one setting with values")
    axes: list[list[Value]] = []
    for name, values in table.items():
        if not isinstance(values, list):
            raise ConfigError(f"{where}: [grid] {name}={values!r}: expected a list of values")
        if not values:
            raise ConfigError(f"{where}: [grid] {name} is empty; expected at least one value")
        axes.append([k.coerce(name, v, f"{where}: [grid]") for v in values])
    return [dict(zip(table, combo, strict=True)) for combo in itertools.product(*axes)]


def _draw(rng: np.random.Generator, rule: dict[str, Any], where: str) -> object:
    (how, arg), = rule.items()
    if how == "choice":
        if not isinstance(arg, list) or not arg:
            raise ConfigError(f"{where}: choice={arg!r}: expected a non-empty list")
        return arg[int(rng.integers(len(arg)))]
    if not (isinstance(arg, list) and len(arg) == 2 and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in arg)
            and arg[0] <= arg[1]):
        raise ConfigError(f"{where}: {how}={arg!r}: expected [low, high] numbers, low <= high")
    lo, hi = arg
    if how == "int":
        if not (isinstance(lo, int) and isinstance(hi, int)):
            raise ConfigError(f"{where}: int={arg!r}: expected [low, high] ints")
        return int(rng.integers(lo, hi + 1))
    if how == "log_uniform":
        if lo <= 0:
            raise ConfigError(f"{where}: log_uniform={arg!r}: expected 0 < low <= high")
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


def _random(table: dict[str, Any], k: TrialKind, where: str) -> list[dict[str, Value]]:
    extra = set(table) - {"samples", "seed", "space"}
    if extra:
        raise ConfigError(f"{where}: [random] {sorted(extra)[0]!r}: expected samples, seed, space")
    samples, seed = table.get("samples"), table.get("seed", 0)
    if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
        raise ConfigError(f"{where}: [random] samples={samples!r}: expected an int >= 1")
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ConfigError(f"{where}: [random] seed={seed!r}: expected an int")
    space = table.get("space", {})
    if not isinstance(space, dict) or not space:
        raise ConfigError(f"{where}: [random.space] is empty; expected at least one setting")
    for name, rule in space.items():
        k.setting_type(name, f"{where}: [random.space]")
        if not (isinstance(rule, dict) and len(rule) == 1 and next(iter(rule)) in DRAWS):
            raise ConfigError(f"{where}: [random.space] {name}={rule!r}: expected one of "
                              + ", ".join(f"{{ {d} = [...] }}" for d in DRAWS))
    rng = np.random.default_rng(seed)
    return [{name: k.coerce(name, _draw(rng, rule, f"{where}: [random.space] {name}"),
                            f"{where}: [random.space]")
             for name, rule in space.items()} for _ in range(samples)]


def load(path: Path) -> SweepSpec:
    """Read and validate the spec at ``path`` (see the module doc for what is refused)."""
    path = Path(path)
    where = str(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{where}: sweep spec not found; expected a TOML file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: not valid TOML ({exc})") from None
    name = doc.get("kind")
    if not isinstance(name, str):
        raise ConfigError(f"{where}: kind={name!r}: expected a string (detector, train, sim)")
    k = kind(name)
    unknown = sorted(set(doc) - set(COMMON_KEYS) - set(k.options))
    if unknown:
        allowed = ", ".join((*COMMON_KEYS, *k.options))
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} for kind {name!r}; "
                          f"expected one of {allowed}")
    options: dict[str, Any] = {}
    for oname, opt in k.options.items():
        value = doc.get(oname, opt.default)
        if not isinstance(value, opt.type) or isinstance(value, bool) != (opt.type is bool) or (
                opt.choices and value not in opt.choices):
            expected = f"one of {opt.choices}" if opt.choices else opt.type.__name__
            raise ConfigError(f"{where}: {oname}={value!r}: expected {expected}")
        options[oname] = value
    data = doc.get("data")
    if not isinstance(data, str) or not data:
        raise ConfigError(f"{where}: data={data!r}: expected the dataset folder as a string")
    root = (path.parent / data).resolve()
    if not root.is_dir():
        raise ConfigError(f"{where}: data={data!r}: folder {root} not found; expected a Pluto "
                          "dataset root (pluto data synth)")
    k.check_data(root, options)
    seeds = _int_list(doc.get("seeds", [0]), f"{where}: seeds")
    metric = doc.get("metric", next(iter(k.metrics)))
    if metric not in k.metrics:
        raise ConfigError(f"{where}: metric={metric!r}: expected one of {', '.join(k.metrics)}")
    fixed = {n: k.coerce(n, v, f"{where}: [fixed]") for n, v in _table(doc, "fixed", where).items()}
    grid, rand = _table(doc, "grid", where), _table(doc, "random", where)
    if ("grid" in doc) == ("random" in doc):
        raise ConfigError(f"{where}: expected exactly one of a [grid] or a [random] table")
    points = _grid(grid, k, where) if "grid" in doc else _random(rand, k, where)
    swept = tuple(grid) if "grid" in doc else tuple(rand.get("space", {}))
    both = sorted(set(fixed) & set(swept))
    if both:
        raise ConfigError(f"{where}: {both[0]!r} is both fixed and swept; expected one of them")
    for i, point in enumerate(points):
        for seed in seeds:
            try:
                k.build({**fixed, **point}, seed, options)
            except PlutoError as exc:
                raise ConfigError(f"{where}: point {i} {point}: {exc}") from None
    return SweepSpec(path, name, root, options, seeds, metric, k.metrics[metric], fixed, swept,
                     tuple(points))


def data_identity(root: Path, flavour: str | None) -> str:
    """SHA-256 over the relative paths and contents of the data files a kind reads.

    Hidden files and folders (atomic temporaries) are skipped; the files of
    ``root/flavour`` if that folder exists, else every file under ``root``.
    """
    base = root / flavour if flavour and (root / flavour).is_dir() else root
    h = hashlib.sha256()
    for p in sorted(base.rglob("*")):
        rel = p.relative_to(base)
        if p.is_file() and not any(part.startswith(".") for part in rel.parts):
            h.update(str(rel).encode() + b"\0")
            with p.open("rb") as fh:
                h.update(hashlib.file_digest(fh, "sha256").digest())
    return h.hexdigest()
