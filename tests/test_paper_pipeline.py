"""tasks.paper.pipeline (``train.py --task all``): the stages and their sizes, a stage skipped
when its output is complete, a failed or stopped stage and the same command again, the
up-front refusals; and (slow) the whole --scale smoke run, then its report."""

from __future__ import annotations

import json
import sys

import pytest

from tasks.paper import pipeline


def _names(stages):
    return [s.name for s in stages]


def test_the_stages_and_their_sizes(tmp_path):
    scratch = pipeline.stages(tmp_path, "paper", 0, 2, from_scratch=True)
    assert _names(scratch) == ["reorientation-tables-test", "reorientation-tables-train",
                               "reorientation-tables-dqn", "reorientation-physics-test", "classification-train",
                               "reorientation-train", "localization-train"]
    argv = {s.name: s.argv for s in scratch}
    assert argv["reorientation-tables-test"][argv["reorientation-tables-test"].index(
        "--num-samples") + 1] == "207"
    assert "3048" in argv["reorientation-tables-train"] and "3048" in argv["reorientation-tables-dqn"]
    for task, seeds in (("classification", "3"), ("reorientation", "5"), ("localization", "5")):
        a = argv[f"{task}-train"]
        assert a[:3] == ("train.py", "--task", task) and "--resume" in a
        assert a[a.index("--seeds") + 1] == seeds
    assert "all" in argv["localization-train"]  # k = 5, 9, 15
    tables = str(tmp_path / "reorientation" / "tables")
    assert argv["reorientation-train"][argv["reorientation-train"].index("--tables") + 1] == tables
    shipped = pipeline.stages(tmp_path, "smoke", 0, 1, from_scratch=False)
    assert _names(shipped) == ["classification-train", "reorientation-train",
                               "localization-train"]
    assert str(pipeline.SHIPPED / "reorientation" / "tables") in shipped[1].argv
    assert "tiny" in shipped[2].argv


def _fake_stages(out, behaviour: dict):
    """Three stages whose commands write their output, fail, or stop as told."""
    def command(name, action):
        target = out / name / "done.txt"
        code = {"write": f"import pathlib; p = pathlib.Path({str(target)!r}); "
                         "p.parent.mkdir(parents=True, exist_ok=True); p.write_text('x'); "
                         f"print('wrote {name}')",
                "fail": "import sys; print('it broke'); sys.exit(1)",
                "stop": "import sys; print('stopped'); sys.exit(130)"}[action]
        return pipeline.Stage(name, ("-c", code), (f"{name}/done.txt",))
    return [command(n, behaviour.get(n, "write")) for n in ("a", "b", "c")]


def test_a_run_skips_complete_stages_and_continues_after_a_failure_or_a_stop(
        tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    behaviour = {"b": "fail"}
    monkeypatch.setattr(pipeline, "stages", lambda out_, *a: _fake_stages(out_, behaviour))
    argv = ["--task", "all", "--out", str(out), "--scale", "smoke"]
    assert pipeline.main(argv) == 1
    err = capsys.readouterr().err
    assert "stage b failed (exit 1, wrote no b/done.txt): it broke" in err
    assert "logs/b.log" in err and len(err.strip().splitlines()) == 1
    assert (out / "a" / "done.txt").is_file() and not (out / "c").exists()
    behaviour.update(b="stop")
    assert pipeline.main(argv) == 130
    assert "rerun the same command to continue" in capsys.readouterr().err
    behaviour.clear()
    assert pipeline.main(argv) == 0
    printed = capsys.readouterr().out
    assert "[1/3] a: complete, skipped" in printed and "[2/3] b: running" in printed
    assert "evaluate.py --task all --checkpoints" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scale"] == "smoke" and manifest["kind"] == "fapl-jax/paper-run"
    assert [manifest["stages"][n]["exit_code"] for n in "abc"] == [0, 0, 0]
    assert "finished" in manifest
    assert "it broke" in (out / "logs" / "b.log").read_text()  # every attempt's output kept
    assert pipeline.main(argv) == 0
    assert capsys.readouterr().out.count("complete, skipped") == 3


def test_a_run_folder_of_other_flags_or_commands_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "stages", lambda out_, *a: _fake_stages(out_, {}))
    out = tmp_path / "run"
    assert pipeline.main(["--task", "all", "--out", str(out), "--scale", "smoke"]) == 0
    assert pipeline.main(["--task", "all", "--out", str(out), "--scale", "smoke",
                          "--seed", "1"]) == 2
    assert "holds a run made with {'seed': 0}" in capsys.readouterr().err
    changed = lambda out_, *a: [st._replace(argv=st.argv + ("# other",)) if st.name == "b"  # noqa: E731
                                else st for st in _fake_stages(out_, {})]
    monkeypatch.setattr(pipeline, "stages", changed)
    assert pipeline.main(["--task", "all", "--out", str(out), "--scale", "smoke"]) == 2
    assert "its stage b was made by" in capsys.readouterr().err


