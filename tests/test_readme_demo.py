"""The README's main job (cosim demo) runs as written (tests/test_readme_examples.py has the other commands)."""

from test_readme_examples import run_readme_group


def test_readme_main_job_runs(tmp_path):
    run_readme_group("demo", tmp_path, at_least=1)
