"""Burst loss (Gilbert-Elliott) gives the loss rate and the mean burst length its spec asks for, or the
spec is refused: a burst of mean length ``burst`` needs at least one delivered datagram after it, so no
link loses more than ``burst / (1 + burst)`` of its datagrams.

The statistics are measured over a fixed number of datagrams with fixed seeds (deterministic: they
cannot flake), against bounds of 5 standard deviations of the two-state Markov chain's estimates
(so the bounds are not tuned to the seeds either)."""

from __future__ import annotations

import math
import re

import pytest

from sitl.impair import ImpairSpec, LinkImpairment

N = 40_000
LOSSES = (0.05, 0.2, 0.5, 0.8, 0.95)
BURSTS = (1.0, 2.0, 4.0, 10.0)
# the largest loss each burst length allows (the good state lasts exactly one datagram)
BOUNDARY = tuple((b / (1.0 + b), b) for b in BURSTS)


def _loss_runs(spec: ImpairSpec, seed: int) -> tuple[int, list[int]]:
    """Submit N datagrams through one direction; (how many were lost, the lengths of the loss bursts)."""
    ch = LinkImpairment(spec, seed=seed).up
    lost, runs, run = 0, [], 0
    for k in range(N):
        before = ch.stats["lost"]
        ch.submit(k, k * 1000)
        ch.due(k * 1000)
        if ch.stats["lost"] != before:
            lost += 1
            run += 1
        elif run:
            runs.append(run)
            run = 0
    if run:
        runs.append(run)
    return lost, runs


def _sigma_rate(loss: float, burst: float) -> float:
    """Standard deviation of the loss rate measured over N datagrams of the stationary chain
    (p = good -> bad, r = 1 / burst = bad -> good; lag-1 correlation 1 - p - r)."""
    r = 1.0 / burst
    p = min(1.0, loss * r / (1.0 - loss))  # min(): an impossible spec is measured, not a math error
    rho = 1.0 - p - r
    return math.sqrt(loss * (1.0 - loss) / N * (1.0 + rho) / max(1e-9, 1.0 - rho))


@pytest.mark.parametrize(("loss", "burst"), [(lo, b) for lo in LOSSES for b in BURSTS] + list(BOUNDARY))
def test_every_accepted_burst_spec_gives_its_loss_rate_and_mean_burst(loss: float, burst: float) -> None:
    text = f"loss={loss!r},burst={burst!r}"
    try:
        spec = ImpairSpec.parse(text)
    except ValueError:
        assert loss > burst / (1.0 + burst) + 1e-12, f"{text} is producible but was refused"
        return
    lost, runs = _loss_runs(spec, seed=11)
    rate = lost / N
    assert abs(rate - loss) <= 5.0 * _sigma_rate(loss, burst) + 1.0 / N, (text, rate)
    # burst lengths are geometric with mean `burst` (sd sqrt(1 - r) / r)
    r = 1.0 / burst
    mean = sum(runs) / len(runs)
    sd_mean = math.sqrt(1.0 - r) / r / math.sqrt(len(runs))
    assert abs(mean - burst) <= 5.0 * sd_mean + 1e-9, (text, mean)


@pytest.mark.parametrize(("text", "most"), [
    ("loss=0.8,burst=1", "0.5"),
    ("burst=1,loss=0.8", "0.5"),
    ("loss=0.9,burst=4", "0.8"),
    ("loss=0.99,burst=10", "0.909091"),
])
def test_a_burst_spec_that_cannot_be_produced_is_refused_with_the_range(text: str, most: str) -> None:
    with pytest.raises(ValueError, match=re.escape(f"outside allowed range [0, {most}]")) as exc:
        ImpairSpec.parse(text)
    msg = str(exc.value)
    assert msg.startswith("impair: loss=") and "burst=" in msg


def test_the_largest_producible_loss_is_accepted() -> None:
    for loss, burst in BOUNDARY:
        assert ImpairSpec.parse(f"loss={loss!r},burst={burst:g}").loss == loss


def test_a_spec_built_directly_is_checked_as_well() -> None:
    with pytest.raises(ValueError, match=re.escape("loss=0.8 with burst=1 outside allowed range [0, 0.5]")):
        LinkImpairment(ImpairSpec(loss=0.8, burst=1.0))
    assert LinkImpairment(ImpairSpec(loss=0.8, burst=4.0)).spec.loss == 0.8
