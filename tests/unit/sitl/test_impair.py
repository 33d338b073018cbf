"""The seeded link impairments of the SITL (sitl/impair.py): spec parsing, loss and burst rates,
delay and reordering, duplication, outages, determinism."""

from __future__ import annotations

import pytest

from sitl.impair import ImpairSpec, LinkImpairment, parse_duration


def _run(spec: str, n: int = 20000, seed: int = 1, period_us: int = 1000) -> tuple[LinkImpairment, list[bytes]]:
    imp = LinkImpairment(spec, seed=seed)
    got: list[bytes] = []
    for k in range(n):
        t = k * period_us
        imp.up.submit(k.to_bytes(4, "big"), t)
        got += imp.up.due(t)
    got += imp.up.due(10**15)
    return imp, got


def test_spec_parses_every_key_and_prints_back() -> None:
    s = ImpairSpec.parse("loss=0.1,burst=4,delay=20ms,jitter=10ms,dup=0.01,outage=0.3s/5s")
    assert (s.loss, s.burst, s.delay_s, s.jitter_s, s.dup) == (0.1, 4.0, 0.02, 0.01, 0.01)
    assert (s.outage_s, s.outage_every_s, s.outage_random) == (0.3, 5.0, False)
    assert ImpairSpec.parse(str(s)) == s
    assert ImpairSpec.parse("outage=0.3s/~5s").outage_random
    assert ImpairSpec.parse("outage=500ms@2s").outage_at_s == 2.0
    assert ImpairSpec.parse("").clean


@pytest.mark.parametrize(("spec", "words"), [
    ("loss=1.5", "loss=1.5 outside allowed range [0, 1]"),
    ("lost=0.1", "unknown key 'lost'"),
    ("delay=fast", "delay='fast' is not a duration"),
    ("outage=0.3s", "DURATION/PERIOD"),
    ("burst=0.5", "burst=0.5 outside allowed range"),
    ("loss", "not KEY=VALUE"),
])
def test_bad_spec_names_the_key(spec: str, words: str) -> None:
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        ImpairSpec.parse(spec)


def test_durations() -> None:
    assert parse_duration("20ms") == pytest.approx(0.02)
    assert parse_duration("300us") == pytest.approx(3e-4)
    assert parse_duration("0.5") == 0.5


def test_clean_spec_delivers_everything_at_once_in_order() -> None:
    imp, got = _run("", n=1000)
    assert got == [k.to_bytes(4, "big") for k in range(1000)]
    assert imp.up.stats["delayed"] == 0 and imp.up.stats["reordered"] == 0


def test_iid_loss_rate() -> None:
    imp, got = _run("loss=0.1")
    assert len(got) / 20000 == pytest.approx(0.9, abs=0.01)
    assert imp.up.stats["lost"] == 20000 - len(got)


def test_burst_loss_keeps_the_rate_and_makes_bursts() -> None:
    imp, got = _run("loss=0.1,burst=8")
    assert len(got) / 20000 == pytest.approx(0.9, abs=0.02)
    seq = sorted(int.from_bytes(d, "big") for d in got)
    present = set(seq)
    runs, run = [], 0
    for k in range(20000):
        if k in present:
            if run:
                runs.append(run)
            run = 0
        else:
            run += 1
    mean_burst = sum(runs) / len(runs)
    assert mean_burst == pytest.approx(8, rel=0.25)  # iid loss at 10 % gives bursts of ~1.1


def test_delay_with_jitter_reorders_and_delays() -> None:
    imp, got = _run("delay=20ms,jitter=10ms", n=2000)
    assert sorted(got) == [k.to_bytes(4, "big") for k in range(2000)]  # nothing lost
    assert got != sorted(got)
    assert imp.up.stats["reordered"] > 100
    # nothing arrives before 10 ms: the first due call that returns anything is at >= 10 ms
    imp2 = LinkImpairment("delay=20ms,jitter=10ms", seed=1)
    imp2.up.submit(b"x", 0)
    assert imp2.up.due(9_999) == []
    nxt = imp2.up.next_due_us()
    assert nxt is not None and 10_000 <= nxt <= 30_000
    assert imp2.up.due(30_000) == [b"x"]


def test_delay_alone_keeps_order() -> None:
    imp, got = _run("delay=80ms", n=500)
    assert got == [k.to_bytes(4, "big") for k in range(500)]
    assert imp.up.stats["delayed"] == 500


def test_duplication() -> None:
    imp, got = _run("dup=0.05")
    assert len(got) - 20000 == imp.up.stats["duplicated"]
    assert imp.up.stats["duplicated"] / 20000 == pytest.approx(0.05, abs=0.01)


def test_periodic_outage_drops_the_window_in_both_directions() -> None:
    imp = LinkImpairment("outage=0.3s/5s", seed=0)
    lost_up, lost_down = [], []
    for k in range(12000):  # 12 s at 1 kHz
        t = k * 1000
        imp.up.submit(b"u", t)
        imp.down.submit(b"d", t)
        if not imp.up.due(t):
            lost_up.append(t)
        if not imp.down.due(t):
            lost_down.append(t)
    assert lost_up == lost_down
    assert lost_up[0] == 5_000_000 and lost_up[299] == 5_299_000 and lost_up[300] == 10_000_000
    assert len(lost_up) == 600 and imp.outages.count == 2


def test_one_shot_and_forced_outages() -> None:
    imp = LinkImpairment("outage=0.5s@2s")
    imp.up.submit(b"a", 0)  # the first datagram starts the schedule
    imp.up.submit(b"b", 2_100_000)
    imp.up.submit(b"c", 2_600_000)
    assert imp.up.due(3_000_000) == [b"a", b"c"]
    clean = LinkImpairment("")
    clean.outages.force(1_000_000, 0.2)
    clean.down.submit(b"x", 1_100_000)
    clean.down.submit(b"y", 1_300_000)
    assert clean.down.due(2_000_000) == [b"y"] and clean.down.stats["lost_outage"] == 1


def test_random_outages_have_the_mean_gap() -> None:
    imp = LinkImpairment("outage=0.1s/~2s", seed=3)
    for k in range(200_000):  # 200 s at 1 kHz
        imp.up.submit(b".", k * 1000)
    assert imp.outages.count == pytest.approx(200 / 2.1, rel=0.3)


def test_same_seed_same_impairment_other_seed_other() -> None:
    spec = "loss=0.1,burst=3,delay=20ms,jitter=10ms,dup=0.02,outage=0.3s/~1s"
    a = _run(spec, n=5000, seed=7)
    b = _run(spec, n=5000, seed=7)
    c = _run(spec, n=5000, seed=8)
    assert a[1] == b[1] and a[0].stats() == b[0].stats()
    assert a[1] != c[1]


def test_directions_draw_independently() -> None:
    imp = LinkImpairment("loss=0.5", seed=2)
    for k in range(200):
        imp.up.submit(bytes([k]), k)
        imp.down.submit(bytes([k]), k)
    assert imp.up.due(10**9) != imp.down.due(10**9)
