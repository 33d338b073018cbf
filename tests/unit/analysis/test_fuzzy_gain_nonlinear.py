"""Table II sweep on the 6-DOF plant: what the FIS does when the drop comes from physics.

Measured (crosscoupling, nonlinear plant, c = g / K drag): MPC only ISE_z 0.00238 m^2 s, max drop
4.2 cm; G_F = 0.9: ISE 0.00311 (-31 %), max drop 0.06 cm, max rise 4.1 cm; best G_F = 0.4 (-45 % ISE).
The FIS removes the tilt drop but not the translational-lift rise it does not model; with the mu terms
switched off (diagnostic) G_F = 0.9 is 93 % better than MPC only.
"""

import numpy as np

from flightctl.analysis.fuzzy_gain import fuzzy_gain_study
from flightctl.sim import run_sim


def test_sweep_takes_the_plant_and_the_fis_removes_the_physical_drop():
    doc, text = fuzzy_gain_study(gains=[0.0, 0.4, 0.9], plant="nonlinear")
    assert doc["plant"] == "nonlinear" and "nonlinear plant" in text
    r0, r4, r9 = doc["rows"]
    assert r0["max_drop_m"] > 0.03  # the drop is there, from thrust tilt and inflow
    assert r9["max_drop_m"] < 0.1 * r0["max_drop_m"]  # and the FIS removes it
    assert r4["ise"] < 0.7 * r0["ise"]  # a moderate gain improves ISE
    assert r9["ise"] > r0["ise"]  # G_F = 0.9 overshoots into the translational-lift rise (pinned, see above)


def _ise_z(controller: str) -> float:
    run = run_sim("crosscoupling", controller=controller, plant="nonlinear",
                  plant_overrides={"physics": {"rotor": {"translational_lift": False}}})
    a = run.trace.arrays()
    e = a["ref"][:, 2] - a["pos"][:, 2]
    return float(np.sum(e * e) * run.config.T)


def test_without_translational_lift_the_fis_removes_most_of_the_error():
    assert _ise_z("hybrid") < 0.15 * _ise_z("mpc")
