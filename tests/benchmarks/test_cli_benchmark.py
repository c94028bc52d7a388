"""``mfpc-casadi benchmark``: the leaderboard on stdout, its files, and the usage errors."""

import pandas as pd

from mfpc_casadi.cli import main


def test_the_command_prints_the_leaderboard_and_writes_its_files(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["benchmark", "--plants", "two_tanks,unstable_cstr", "--families", "PI,NMPC learned",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| two_tanks | PI |" in printed and "open-loop unstable" in printed
    board = pd.read_csv(out / "leaderboard.csv")
    assert board["controller"].tolist() == ["PI", "NMPC learned", "PI", "NMPC learned"]
    assert (out / "leaderboard.md").is_file() and (out / "two_tanks.png").is_file()
    assert not (out / "tuned_settings.json").exists()          # quick reads the table, it does not write one


def test_bad_names_are_usage_errors(tmp_path, capsys):
    assert main(["benchmark", "--families", "PID", "--out", str(tmp_path)]) == 2
    assert "unknown famil" in capsys.readouterr().err
    assert main(["benchmark", "--plants", "nope", "--out", str(tmp_path)]) == 2
    assert "known:" in capsys.readouterr().err
