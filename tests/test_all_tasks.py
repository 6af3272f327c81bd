"""evaluate.py --task all: the same numbers as the per-task command, and its summary."""

from __future__ import annotations

import json

from tasks import all_tasks


def _methods(names, pc=False):
    return {n: {"tsr": 0.5 + 0.01 * i, "tns": 1.5, **({"pc_inv": 3.0} if pc else {})}
            for i, n in enumerate(names)}


def test_task_all_matches_the_per_task_command(evaluate_script, tmp_path):
    """classification through --task all's runner == evaluate.py --task classification."""
    got, seconds = all_tasks._run_task("classification", 3, tmp_path / "all")
    assert seconds > 0 and (tmp_path / "all" / "classification" / "evaluate.log").is_file()
    assert evaluate_script.main(["--task", "classification", "--seed", "3",
                                 "--out", str(tmp_path / "one")]) == 0
    want = json.loads((tmp_path / "one" / "results.json").read_text())
    strip = lambda r: {k: v for k, v in r.items() if k != "manifest"}
    assert strip(got) == strip(want)


def test_summary_fits_one_screen_and_shows_the_paper():
    results = {
        "classification": {"split": "digits/test", "num_samples": 450, "num_actions": 10,
                           "methods": _methods(["RE", "LPRE", "SP", "FMP-1", "FMP-2"])},
        "reorientation": {"num_samples": 207,
                          "methods": _methods(["RE", "LPRE", "SP", "FMP-1", "FMP-2", "Oracle"],
                                              pc=True)},
        "localization": {"k": {str(k): {"average": {"methods": _methods(
            ["LPRE", "SP", "SP-k", "FMP-1", "FMP-1.5", "FMP-2"])}} for k in (5, 9, 15)}},
    }
    lines = all_tasks.summary_lines(results, dict.fromkeys(results, 1.0))
    assert len(lines) <= 24 and max(map(len, lines)) <= 120
    text = "\n".join(lines)
    assert "89.05 / 1.39" in text  # Table I, SP
    assert "89.37 / 4.55 / 1.61" in text  # Table III, FMP-2
    assert "94.53 / 1.47" in text  # Table IV/V k = 15, FMP-1
    assert "50.00 1.50" in text  # our numbers: tsr/% and tns


def test_task_all_bad_flag_is_exit_2(evaluate_script, capsys):
    try:
        code = evaluate_script.main(["--task", "all", "--bogus"])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
