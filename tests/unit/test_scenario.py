"""Scenario references: the vectorized preview is the per-instant setpoint, sampled ahead."""

import numpy as np
import pytest

from flightctl.scenario import ScenarioReference, SineSegment, list_scenarios, load_scenario


def _looped_preview(ref, t, N, T):
    pts = [ref.at(t + T * k) for k in range(1, N + 1)]
    return {"pitch": [p.x for p in pts], "roll": [p.y for p in pts], "vertical": [p.z for p in pts]}


@pytest.mark.parametrize("name", list_scenarios())
def test_preview_equals_at_sampled_over_the_horizon(name):
    ref = load_scenario(name).reference
    for t in np.arange(0.0, 40.0, 0.0137):
        got = ref.preview(float(t), 10, 0.01)
        want = _looped_preview(ref, float(t), 10, 0.01)
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-12)


def test_preview_handles_steps_on_a_sample_instant_and_sines_on_every_axis():
    ref = ScenarioReference([(0.0, 1.0, 0.0, 1.0), (0.05, 2.0, -1.0, 1.5)],
                            [SineSegment("x", 0.5, 0.1, 0.02, 0.08), SineSegment("y", 0.2, 0.3, 0.0, 1.0),
                             SineSegment("z", -0.1, 0.2, 0.03, 0.5)])
    for t in (0.0, 0.01, 0.04, 0.049999999999):
        got = ref.preview(t, 10, 0.01)
        want = _looped_preview(ref, t, 10, 0.01)
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-12)
    assert ref.preview(0.0, 10, 0.01)["pitch"][4] == pytest.approx(2.0 + 0.5 * np.sin(2 * np.pi * 0.3))
