"""Localization's paired orderings: per-seed averages over sequences and the paired intervals,
on hand-made summaries with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from fapl_jax import metrics
from tasks.commands import report
from tasks.localization import cli


def _method(tsrs, tns=1.5):
    seeds = [{"tsr": t, "tns": tns} for t in tsrs]
    return {"tsr": float(np.mean(tsrs)), "tns": tns, "seeds": seeds}


def _per_seq():
    # FMP-1: 5 training seeds, +0.2 over SP on S-1 and +0.0 on S-2 (seed noise +-0.02)
    return {"S-1": {"methods": {"SP": _method([0.5]),
                                "FMP-1": _method([0.68, 0.72, 0.70, 0.69, 0.71])}},
            "S-2": {"methods": {"SP": _method([0.7]),
                                "FMP-1": _method([0.68, 0.72, 0.70, 0.69, 0.71])}}}


def test_average_is_the_per_seed_mean_over_sequences():
    avg = cli._average(_per_seq(), ["SP", "FMP-1"])
    assert [s["tsr"] for s in avg["FMP-1"]["seeds"]] == pytest.approx([0.68, 0.72, 0.7, 0.69, 0.71])
    assert avg["SP"]["tsr"] == pytest.approx(0.6) and len(avg["SP"]["seeds"]) == 1
    assert avg["FMP-1"]["tsr_seed_std"] == pytest.approx(np.std([0.68, 0.72, 0.7, 0.69, 0.71]))


def test_orderings_pair_seeds_and_say_which_hold():
    per_seq = _per_seq()
    out = cli.orderings(per_seq, cli._average(per_seq, ["SP", "FMP-1"]))
    assert set(out) == {"S-1", "S-2", "average"}
    assert set(out["S-1"]) == {"FMP-1 > SP"}  # claims whose methods are absent are skipped
    s1, s2, avg = (out[k]["FMP-1 > SP"]["tsr"] for k in ("S-1", "S-2", "average"))
    diffs = np.array([0.68, 0.72, 0.70, 0.69, 0.71])
    assert s1["per_seed_diff"] == pytest.approx(diffs - 0.5)
    half = 1.96 * diffs.std(ddof=1) / np.sqrt(5)
    assert s1["ci95"] == pytest.approx([0.2 - half, 0.2 + half]) and s1["holds"]
    assert s2["mean_diff"] == pytest.approx(0.0, abs=1e-12) and not s2["holds"]
    assert avg["mean_diff"] == pytest.approx(0.1) and avg["holds"]
    assert "pc_inv" not in out["average"]["FMP-1 > SP"]
    text = report.format_paired_claims(out["average"])
    assert "FMP-1 > SP" in text and "holds" in text and "100/pc" not in text


def test_two_deterministic_methods_have_no_interval():
    out = metrics.paired_claims({"SP": _method([0.5]), "LPRE": _method([0.4])}, (("LPRE", "SP"),),
                                ("tsr",))
    e = out["LPRE > SP"]["tsr"]
    assert e["ci95"] is None and not e["holds"] and e["mean_diff"] == pytest.approx(-0.1)
