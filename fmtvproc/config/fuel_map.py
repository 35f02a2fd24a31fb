"""Engine fuel-rate map: fuel rate [kg/h] over engine speed [rpm] x brake torque [N·m] (study §4.4, Figure 12).

A map comes from a TOML config under ``configs/fuel_maps/`` (a ``[grid]`` table with ``speed_rpm``,
``torque_nm`` and ``fuel_kgph``, one row per speed) or from a ``bsfc_map`` artifact in long format (columns
``engine_speed_rpm, engine_torque_nm, fuel_kgph``, docs/contract.md §1). Either way the grid is checked: both axes
strictly increasing, torque starting at 0 (zero brake torque), fuel rates finite, >= 0 and non-decreasing in
torque at every speed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from fmtvproc.config.registry import resolve
from fmtvproc.config.toml_node import Node, Origin, _line_of
from fmtvproc.errors import ConfigError, InputDataError

ARTIFACT_COLUMNS = ("engine_speed_rpm", "engine_torque_nm", "fuel_kgph")
_KW_PER_NM_RPM = np.pi / 30.0 / 1000.0  # [kW per (N·m·rpm)] P = T·ω, ω = N·π/30


def _frozen(values, ndim: int) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"expected a {ndim}-D array, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class FuelMap:
    """Fuel rate ``fuel_kgph[i, j]`` [kg/h] at engine speed ``speed_rpm[i]`` [rpm] and brake torque
    ``torque_nm[j]`` [N·m]; all three arrays are read-only float64."""

    name: str
    description: str
    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    fuel_kgph: np.ndarray
    provenance: MappingProxyType
    path: Path

    def __post_init__(self):
        object.__setattr__(self, "speed_rpm", _frozen(self.speed_rpm, 1))
        object.__setattr__(self, "torque_nm", _frozen(self.torque_nm, 1))
        object.__setattr__(self, "fuel_kgph", _frozen(self.fuel_kgph, 2))
        if self.fuel_kgph.shape != (self.speed_rpm.size, self.torque_nm.size):
            raise ValueError(f"fuel_kgph has shape {self.fuel_kgph.shape}, "
                             f"expected {(self.speed_rpm.size, self.torque_nm.size)}")

    def _clamped(self, speed_rpm, torque_nm) -> tuple[np.ndarray, np.ndarray]:
        n = np.clip(np.asarray(speed_rpm, dtype=np.float64), self.speed_rpm[0], self.speed_rpm[-1])
        t = np.clip(np.asarray(torque_nm, dtype=np.float64), self.torque_nm[0], self.torque_nm[-1])
        return np.broadcast_arrays(n, t)

    def _bilinear(self, n: np.ndarray, t: np.ndarray) -> np.ndarray:
        s, q, f = self.speed_rpm, self.torque_nm, self.fuel_kgph
        i = np.clip(np.searchsorted(s, n, side="right") - 1, 0, s.size - 2)
        j = np.clip(np.searchsorted(q, t, side="right") - 1, 0, q.size - 2)
        u = (n - s[i]) / (s[i + 1] - s[i])
        v = (t - q[j]) / (q[j + 1] - q[j])
        return ((1 - u) * (1 - v) * f[i, j] + u * (1 - v) * f[i + 1, j]
                + (1 - u) * v * f[i, j + 1] + u * v * f[i + 1, j + 1])

    def fuel_kgph_at(self, speed_rpm, torque_nm) -> np.ndarray:
        """Fuel rate [kg/h] at engine speed [rpm] and brake torque [N·m]: bilinear in the grid, inputs clamped
        to its ends (the simulator limits torque to the full-load curve itself). Arrays broadcast."""
        return self._bilinear(*self._clamped(speed_rpm, torque_nm))[()]

    def bsfc_gpkwh_at(self, speed_rpm, torque_nm) -> np.ndarray:
        """Brake-specific fuel consumption [g/kWh] at engine speed [rpm] and brake torque [N·m], both clamped to
        the grid as in :meth:`fuel_kgph_at`; nan where the brake power is <= 0."""
        n, t = self._clamped(speed_rpm, torque_nm)
        power_kw = n * t * _KW_PER_NM_RPM
        fuel_gph = self._bilinear(n, t) * 1000.0
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(power_kw > 0, fuel_gph / power_kw, np.nan)[()]


def _check_grid(speed_rpm, torque_nm, fuel_kgph, fail: Callable[[str, str], None]) -> None:
    """Check the grid; ``fail(key, what)`` raises with the offending key and index, e.g. ``fuel_kgph[3][4]``."""
    for key, axis in (("speed_rpm", speed_rpm), ("torque_nm", torque_nm)):
        if axis.size < 2:
            fail(key, f"needs at least 2 values, has {axis.size}")
        if not np.all(np.isfinite(axis)):
            fail(f"{key}[{int(np.flatnonzero(~np.isfinite(axis))[0])}]", "must be finite")
        steps = np.flatnonzero(np.diff(axis) <= 0)
        if steps.size:
            k = int(steps[0]) + 1
            fail(f"{key}[{k}]", f"must increase strictly, {axis[k]:g} follows {axis[k - 1]:g}")
    if speed_rpm[0] <= 0:
        fail("speed_rpm[0]", f"must be positive, got {speed_rpm[0]:g}")
    if torque_nm[0] != 0:
        fail("torque_nm[0]", f"must be 0 (zero brake torque), got {torque_nm[0]:g}")
    bad = np.argwhere(~np.isfinite(fuel_kgph) | (fuel_kgph < 0))
    if bad.size:
        i, j = map(int, bad[0])
        fail(f"fuel_kgph[{i}][{j}]", f"must be finite and >= 0, got {fuel_kgph[i, j]:g}")
    drops = np.argwhere(np.diff(fuel_kgph, axis=1) < 0)
    if drops.size:
        i, j = int(drops[0][0]), int(drops[0][1]) + 1
        fail(f"fuel_kgph[{i}][{j}]", f"must not decrease with torque: {fuel_kgph[i, j]:g} kg/h at "
             f"{torque_nm[j]:g} N·m follows {fuel_kgph[i, j - 1]:g} kg/h at {torque_nm[j - 1]:g} N·m "
             f"({speed_rpm[i]:g} rpm)")


def _matrix(node: Node, key: str, rows: int, columns: int) -> np.ndarray:
    """A 2-D array of numbers ``key`` with ``rows`` rows of ``columns`` entries (TOML array of arrays)."""
    raw, _ = node._raw(key, False)
    if not isinstance(raw, list) or len(raw) != rows:
        node.error(key, f"must be an array of {rows} rows (one per speed), "
                        f"got {len(raw) if isinstance(raw, list) else repr(raw)}")
    for i, row in enumerate(raw):
        if not isinstance(row, list) or len(row) != columns:
            node.error(f"{key}[{i}]", f"must be an array of {columns} numbers (one per torque), "
                                      f"got {len(row) if isinstance(row, list) else repr(row)}")
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int | float):
                node.error(f"{key}[{i}][{j}]", f"must be a number, got {v!r}")
    return np.array(raw, dtype=np.float64)


def _load_toml(path: Path) -> FuelMap:
    root = Node.from_file(path)
    name = root.string("name")
    description = root.string("description")
    grid = root.child("grid")
    speed = np.array(grid.numbers("speed_rpm", min_length=2), dtype=np.float64)
    torque = np.array(grid.numbers("torque_nm", min_length=2), dtype=np.float64)
    fuel = _matrix(grid, "fuel_kgph", speed.size, torque.size)

    def fail(key: str, what: str):
        # the line of the array itself: an index such as fuel_kgph[3][4] has no line of its own to find
        dotted = grid.key_path(key)
        raise ConfigError(what, path=path, key=dotted, line=_line_of(root.text, dotted.split("[")[0]))

    _check_grid(speed, torque, fuel, fail)
    root.finish()
    return FuelMap(name=name, description=description, speed_rpm=speed, torque_nm=torque, fuel_kgph=fuel,
                   provenance=MappingProxyType(root.provenance), path=path)


def _load_artifact(path: Path) -> FuelMap:
    from fmtvproc.artifacts import read_table  # pandas and pyarrow, only for an artifact

    return fuel_map_from_artifact(read_table(path, schema="bsfc_map", required=ARTIFACT_COLUMNS))


def fuel_map_from_artifact(art) -> FuelMap:
    """A fuel map from a ``bsfc_map`` artifact already read (``fmtvproc.artifacts.read_table``), checked."""
    path = art.path
    table = art.table.loc[:, list(ARTIFACT_COLUMNS)]
    try:
        values = table.to_numpy(dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputDataError(f"non-numeric values in {', '.join(ARTIFACT_COLUMNS)} ({exc})", path=path,
                             hint="give numbers only") from exc
    if values.shape[0] == 0 or not np.all(np.isfinite(values[:, :2])):
        raise InputDataError("no rows, or an empty or non-finite speed or torque", path=path,
                             hint="give one row per grid node with finite engine_speed_rpm, engine_torque_nm")
    speed, i = np.unique(values[:, 0], return_inverse=True)
    torque, j = np.unique(values[:, 1], return_inverse=True)
    counts = np.zeros((speed.size, torque.size), dtype=int)
    np.add.at(counts, (i, j), 1)
    if np.any(counts > 1):
        a, b = np.argwhere(counts > 1)[0]
        raise InputDataError(f"grid node {speed[a]:g} rpm, {torque[b]:g} N·m appears {counts[a, b]} times",
                             path=path, hint="give each (engine_speed_rpm, engine_torque_nm) once")
    if np.any(counts == 0):
        missing = np.argwhere(counts == 0)
        shown = ", ".join(f"({speed[a]:g} rpm, {torque[b]:g} N·m)" for a, b in missing[:5])
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise InputDataError(f"incomplete grid: {len(missing)} of {counts.size} speed x torque nodes missing: "
                             f"{shown}{more}", path=path,
                             hint="give a fuel_kgph for every engine_speed_rpm x engine_torque_nm pair")
    fuel = np.empty(counts.shape)
    fuel[i, j] = values[:, 2]

    def fail(key: str, what: str):
        raise InputDataError(f"{key}: {what}", path=path, hint="fix the map, or rerun the stage that writes it")

    _check_grid(speed, torque, fuel, fail)
    origin = Origin("source", f"artifact {path.name} (schema {art.schema}, sources "
                              f"{', '.join(s.get('file', '?') for s in art.sources) or 'none'})")
    provenance = {f"grid.{key}": origin for key in ("speed_rpm", "torque_nm", "fuel_kgph")}
    return FuelMap(name=path.stem, description=f"fuel map read from {path.name}", speed_rpm=speed, torque_nm=torque,
                   fuel_kgph=fuel, provenance=MappingProxyType(provenance), path=path)


def load_fuel_map(ref: str | Path) -> FuelMap:
    """A fuel map by name (``configs/fuel_maps/<name>.toml``), by path to a ``.toml`` config, or by path to a
    ``.parquet``/``.csv`` artifact in long format (columns engine_speed_rpm [rpm], engine_torque_nm [N·m],
    fuel_kgph [kg/h])."""
    if Path(ref).suffix.lower() in (".parquet", ".csv"):
        return _load_artifact(Path(ref))
    return _load_toml(resolve("fuel_maps", ref))
