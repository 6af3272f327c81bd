"""Dataset statistics of a reorientation table (pure functions of the table arrays)."""

from __future__ import annotations

import numpy as np

from .feasibility import COMBOS_PER_SPOT, REASON_NAMES, REASONS
from .seeds import SPLIT_ID
from .tables import SHIPPED, TableError, read_manifest


def neighbour_agreement(passed: np.ndarray, pose_idx: np.ndarray) -> dict[str, float]:
    """How often neighbouring candidates have the same outcome.

    ``passed [N, 25]``, ``pose_idx [N, 25]``. Pairs (j, j+1) inside one spot are split by whether
    the two share the stable pose (they then differ in yaw) or not; (j, j+5) is the same
    (pose, yaw) at the next spot. ``chance`` is the agreement of two independent candidates with
    the overall pass rate; ``above_chance_points`` = 100 x (agreement over all those adjacent
    pairs - chance).
    """
    j = np.arange(passed.shape[1] - 1)
    inside = (j % COMBOS_PER_SPOT) != COMBOS_PER_SPOT - 1
    a, b = passed[:, j[inside]], passed[:, j[inside] + 1]
    same_pose = pose_idx[:, j[inside]] == pose_idx[:, j[inside] + 1]
    agree = a == b
    k = np.arange(passed.shape[1] - COMBOS_PER_SPOT)
    across = passed[:, k] == passed[:, k + COMBOS_PER_SPOT]
    p = float(passed.mean())
    chance = p * p + (1 - p) * (1 - p)
    every = np.concatenate([agree.ravel(), across.ravel()])

    def frac(x):
        return float(x.mean()) if x.size else float("nan")

    return {
        "adjacent_same_pose": frac(agree[same_pose]),
        "adjacent_same_pose_pairs": int(same_pose.sum()),
        "adjacent_other_pose": frac(agree[~same_pose]),
        "adjacent_other_pose_pairs": int((~same_pose).sum()),
        "adjacent_spot_same_combo": frac(across),
        "chance": chance,
        "adjacent_all": frac(every),
        "above_chance_points": 100.0 * (frac(every) - chance),
    }


def re_success(passed: np.ndarray, trials: int = 5) -> float:
    """Expected success of RE (``trials`` distinct candidates drawn uniformly) over samples
    ``passed [N, C]``: mean of 1 - C(C - k, trials) / C(C, trials), k = passing candidates."""
    from math import comb
    C = passed.shape[1]
    k = passed.sum(1)
    return float(np.mean([1.0 - comb(C - int(n), trials) / comb(C, trials) for n in k]))


def table_stats(t: dict[str, np.ndarray]) -> dict:
    """Pass fraction, samples with a passing candidate, reasons, neighbour agreement, cost, CPU time."""
    passed, reason = t["passed"], t["reason"]
    fails = reason[~passed]
    counts = np.bincount(fails.astype(int), minlength=len(REASONS))
    cost = t["cost"][passed]
    cpu = t["cpu_seconds"]
    return {
        "num_samples": int(len(passed)),
        "candidate_pass_fraction": float(passed.mean()),
        "samples_with_a_passing_candidate": float(passed.any(1).mean()),
        "re_success_5_trials": re_success(passed),
        "passing_candidates_per_sample_mean": float(passed.sum(1).mean()),
        "failure_reasons_fraction_of_failures": {REASON_NAMES[k]: float(c / max(len(fails), 1))
                                                 for k, c in enumerate(counts) if k},
        "failure_reason_counts": {REASON_NAMES[k]: int(c) for k, c in enumerate(counts) if k},
        "direct_reason_counts": {REASON_NAMES[k]: int(c) for k, c in enumerate(np.bincount(t["direct_reason"].astype(int),
                                                                                          minlength=len(REASONS)))},
        "neighbour_agreement": neighbour_agreement(passed, t["candidate_pose_idx"]),
        "cost_of_passed_rad": {"mean": float(cost.mean()) if cost.size else None,
                               "min": float(cost.min()) if cost.size else None,
                               "max": float(cost.max()) if cost.size else None},
        "cpu_seconds_per_accepted_sample": float(cpu.mean()),
        "cpu_seconds_total": float(cpu.sum()),
        "draws_per_sample_mean": float(t["draws"].mean()),
        "ompl_calls_per_sample_mean": float(t["ompl_calls"].mean()),
        "ompl_unsolved_total": int((t["ompl_calls"] - t["ompl_solved"]).sum()),
        "planner_guard_hits_total": int(t["guard_hits"].sum()),
        "objects_count": np.bincount(t["object_id"].astype(int), minlength=21).tolist(),
        "samples_with_a_passing_candidate_per_object": [
            float(passed[t["object_id"] == k].any(1).mean()) if np.any(t["object_id"] == k) else None
            for k in range(max(21, int(t["object_id"].max()) + 1))],
    }


def _manifest_splits(folder: str) -> set:
    """The splits a tables folder's manifest lists (empty if it has none or cannot be read: the
    folder check then names what is missing)."""
    try:
        manifest = read_manifest(folder)
    except (TableError, OSError, ValueError):
        return set()
    return set(manifest.get("splits", {})) if isinstance(manifest, dict) else set()


def main(argv=None) -> int:
    """``python -m tasks.reorientation.stats [--tables DIR]``: print each split's statistics as JSON."""
    import json

    from fapl_jax.errors import UserError
    from tasks.commands import checks as cc
    from tasks.commands.tool import add_tool_flags, run_tool

    from .tables import TableError, load_split

    p = cc.OneLineParser(prog="python -m tasks.reorientation.stats",
                         description="Print each split's statistics (pass rates, neighbour "
                                     "agreement, costs) as JSON.")
    p.add_argument("--tables", default=SHIPPED,
                   help="folder with <split>.npz + manifest.json")
    p.add_argument("--split", action="append", choices=sorted(SPLIT_ID), default=None,
                   help="split to summarize (repeatable; default: every split the manifest lists)")
    p.add_argument("--seed", type=int, default=0, help="unused (the statistics are exact); kept for CLI uniformity")
    add_tool_flags(p)
    cc.show_defaults(p)
    a = p.parse_args(argv)

    def body() -> int:
        cc.seed("--seed", a.seed)
        have = _manifest_splits(a.tables)
        splits = a.split or [s for s in SPLIT_ID if s in have]
        cc.input_dir("--tables", a.tables, [f"{s}.npz" for s in splits] + ["manifest.json"],
                     "pass a folder written by python -m tasks.reorientation.generate")
        out = {}
        for split in splits:
            try:
                t, _ = load_split(split, a.tables)
            except TableError as e:
                raise UserError(str(e)) from None
            out[split] = table_stats(t)
        print(json.dumps(out, indent=1))
        return 0

    return run_tool("python -m tasks.reorientation.stats", body, kept=lambda: "it writes nothing", debug=a.debug)


if __name__ == "__main__":
    raise SystemExit(main())
