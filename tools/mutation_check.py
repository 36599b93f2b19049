"""Mutation check of the tests: break one thing at a time in the code, run the tests meant to notice, say whether
they did (the file is restored after each run, also on failure). A test suite that passes with a broken
implementation is a suite to strengthen.

    python tools/mutation_check.py
"""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCORE = "scores = multiplier * (5 * progress + 5 * ttc + 2 * comfort) / 12"
#: (what breaks, the file, the code, the broken code, the tests that must notice)
MUTATIONS = [
    ("PDM scorer without TTC", "cosim/planning/pdm.py", SCORE,
     "scores = multiplier * (5 * progress + 5 * 1.0 + 2 * comfort) / 12", "tests/test_planners.py"),
    ("PDM scorer without comfort", "cosim/planning/pdm.py", SCORE,
     "scores = multiplier * (5 * progress + 5 * ttc + 2 * 1.0) / 12", "tests/test_planners.py"),
    ("PDM scorer without the weighted part", "cosim/planning/pdm.py", SCORE, "scores = multiplier * 1.0",
     "tests/test_planners.py"),
    ("LQR heading weight 10 -> 3", "cosim/planning/control.py",
     "q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)",
     "q_lateral: tuple[float, float, float] = (1.0, 3.0, 0.0)",
     "tests/test_planners.py::test_tracker_steps_equal_nuplans_equations_written_out"),
    ("PDM IDM exponent 10 -> 4", "cosim/planning/pdm.py", "exponent: float = 10.0", "exponent: float = 4.0",
     "tests/test_planners.py::test_idm_acceleration_is_the_textbook_formula"),
    ("fit report: mean instead of median", "cosim/viz/fit_report.py", 'cells = [f"{np.median(rows[:, j]):.2f}',
     'cells = [f"{np.mean(rows[:, j]):.2f}', "tests/test_behavior.py::test_fit_report_writes_tables_and_pictures"),
    ("fits: --window-s ignored", "cosim/behavior/fit.py", "return round(window_s / dt) if window_s > 0 else 0",
     "return 0", "tests/test_behavior.py::test_window_s_restarts_the_rollouts"),
    ("comfort: backward-difference yaw rate", "cosim/metrics/closed_loop.py", "omega = _forward_difference(yaw, dt)",
     "omega = _backward_difference(yaw, dt)", "tests/test_metrics.py"),
    ("lane matching: 24-lane cap", "cosim/geometry/lanes.py",
     "keep = order[near[order] | (np.arange(len(order)) < MAX_CANDIDATES)]", "keep = order[:MAX_CANDIDATES]",
     "tests/test_routes.py"),
    ("nuPlan IDM: leader speed not projected", "cosim/planning/nuplan_idm.py",
     "along = speeds[nearest] * math.cos(wrap_angle(headings[nearest] - pose[2]))", "along = speeds[nearest]",
     "tests/test_nuplan_idm.py"),
    ("Table I: PIT's T 0.5 -> 0.6 in the generator", "cosim/io/synthetic.py",
     '"PIT": IDMParams(10.0, 2.0, 0.5, 1.5, 3.0)', '"PIT": IDMParams(10.0, 2.0, 0.6, 1.5, 3.0)',
     "tests/test_synthetic.py::test_city_profiles_are_table_one"),
]


def main() -> int:
    print("| mutation | tests | result | failing test |")
    print("|---|---|---|---|")
    missed = 0
    for name, rel, old, new, tests in MUTATIONS:
        path = ROOT / rel
        original = path.read_text()
        if original.count(old) != 1:
            print(f"| {name} | {tests} | the code to mutate is gone: update this check | |")
            continue
        path.write_text(original.replace(old, new))
        try:
            proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", tests],
                                  cwd=ROOT, capture_output=True, text=True)
        finally:
            path.write_text(original)
        failed = [line.split()[1].split("::")[-1] for line in proc.stdout.splitlines() if line.startswith("FAILED ")]
        last = ", ".join(failed) or (proc.stdout.strip().splitlines() or [proc.stderr.strip()[-200:]])[-1]
        missed += proc.returncode == 0
        print(f"| {name} | {tests} | {'caught' if proc.returncode else 'NOT caught'} | {last} |", flush=True)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
