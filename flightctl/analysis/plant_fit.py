"""``flightctl analyze plant-fit``: small-signal steps of the nonlinear plant against the identified TFs (2)-(4).

Per loop a step of the inner-loop reference at small amplitude (3 deg on theta_in / phi_in, 0.1 m/s on
v_z_in: at most 20 % of the limits) from hover at 1 m, the nonlinear plant's velocity (v_x, v_y, v_z
in the heading frame) against the linear plant with cross-coupling off (the identified TF exactly).
Fit is the NRMSE fit 100 (1 - ||y - y_tf|| / ||y_tf - mean(y_tf)||) [%]. Extras: the same at larger
amplitudes (to show where the nonlinearity and the motor saturation begin) and the altitude change
during the pitch step (the cross-coupling drop that now comes from physics).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from flightctl.config import config_file, paper_path
from sitl.plant.linear import LinearPlant, load_params
from sitl.plant.nonlinear import NonlinearPlant, load_nonlinear_params

LOOPS = ("pitch", "roll", "vertical")
SMALL = {"pitch": math.radians(3.0), "roll": math.radians(3.0), "vertical": 0.1}
LARGE = {"pitch": (math.radians(10.0), math.radians(20.0)), "roll": (math.radians(10.0), math.radians(20.0)),
         "vertical": (0.5, 1.0)}
DURATION = {"pitch": 6.0, "roll": 12.0, "vertical": 6.0}
DT = 0.01


def nrmse_fit(y: np.ndarray, y_ref: np.ndarray) -> float:
    """NRMSE fit [%] of ``y`` to ``y_ref``."""
    den = float(np.linalg.norm(y_ref - np.mean(y_ref)))
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_ref)) / den) if den > 0 else float("nan")


def step_response(plant: Any, loop: str, amplitude: float, duration: float, dt: float = DT) -> dict[str, np.ndarray]:
    """Step one inner-loop input from hover at 1 m; velocity of that loop's axis and the altitude."""
    plant.reset((0.0, 0.0, 1.0))
    idx = LOOPS.index(loop)
    cmd = [0.0, 0.0, 0.0, 0.0]
    cmd[idx] = amplitude
    n = round(duration / dt)
    v = np.zeros(n)
    z = np.zeros(n)
    for k in range(n):
        plant.step(cmd[0], cmd[1], cmd[2], cmd[3], dt)
        tr = plant.truth()
        v[k] = tr.velocity[idx]
        z[k] = tr.position[2]
    return {"t": dt * np.arange(1, n + 1), "v": v, "z": z}


def plant_fit_study(plot_dir: Path | None = None) -> tuple[dict[str, Any], str]:
    nl = NonlinearPlant(load_nonlinear_params(config_file("ardrone2_physics.toml"), paper_path()))
    lin = LinearPlant(load_params(paper_path(), {"crosscoupling": False}))
    loops: dict[str, Any] = {}
    curves: dict[str, Any] = {}
    lines = ["plant-fit: nonlinear plant vs identified TFs, step responses from hover (NRMSE fit %)"]
    for loop in LOOPS:
        amp = SMALL[loop]
        a = step_response(nl, loop, amp, DURATION[loop])
        b = step_response(lin, loop, amp, DURATION[loop])
        fit = nrmse_fit(a["v"], b["v"])
        large = {}
        for big in LARGE[loop]:
            aa = step_response(nl, loop, big, DURATION[loop])
            bb = step_response(lin, loop, big, DURATION[loop])
            large[f"{big:.4g}"] = round(nrmse_fit(aa["v"], bb["v"]), 2)
        unit = "rad" if loop != "vertical" else "m/s"
        loops[loop] = {
            "fit_pct": round(fit, 2),
            "amplitude": amp,
            "amplitude_unit": unit,
            "duration_s": DURATION[loop],
            "final_v_nonlinear": round(float(a["v"][-1]), 5),
            "final_v_tf": round(float(b["v"][-1]), 5),
            "fit_pct_large": large,
            "altitude_change_m": round(float(a["z"][-1] - 1.0), 5),
        }
        curves[loop] = (a, b)
        lines.append(f"  {loop:9s} step {amp:.4g} {unit}: fit {fit:6.2f} %   larger steps: "
                     + ", ".join(f"{k} {unit} -> {v:.1f} %" for k, v in large.items()))
    doc: dict[str, Any] = {"loops": loops, "threshold_pct": 80.0,
                           "ok": all(v["fit_pct"] >= 80.0 for v in loops.values())}
    if plot_dir is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axs = plt.subplots(1, 3, figsize=(12, 3.5))
        for ax, loop in zip(axs, LOOPS, strict=True):
            a, b = curves[loop]
            ax.plot(a["t"], a["v"], label="nonlinear")
            ax.plot(b["t"], b["v"], "--", label="TF")
            ax.set_title(f"{loop}: fit {loops[loop]['fit_pct']:.1f} %")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("v [m/s]")
            ax.legend()
        fig.tight_layout()
        plot_dir.mkdir(parents=True, exist_ok=True)
        out = plot_dir / "plant_fit.png"
        fig.savefig(out, dpi=100)
        plt.close(fig)
        doc["plot"] = str(out)
    return doc, "\n".join(lines)
