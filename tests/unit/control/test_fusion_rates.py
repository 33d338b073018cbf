"""The position fusion's two rate bounds over time, whatever the source's rate: a fix moves the position by at
most ``max_rate`` (0.5 m/s) times the time since the fix before it, and the source's yaw turns the heading
the loops are closed in by at most ``heading_max_rate`` (0.5 rad/s). A source faster than the 100 Hz loop (a
200 or 500 Hz mocap, several fixes a period) and a burst of fixes queued over a stall take a drift back no
faster than a 30 Hz camera."""

from __future__ import annotations

import pytest

from flightctl.config import paper_config
from flightctl.control.hybrid import Autopilot, read_autopilot_config
from flightctl.messages import VehicleState

T = 0.01
AT_REST = VehicleState(0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))


def flight() -> tuple[Autopilot, list[float]]:
    ap = Autopilot(read_autopilot_config(paper_config(), "mpc", T=T))
    fusion = ap.attach_position()
    now = [0.0]
    fusion.clock = lambda: now[0]
    ap.reset(AT_REST)
    return ap, now


def periods_of(src_hz: float, seconds: float) -> list[list[float]]:
    """The fix times of a ``src_hz`` source in each period [s, after the period's start]: a fix every 1/src_hz."""
    out: list[list[float]] = []
    k = 0
    for j in range(round(seconds / T)):
        times = []
        while k / src_hz < (j + 1) * T - 1e-12:
            times.append(k / src_hz - j * T)
            k += 1
        out.append(times)
    return out


@pytest.mark.parametrize("src_hz", [30, 100, 200, 500])
def test_a_return_after_a_dropout_is_slewed_in_at_most_max_rate(src_hz: float) -> None:
    # at rest at x = 0, fixes there for 0.5 s, a 3 s dropout, then fixes at x = 0.2 m
    ap, now = flight()
    xs = []
    for j, times in enumerate(periods_of(src_hz, 4.0)):
        t0 = j * T
        x = 0.0 if t0 < 0.5 else 0.2
        fixes = [((x, 0.0, 1.0), (0.002,) * 3, T - dt) for dt in times if t0 < 0.5 or t0 >= 3.5]
        ap.set_position_fixes(fixes)  # each fix with its age at the period's end
        ap.estimate(AT_REST)
        ap.applied_hover()
        now[0] += T
        if t0 >= 3.5:
            xs.append(ap.estimators["pitch"].position)
    moved = xs[9]  # after 0.1 s of fixes back
    assert 0.02 < moved <= 0.5 * 0.1 + 0.006, (src_hz, moved)  # 0.5 m/s, and one fix interval of rounding


def test_a_burst_of_queued_fixes_moves_no_faster() -> None:
    # 200 Hz fixes at 0.2 m queued over a 0.2 s stall, all delivered in the period after it
    ap, now = flight()
    for _ in range(50):
        ap.set_position_fixes([((0.0, 0.0, 1.0), (0.002,) * 3, 0.0)])
        ap.estimate(AT_REST)
        ap.applied_hover()
        now[0] += T
    ap.set_position_fixes([((0.2, 0.0, 1.0), (0.002,) * 3, 0.2 - (i + 1) / 200) for i in range(40)])
    now[0] += 0.2
    ap.estimate(AT_REST)
    assert ap.estimators["pitch"].position <= 0.5 * 0.2 + 0.006


@pytest.mark.parametrize("src_hz", [50, 100, 200, 400])
def test_the_heading_turns_at_most_heading_max_rate(src_hz: float) -> None:
    # the source's yaw agrees, then says the heading is 1 rad off, for 0.4 s
    ap, now = flight()
    fusion = ap.fusion
    assert fusion is not None
    ap.set_heading_fixes([(0.0, 0.0)])
    ap.estimate(AT_REST)
    now[0] += T
    for times in periods_of(src_hz, 0.4):
        ap.set_heading_fixes([(1.0, T - dt) for dt in times])
        ap.estimate(AT_REST)
        now[0] += T
    assert 0.1 < fusion.heading_offset <= 0.5 * 0.41 + 1e-9, (src_hz, fusion.heading_offset)


def test_a_burst_of_queued_yaws_turns_no_faster() -> None:
    ap, now = flight()
    fusion = ap.fusion
    assert fusion is not None
    ap.set_heading_fixes([(0.0, 0.0)])
    ap.estimate(AT_REST)
    now[0] += 0.2  # a 0.2 s stall: the 200 Hz yaws of it all come in the next period
    ap.set_heading_fixes([(1.0, 0.2 - (i + 1) / 200) for i in range(40)])
    ap.estimate(AT_REST)
    assert fusion.heading_offset <= 0.5 * 0.2 + 1e-9
