"""The README's recorded-data commands (cosim convert on ../shared/data, a run of the converted NGSIM logs) run as
written where the data is there (tests/test_readme_examples.py has the other commands)."""

from test_readme_examples import run_readme_group


def test_readme_recorded_data_commands_run(tmp_path):
    run_readme_group("real", tmp_path, at_least=4)
