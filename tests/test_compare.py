"""tasks.commands.compare: two runs' results.json, method by method, paired by training seed."""

from __future__ import annotations

import json

import pytest

from fapl_jax.errors import UserError
from tasks.commands import compare


def _doc(tsrs: dict, split="test", n=207) -> dict:
    return {"task": "reorientation", "split": split, "num_samples": n,
            "methods": {m: {"tsr": sum(v) / len(v), "seeds": [{"tsr": t, "pc_inv": 10 * t} for t in v]}
                        for m, v in tsrs.items()}}


def test_paired_differences_have_the_known_mean_and_interval():
    a = _doc({"FMP-2": [0.80, 0.82, 0.84], "SP": [0.70]})
    b = _doc({"FMP-2": [0.79, 0.80, 0.81], "SP": [0.70]})
    r = compare.compare(a, b)
    d = r["FMP-2"]["tsr"]
    assert d["per_seed_diff"] == pytest.approx([0.01, 0.02, 0.03])
    assert d["mean_diff"] == pytest.approx(0.02)
    half = 1.96 * 0.01 / 3 ** 0.5                       # sd of (0.01, 0.02, 0.03) is 0.01
    assert d["ci95"] == pytest.approx([0.02 - half, 0.02 + half]) and d["holds"]
    assert r["FMP-2"]["pc_inv"]["mean_diff"] == pytest.approx(0.2)
    assert r["SP"]["tsr"]["mean_diff"] == 0.0 and r["SP"]["tsr"]["ci95"] is None
    table = compare.format_table(r)
    assert "| FMP-2 | 3 | 82.00 | 80.00 | +2.00 [" in table


def test_runs_of_other_splits_or_missing_methods_are_refused():
    with pytest.raises(UserError, match="split"):
        compare.compare(_doc({"SP": [0.7]}), _doc({"SP": [0.7]}, split="test2"))
    with pytest.raises(UserError, match="--methods FMP-1"):
        compare.compare(_doc({"SP": [0.7]}), _doc({"SP": [0.7]}), ["FMP-1"])


def test_the_command_prints_the_table_and_writes_json(tmp_path, capsys):
    for name, v in (("a", [0.8, 0.9]), ("b", [0.7, 0.9])):
        (tmp_path / f"{name}.json").write_text(json.dumps(_doc({"FMP-1": v})))
    out = tmp_path / "cmp.json"
    assert compare.main([str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--json", str(out)]) == 0
    assert "| FMP-1 | 2 | 85.00 | 80.00 | +5.00 [" in capsys.readouterr().out
    assert json.loads(out.read_text())["methods"]["FMP-1"]["tsr"]["per_seed_diff"] == pytest.approx([0.1, 0.0])
    assert compare.main([str(tmp_path / "a.json"), str(tmp_path / "gone.json")]) == 2
    assert "gone.json: not a readable JSON file" in capsys.readouterr().err


def _loc_doc(tsrs: dict) -> dict:
    """A localization-shaped results.json: k -> average / sequences, per-seed tsr and tns."""
    methods = {m: {"tsr": sum(v) / len(v), "seeds": [{"tsr": t, "tns": 1.0 + t, "pc_inv": 100 * t} for t in v]}
               for m, v in tsrs.items()}
    seq = {"num_samples": 130, "methods": methods}
    return {"task": "localization", "k": {"15": {"average": {"methods": methods},
                                                  "sequences": {"S-1": seq, "S-2": seq}}}}


def test_localization_tables_are_picked_by_k_and_part():
    a, b = _loc_doc({"FMP-1": [0.9, 0.8]}), _loc_doc({"FMP-1": [0.8, 0.8]})
    avg = compare.compare(compare.select(a), compare.select(b))
    assert avg["FMP-1"]["tsr"]["per_seed_diff"] == pytest.approx([0.1, 0.0])
    assert avg["FMP-1"]["tns"]["mean_diff"] == pytest.approx(0.05)
    assert "pc_inv" not in avg["FMP-1"]                 # localization's pc_inv is 100 x tsr
    assert compare.select(a, 15, "S-2")["num_samples"] == 130 and compare.select(a)["num_samples"] == 260
    assert "| FMP-1 | 2 | 85.00 | 80.00 | +5.00 [" in compare.format_table(avg)
    with pytest.raises(UserError, match="--k 9: .* has k = 15"):
        compare.select(a, 9)
    with pytest.raises(UserError, match="--part S-3: .* has S-1, S-2 or average"):
        compare.select(a, 15, "S-3")
    with pytest.raises(UserError, match="split"):
        compare.compare(compare.select(a, 15, "S-1"), compare.select(b))


def test_the_command_takes_k_and_part_for_localization(tmp_path, capsys):
    for name, v in (("a", [0.9, 0.8]), ("b", [0.8, 0.8])):
        (tmp_path / f"{name}.json").write_text(json.dumps(_loc_doc({"FMP-1": v})))
    a, b = str(tmp_path / "a.json"), str(tmp_path / "b.json")
    assert compare.main([a, b, "--k", "15", "--part", "S-2"]) == 0
    assert "| FMP-1 | 2 | 85.00 | 80.00 | +5.00 [" in capsys.readouterr().out
    assert compare.main([a, b, "--k", "5"]) == 2
    assert "--k 5: " in capsys.readouterr().err
