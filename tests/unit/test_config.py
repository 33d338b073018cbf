"""The one loader of configs/paper.toml."""

from flightctl.config import paper_config, paper_data, paper_path


def test_paper_loader_reads_the_one_file_and_gives_fresh_data():
    assert paper_path().name == "paper.toml" and paper_config().file == paper_path()
    a = paper_data()
    a["mpc"]["pitch"]["N"] = -1
    a["extra"] = 1
    b = paper_data()
    assert "extra" not in b and b["mpc"]["pitch"]["N"] != -1
    assert b == paper_config().raw()
