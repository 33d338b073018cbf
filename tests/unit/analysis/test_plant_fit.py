from flightctl.analysis.plant_fit import plant_fit_study


def test_plant_fit_study_reports_fit_per_loop_above_80_percent(tmp_path):
    doc, text = plant_fit_study(plot_dir=tmp_path)
    assert set(doc["loops"]) == {"pitch", "roll", "vertical"}
    # measured: pitch 96.3 %, roll 92.0 %, vertical 99.4 % (3 deg, 3 deg, 0.1 m/s steps; drag c = g / K per axis)
    for loop, pin in {"pitch": 94.0, "roll": 90.0, "vertical": 97.0}.items():
        assert doc["loops"][loop]["fit_pct"] >= pin, loop
    assert doc["ok"] and "plant-fit" in text
    assert (tmp_path / "plant_fit.png").exists()
