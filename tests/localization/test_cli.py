"""CLI: one-line errors on bad input, and a tiny (32 x 32) end-to-end train + evaluate."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import evaluate
import train

ROOT = Path(__file__).resolve().parents[2]


def _err(capsys, fn, argv):
    rc = fn.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_bad_inputs_are_one_line_errors(capsys, tmp_path):
    assert "--k 4" in _err(capsys, train, ["--task", "localization", "--k", "4",
                                           "--preset", "tiny", "--out", str(tmp_path)])
    assert "--k 'x'" in _err(capsys, train, ["--task", "localization", "--k", "x",
                                             "--preset", "tiny", "--out", str(tmp_path)])
    assert "--methods" in _err(capsys, train, ["--task", "localization", "--methods", "FMP-9",
                                               "--preset", "tiny", "--out", str(tmp_path)])
    assert "no manifest.json" in _err(capsys, evaluate, ["--task", "localization",
                                                         "--checkpoints", str(tmp_path)])
    (tmp_path / "manifest.json").write_text("{not json")
    assert "not a localization run manifest" in _err(
        capsys, evaluate, ["--task", "localization", "--checkpoints", str(tmp_path)])


@pytest.mark.slow
def test_tiny_end_to_end_train_then_evaluate_with_plot(tmp_path):
    out, ev, plot = tmp_path / "run", tmp_path / "eval", tmp_path / "plots"
    cmd = [sys.executable, "train.py", "--task", "localization", "--preset", "tiny",
           "--k", "5", "--num-updates", "3", "--out", str(out), "--seed", "1"]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["heads"]) == {"k5/FMP-1", "k5/FMP-1.5", "k5/FMP-2"}
    res = subprocess.run([sys.executable, "evaluate.py", "--task", "localization",
                          "--checkpoints", str(out), "--out", str(ev), "--case", "3",
                          "--plot", str(plot)], cwd=ROOT, check=True, capture_output=True,
                         text=True)
    assert "k = 5" in res.stdout and "SP-k" in res.stdout
    results = json.loads((ev / "results.json").read_text())
    block = results["k"]["5"]
    assert set(block["sequences"]) == {"S-1", "S-2", "S-3"}
    for seq in block["sequences"].values():
        assert set(seq["methods"]) == {"LPRE", "SP", "SP-k", "FMP-1", "FMP-1.5", "FMP-2"}
        for m in seq["methods"].values():
            assert 0.0 <= m["tsr"] <= 1.0
    avg = block["average"]["methods"]["SP-k"]["tsr"]
    assert avg == pytest.approx(sum(s["methods"]["SP-k"]["tsr"]
                                    for s in block["sequences"].values()) / 3)
    assert (plot / "case3_k5.png").stat().st_size > 10_000
    # same seed, same checkpoint bytes: retraining the heads reproduces them
    subprocess.run(cmd + ["--methods", "FMP-1", "--out", str(tmp_path / "run2")], cwd=ROOT,
                   check=True, capture_output=True, text=True)
    assert ((tmp_path / "run2" / "fa_k5_FMP-1.msgpack").read_bytes().split(b"params")[-1]
            == (out / "fa_k5_FMP-1.msgpack").read_bytes().split(b"params")[-1])
