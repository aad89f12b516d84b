"""The benchmark's operating points: natural steady states at nominal MVs and on-spec
pre-stages on the 16-point grid (SPEC §2.4, §2.5), cached as package data.

Regenerate the cache with ``python scripts/generate_operating_points.py``; a test re-solves a
few points and compares them with the cache.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .column import ColumnA
from .errors import ColumnaError, InvalidInputError, PreStageInfeasibleError
from .files import atomic_write
from .params import ColumnAParameters
from .simulator import IntegratorSettings
from .spec import NOMINAL_OP, is_nominal, same_op
from .spec import SPEC as SPEC_TARGET
from .uncertainty import PlantParameters

__all__ = [
    "GRID_F",
    "GRID_ZF",
    "NOMINAL_OP",
    "OperatingPoint",
    "UnknownOperatingPointError",
    "compute_operating_point",
    "compute_operating_points",
    "grid_points",
    "load_operating_points",
    "operating_point",
    "plant_start_state",
    "save_operating_points",
]

GRID_F = (0.8, 0.9, 1.1, 1.2)
GRID_ZF = (0.45, 0.475, 0.525, 0.55)
_DATA_FILE = "operating_points.json"


class UnknownOperatingPointError(ColumnaError, KeyError):
    """The (F, zF) pair is not in the cache; the message lists the cached points."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


@dataclass(frozen=True, kw_only=True, eq=False)
class OperatingPoint:
    """One operating point (F kmol/min, zF mole fraction) with its two start states.

    Attributes:
        natural_state: LV-closed steady state at nominal LT, VB (target-acquisition start).
        LT_star, VB_star, pre_stage_state: the on-spec pre-stage (disturbance-rejection start),
            ``None`` when infeasible (then ``pre_stage_error`` says why).
        cond_natural, cond_pre_stage: cond(G_mv) at each state.
        drift_rel: ‖A − A_nom‖₂ / ‖A_nom‖₂ at the natural state.
    """

    F: float
    zF: float
    qF: float
    natural_state: np.ndarray
    cond_natural: float
    drift_rel: float
    LT_star: float | None
    VB_star: float | None
    pre_stage_state: np.ndarray | None
    cond_pre_stage: float | None
    pre_stage_error: str | None = None

    @property
    def key(self) -> tuple[float, float]:
        return (self.F, self.zF)

    @property
    def has_pre_stage(self) -> bool:
        return self.pre_stage_state is not None

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _STATES}
        d["natural_y_D"], d["natural_x_B"] = (
            float(self.natural_state[40]),
            float(self.natural_state[0]),
        )
        for name in _STATES:
            v = getattr(self, name)
            d[name] = None if v is None else v.tolist()
        return d

    @classmethod
    def from_json(cls, d: dict) -> OperatingPoint:
        kw = {f.name: d[f.name] for f in fields(cls)}
        for name in _STATES:
            kw[name] = None if kw[name] is None else np.array(kw[name])
        return cls(**kw)


_STATES = ("natural_state", "pre_stage_state")


def grid_points(*, include_nominal: bool = True) -> list[tuple[float, float]]:
    """The 16 grid points (F outer, zF inner), optionally preceded by the nominal point."""
    pts = [(F, zF) for F in GRID_F for zF in GRID_ZF]
    return [NOMINAL_OP, *pts] if include_nominal else pts


def compute_operating_point(
    col: ColumnA, F: float, zF: float, *, qF: float = 1.0, A_nom: np.ndarray | None = None
) -> OperatingPoint:
    """Solve one operating point from scratch (Newton on the exact Jacobian)."""
    p = col.params
    natural = col.steady_state(F=F, zF=zF, qF=qF)
    lin = col.linearize(natural, LT=p.L0, VB=p.V0, F=F, zF=zF, qF=qF)
    if A_nom is None:
        x_nom = col.nominal_state()
        A_nom = col.linearize(x_nom, LT=p.L0, VB=p.V0).A
    drift = lin.drift_from(A_nom)
    common = {"F": F, "zF": zF, "qF": qF, "natural_state": natural, "cond_natural": lin.cond}
    common["drift_rel"] = drift
    try:
        ps = col.pre_stage(F=F, zF=zF, qF=qF, target=SPEC_TARGET)
    except PreStageInfeasibleError as exc:
        return OperatingPoint(
            **common,
            LT_star=None,
            VB_star=None,
            pre_stage_state=None,
            cond_pre_stage=None,
            pre_stage_error=str(exc),
        )
    cond_ps = col.linearize(ps.state, LT=ps.LT, VB=ps.VB, F=F, zF=zF, qF=qF).cond
    return OperatingPoint(
        **common, LT_star=ps.LT, VB_star=ps.VB, pre_stage_state=ps.state, cond_pre_stage=cond_ps
    )


def compute_operating_points(
    col: ColumnA | None = None, points: list[tuple[float, float]] | None = None
) -> list[OperatingPoint]:
    """:func:`compute_operating_point` at each point (default: the grid and the nominal
    point), what ``scripts/generate_operating_points.py`` caches."""
    col = col or ColumnA()
    return [compute_operating_point(col, F, zF) for F, zF in (points or grid_points())]


def save_operating_points(ops: list[OperatingPoint], path: Path) -> None:
    """Write the cache whole or not at all (:func:`~columna_gym.files.atomic_write`)."""
    payload = {
        "schema_version": 1,
        "description": "Column A operating points: natural LV-closed steady states at nominal "
        "MVs and on-spec pre-stages (y_D = 0.99, x_B = 0.01). Regenerate with "
        "scripts/generate_operating_points.py.",
        "target": list(SPEC_TARGET),
        "points": [op.to_json() for op in ops],
    }
    atomic_write(path, json.dumps(payload, indent=1))


