"""The compiled regulatory tick: RK4 against CVODES, its stability certificate, the fall-back."""

import numpy as np
import pytest

from columna_gym.operating_points import load_operating_points, operating_point
from columna_gym.regulatory.batch_block import batch_tick_block, run_ticks
from columna_gym.regulatory.closed_loop import (
    RK4_SAFE_RADIUS,
    TRAJ_FIELDS,
    ControllerState,
    LoopParams,
    TickSettings,
    loop_vector,
)

HOLD = LoopParams()
BOX = [(0.0, 0.0), (0.0, 10.0), (10.0, 0.0), (2.0, 6.0), (4.0, 3.0), (2.7, 3.2)]


def _hold(col, x, mv, *, method="rk4", feed=(1.0, 0.5, 1.0), n_ticks=100):
    """``n_ticks`` ticks of one column with the MVs held: (x, z, traj, block result); an
    integration error is raised."""
    z = ControllerState(v=mv, e_prev=(0, 0), limiter=(0.99, 0.01), filtered=(0.99, 0.01)).as_array()
    p = loop_vector(req=(0.99, 0.01), feed=feed, loops=HOLD, dt_min=0.05)
    out = run_ticks(col.model, TickSettings(method=method), x[None], z[None], p[None], n_ticks)
    if out.errors[0] is not None:
        raise out.errors[0]
    return out.x[0], out.z[0], out.traj[0], out


def test_rk4_region_contains_the_left_half_disc():
    z = RK4_SAFE_RADIUS * np.exp(1j * np.linspace(np.pi / 2, 3 * np.pi / 2, 2001))
    r = np.linspace(0, 1, 201)[:, None] * z[None, :]
    R = 1 + r + r**2 / 2 + r**3 / 6 + r**4 / 24
    assert np.abs(R).max() <= 1.0 + 1e-12


@pytest.mark.parametrize("mv", [(0.0, 0.0), (2.0, 6.0), (4.0, 3.0), (4.0, 6.0)])
@pytest.mark.parametrize("op", [(1.0, 0.5), (0.8, 0.45), (1.2, 0.55)])
def test_rk4_agrees_with_cvodes_across_the_mv_box(col, op, mv):
    x0 = operating_point(*op).natural_state
    feed = (op[0], op[1], 1.0)
    x_r, _, tr_r, _ = _hold(col, x0, mv, feed=feed)
    x_c, *_ = _hold(col, x0, mv, method="cvodes", feed=feed)
    assert np.abs(x_r - x_c).max() < 5e-6  # 5 min held at a box corner
    assert tr_r.shape == (len(TRAJ_FIELDS), 100)


def test_certificate_holds_over_the_mv_box_at_every_operating_point(col):
    """From every cached start state (33) and every box corner, the Gershgorin bound on
    h·|λ| of the first tick stays at ≈ 1.97, inside the 2.5 the region guarantees."""
    worst = 0.0
    for op in load_operating_points().values():
        for x0 in filter(lambda s: s is not None, (op.natural_state, op.pre_stage_state)):
            for mv in BOX:
                *_, out = _hold(col, x0, mv, feed=(op.F, op.zF, 1.0), n_ticks=1)
                worst = max(worst, float(out.certificate[0]))
    assert worst < 2.0


def test_uncertified_block_falls_back_to_cvodes(col):
    """A nearly drained reboiler (M_B = 0.03 kmol; its level loop drives B to −4.2 kmol/min
    while it refills) has |λ| ≈ 370 /min: the certificate fails and the block is redone
    implicitly, matching pure CVODES."""
    x0 = col.nominal_state().copy()
    x0[41] = 0.03
    blk = batch_tick_block(col.model, TickSettings())
    before = blk.fallbacks
    x_r, _, _, out = _hold(col, x0, (2.7, 3.2))
    assert blk.fallbacks == before + 1 and out.certificate[0] > RK4_SAFE_RADIUS
    assert out.redone[0]
    x_c, _, _, _ = _hold(col, x0, (2.7, 3.2), method="cvodes")
    np.testing.assert_array_equal(x_r, x_c)


def test_draining_the_condenser_is_an_integration_error_not_garbage(col):
    """Full reflux over too little boilup (LT = 10, VB = 3 at F = 0.8) empties the drum at
    ≈ 7.5 kmol/min, in about 0.07 min: RK4 loses its certificate, the CVODES redo stops where
    the holdup reaches zero, and the error carries the last physical state."""
    from columna_gym import IntegrationError, NonPhysicalStateError

    x0 = operating_point(0.8, 0.45).natural_state
    with pytest.raises(IntegrationError, match="tick") as exc:
        _hold(col, x0, (10.0, 3.0), feed=(0.8, 0.45, 1.0))
    assert isinstance(exc.value, NonPhysicalStateError)
    assert 0 < exc.value.state[81] < 0.2 and exc.value.t < 0.2


def test_tick_and_fallback_summaries_come_from_the_model(col):
    """The constraint signals of the compiled tick and of the CVODES path are the model's own
    state_summary (one source for the hydraulics), so both paths agree."""
    x0 = operating_point(1.2, 0.55).natural_state
    _, _, tr_r, _ = _hold(col, x0, (4.0, 6.0), feed=(1.2, 0.55, 1.0))
    _, _, tr_c, _ = _hold(col, x0, (4.0, 6.0), method="cvodes", feed=(1.2, 0.55, 1.0))
    for name in ("y_D", "x_B", "M_D", "M_B", "x_min", "x_max", "L_min", "M_min"):
        i = TRAJ_FIELDS.index(name)
        np.testing.assert_allclose(tr_r[i], tr_c[i], atol=5e-6)