def test_from_scratch_without_the_extras_is_refused_before_anything(tmp_path, monkeypatch,
                                                                    capsys):
    real = pipeline.importlib.util.find_spec
    monkeypatch.setattr(pipeline.importlib.util, "find_spec",
                        lambda name: None if name == "mujoco" else real(name))
    out = tmp_path / "run"
    assert pipeline.main(["--task", "all", "--from-scratch", "--out", str(out)]) == 2
    assert "install the sim extra (pip install -e '.[sim]')" in capsys.readouterr().err
    assert not out.exists()


def test_evaluate_reads_the_run_folder(tmp_path):
    from tasks.all_tasks import _task_argv

    with pytest.raises(pipeline.UserError, match="no readable run manifest"):
        pipeline.evaluate_argv(tmp_path, "classification")
    (tmp_path / "manifest.json").write_text(json.dumps(
        {"kind": "fapl-jax/paper-run", "stages": {}, "from_scratch": True}))
    argv = _task_argv("reorientation", 0, False, tmp_path / "eval", str(tmp_path))
    reo = tmp_path / "reorientation"
    assert argv[-6:] == ["--checkpoints", str(reo / "checkpoints"), "--tables",
                         str(reo / "tables"), "--physics", str(reo / "physics")]
    assert _task_argv("localization", 0, False, tmp_path, str(tmp_path))[-2:] == [
        "--checkpoints", str(tmp_path / "localization")]


@pytest.mark.slow
def test_the_smoke_scale_runs_end_to_end_and_reports(tmp_path):
    """``train.py --task all --from-scratch --scale smoke`` then ``evaluate.py --task all
    --checkpoints --report``: every table in the report, every number from this run's
    results.json files (none from data/)."""
    import subprocess

    out = tmp_path / "paper"
    run = lambda *a: subprocess.run([sys.executable, *a], cwd=pipeline.REPO,  # noqa: E731
                                    capture_output=True, text=True)
    train = run("train.py", "--task", "all", "--from-scratch", "--scale", "smoke",
                "--workers", "1", "--out", str(out))
    assert train.returncode == 0, train.stdout + train.stderr
    ev = run("evaluate.py", "--task", "all", "--checkpoints", str(out), "--out",
             str(out / "eval"), "--report")
    assert ev.returncode == 0, ev.stdout + ev.stderr
    report = json.loads((out / "eval" / "report.json").read_text())
    assert [t["key"] for t in report["tables"]] == ["I", "III", "IV", "V", "VI", "k"]
    assert all(str(out / "eval") in s["path"] for s in report["sources"].values())
    again = run("train.py", "--task", "all", "--from-scratch", "--scale", "smoke",
                "--workers", "1", "--out", str(out))
    assert again.returncode == 0 and again.stdout.count("complete, skipped") == 6


def test_the_progress_line_reads_the_stages_latest_bar():
    log = ("behaviour cloning pi0\rpi0 epochs:   0%|          | 0/16 [00:00<?, ?it/s]"
           "\rpi0 epochs:  25%|██▌       | 4/16 [02:16<06:30, 32.53s/it]\n"
           "test samples:  48%|████▊     | 1475/3048 [1:09:39<1:09:26,  2.78sample/s]")
    assert pipeline.last_bar(log) == ("test samples", 1475, 3048, 3600 + 9 * 60 + 26)
    assert pipeline.last_bar(log[:log.index("\rpi0 epochs:  25%")]) == ("pi0 epochs", 0, 16, None)
    assert pipeline.last_bar("no bar yet\n") is None


def test_a_running_stage_shows_its_current_bar(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    code = ("import sys, time, pathlib; sys.stderr.write('shards:  50%|#    | 2/4 [00:03<00:03, 0.7it/s]'); "
            "sys.stderr.flush(); time.sleep(2.5); p = pathlib.Path(sys.argv[1]); "
            "p.parent.mkdir(parents=True, exist_ok=True); p.write_text('x')")
    stage = pipeline.Stage("slow", ("-c", code, str(out / "slow" / "done.txt")), ("slow/done.txt",))
    monkeypatch.setattr(pipeline, "stages", lambda *a: [stage])
    monkeypatch.setattr(pipeline, "PROGRESS_EVERY_S", 0.5)
    assert pipeline.main(["--task", "all", "--out", str(out), "--scale", "smoke"]) == 0
    import re
    assert re.search(r"\[1/1\] slow: \d+ s in; now shards 2/4, ~0 min 3 s left in it\n", capsys.readouterr().out)