@lru_cache(maxsize=1)
def _cached() -> dict[tuple[float, float], OperatingPoint]:
    text = resources.files("columna_gym.data").joinpath(_DATA_FILE).read_text()
    return {(d["F"], d["zF"]): OperatingPoint.from_json(d) for d in json.loads(text)["points"]}


def load_operating_points() -> dict[tuple[float, float], OperatingPoint]:
    """All cached operating points keyed by (F, zF)."""
    return dict(_cached())


def operating_point(F: float, zF: float) -> OperatingPoint:
    """The cached point within 1e-6 of (F, zF); :class:`UnknownOperatingPointError` otherwise."""
    for (f, z), op in _cached().items():
        if same_op((f, z), (F, zF)):
            return op
    valid = ", ".join(f"({f:g}, {z:g})" for f, z in _cached())
    raise UnknownOperatingPointError(
        f"no cached operating point at (F={F:g}, zF={zF:g}); cached points: {valid}"
    )


class InfeasibleSubmetricError(ColumnaError):
    """Disturbance rejection was asked for at an operating point with no on-spec pre-stage."""


#: Off-grid points solved in this process (a training run resets on the same few points
#: thousands of times; a solve costs ~13 ms). The results are immutable once solved.
_SOLVED: dict[tuple, OperatingPoint] = {}


def start_state(
    col: ColumnA, op: tuple[float, float], submetric: str
) -> tuple[np.ndarray, tuple[float, float]]:
    """The episode's start (x0, (LT0, VB0)) for a sub-metric (SPEC §5.3).

    ``nominal``: Skogestad's steady state (only at (1, 0.5)); ``target_acquisition``: the
    natural steady state at nominal MVs; ``disturbance_rejection``: the on-spec pre-stage.
    Points outside the cache are solved on the spot; if that fails the error lists the
    cached points.
    """
    p = col.params
    F, zF = float(op[0]), float(op[1])
    nominal = is_nominal((F, zF))
    if submetric == "nominal":
        if not nominal:
            raise InvalidInputError(
                "submetric",
                f"'nominal' is the nominal point (1, 0.5) only; "
                f"at (F={F:g}, zF={zF:g}) use 'target_acquisition' or "
                "'disturbance_rejection'",
            )
        return col.nominal_state(), (p.L0, p.V0)
    try:
        opt = operating_point(F, zF)
    except UnknownOperatingPointError as miss:
        key = (col.params, col.level, col.steady_settings, F, zF)
        opt = _SOLVED.get(key)
        if opt is None:
            try:
                opt = _SOLVED[key] = compute_operating_point(col, F, zF)
            except ColumnaError as exc:
                raise UnknownOperatingPointError(f"{miss} (and solving it failed: {exc})") from exc
    if submetric == "target_acquisition":
        return opt.natural_state.copy(), (p.L0, p.V0)
    if submetric == "disturbance_rejection":
        if not opt.has_pre_stage:
            raise InfeasibleSubmetricError(
                f"no on-spec pre-stage at (F={F:g}, zF={zF:g}): {opt.pre_stage_error}"
            )
        return opt.pre_stage_state.copy(), (float(opt.LT_star), float(opt.VB_star))
    raise InvalidInputError(
        "submetric",
        f"unknown {submetric!r}; valid: nominal, target_acquisition, disturbance_rejection",
    )


@lru_cache(maxsize=8)
def _plant_column(params: ColumnAParameters) -> ColumnA:
    # interpreted CVODES: a JIT-compiled integrator per drawn plant would cost seconds each;
    # its own model: one drawn per episode is freed when this cache lets its column go
    return ColumnA(params=params, integrator=IntegratorSettings(jit=False), own_model=True)


@lru_cache(maxsize=512)
def _plant_start(
    plant: PlantParameters, op: tuple[float, float], submetric: str
) -> tuple[np.ndarray, tuple[float, float]]:
    col = _plant_column(plant.column_parameters())
    F, zF = op
    if submetric == "target_acquisition":
        x = col.steady_state(F=F, zF=zF, qF=plant.qF)
        return x, (col.params.L0, col.params.V0)
    try:
        ps = col.pre_stage(F=F, zF=zF, qF=plant.qF, target=SPEC_TARGET)
    except PreStageInfeasibleError as exc:
        raise InfeasibleSubmetricError(
            f"the plant {plant.as_dict()} has no on-spec pre-stage at (F={F:g}, zF={zF:g}): {exc}"
        ) from None
    return ps.state, (float(ps.LT), float(ps.VB))


def plant_start_state(
    plant: PlantParameters, op: tuple[float, float], submetric: str
) -> tuple[np.ndarray, tuple[float, float]]:
    """The start of an episode on a plant with constants ``plant`` (SPEC §5.3's definitions
    on that plant): ``nominal`` and ``disturbance_rejection`` its on-spec pre-stage (the
    regulatory layer has settled it on spec), ``target_acquisition`` its natural steady state
    at nominal MVs. Solved once per (plant, op, sub-metric) in a process."""
    if plant.nominal:
        raise InvalidInputError("plant", "the nominal plant starts from start_state()")
    key = (float(op[0]), float(op[1]))
    sm = "disturbance_rejection" if submetric == "nominal" else submetric
    if sm not in ("target_acquisition", "disturbance_rejection"):
        raise InvalidInputError("submetric", f"unknown {submetric!r}")
    x, mv = _plant_start(plant, key, sm)
    return x.copy(), mv
