from flightctl.analysis.fuzzy_gain import fuzzy_gain_study
from flightctl.analysis.paper_models import discretize_study, poles_study


def test_discretize_study_within_rounding_of_the_paper():
    doc, _ = discretize_study()
    for loop, row in doc["loops"].items():
        assert row["max_rel_err_num"] < 6e-3, loop
        assert row["max_rel_err_den"] < 2e-4, loop


def test_poles_study_shape_and_paper_match():
    doc, _ = poles_study()
    for loop, rows in doc["loops"].items():
        assert {r["N"] for r in rows} == set(range(2, 13))
        assert all(r["stable"] for r in rows)
        assert doc["paper_match"][loop]["errors"][doc["paper_match"][loop]["documented"]] < 1e-3


def test_table2_shape_error_falls_then_rises_past_an_optimum():
    doc, _ = fuzzy_gain_study()
    ise = [r["ise"] for r in doc["rows"]]
    assert 0.7 <= doc["best_gf"] <= 1.0
    assert doc["best_delta_pct"] >= 50.0
    k = ise.index(min(ise))
    assert all(a > b for a, b in zip(ise[:k], ise[1 : k + 1], strict=True))  # falls
    assert ise[-1] > ise[k]  # rises past the optimum
    assert doc["rows"][0]["iae_uf"] == 0.0 and doc["rows"][-1]["alpha"] > 0.5
