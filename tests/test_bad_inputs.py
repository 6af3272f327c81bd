"""Bad inputs to every command, as a user would type them, each in a real process.

Each case must exit with status 2 before any compute: one line on stderr that names the
input, nothing on stdout, and the file tree (the case's own folder and the shipped data/)
exactly as it was. The processes run in parallel; each costs about one import of the CLI.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fapl_jax import cli_checks
from fapl_jax.errors import UserError
from tests.conftest import ROOT

DATA = ROOT / "data"
T, E = [str(ROOT / "train.py")], [str(ROOT / "evaluate.py")]
GEN = ["-m", "tasks.reorientation.generate"]


def _setup(tmp: Path) -> None:
    """What the cases point at: a regular file, an empty folder, a complete run, and
    reorientation tables that are not the ones the shipped checkpoints were trained on."""
    (tmp / "afile").write_text("not a folder\n")
    (tmp / "empty").mkdir()
    shutil.copytree(DATA / "classification", tmp / "done")
    tables = tmp / "tables"
    tables.mkdir()
    manifest = json.loads((DATA / "reorientation" / "tables" / "manifest.json").read_text())
    manifest["splits"]["test"].update(sha256="0" * 64, num_samples=16)
    (tables / "manifest.json").write_text(json.dumps(manifest))
    (tables / "test.npz").write_bytes(b"16 samples of another generation")


# (id, argv with {tmp} for the case's folder, words the one-line message must contain)
CASES = [
    # classification
    ("cls-train-out-is-file", T + ["--task", "classification", "--out", "{tmp}/afile"],
     ["--out", "afile", "file"]),
    ("cls-train-out-below-file", T + ["--task", "classification", "--out", "{tmp}/afile/x"],
     ["--out", "afile", "is a file"]),
    ("cls-train-out-shipped", T + ["--task", "classification", "--out",
                                   str(DATA / "classification")], ["--out", "data/", "--force"]),
    ("cls-train-out-complete-run", T + ["--task", "classification", "--out", "{tmp}/done"],
     ["--out", "done", "complete run", "--force"]),
    ("cls-train-out-unwritable", T + ["--task", "classification", "--out", "/proc/fapl"],
     ["--out", "/proc", "not writable"]),
    ("cls-train-zero-updates", T + ["--task", "classification", "--num-updates", "0",
                                    "--out", "{tmp}/o"], ["--num-updates 0", ">= 1"]),
    ("cls-train-zero-seeds", T + ["--task", "classification", "--seeds", "0",
                                  "--out", "{tmp}/o"], ["--seeds 0", ">= 1"]),
    ("cls-train-missing-logits", T + ["--task", "classification", "--train-logits",
                                      "{tmp}/nope.npz", "--out", "{tmp}/o"],
     ["--train-logits", "nope.npz", "not found"]),
    ("cls-train-logits-is-folder", T + ["--task", "classification", "--train-logits",
                                        "{tmp}/empty", "--out", "{tmp}/o"],
     ["--train-logits", "empty", "folder"]),
    ("cls-eval-other-task", E + ["--task", "classification", "--checkpoints",
                                 str(DATA / "reorientation" / "checkpoints"), "--out", "{tmp}/o"],
     ["holds a reorientation checkpoint", "--task classification",
      "train.py --task classification"]),
    ("cls-eval-missing-folder", E + ["--task", "classification", "--checkpoints",
                                     "{tmp}/gone", "--out", "{tmp}/o"],
     ["--checkpoints", "gone", "missing"]),
    ("cls-eval-no-manifest", E + ["--task", "classification", "--checkpoints", "{tmp}/empty",
                                  "--out", "{tmp}/o"], ["--checkpoints", "empty", "manifest.json"]),
    ("cls-eval-out-is-file", E + ["--task", "classification", "--out", "{tmp}/afile"],
     ["--out", "afile", "file"]),
    ("cls-eval-out-shipped", E + ["--task", "classification", "--out",
                                  str(DATA / "classification")], ["--out", "data/", "--force"]),
    ("cls-eval-zero-eval-seeds", E + ["--task", "classification", "--eval-seeds", "0",
                                      "--out", "{tmp}/o"], ["--eval-seeds 0"]),
    ("cls-eval-missing-test-logits", E + ["--task", "classification", "--test-logits",
                                          "{tmp}/val.npz", "--out", "{tmp}/o"],
     ["--test-logits", "val.npz", "not found"]),
    ("unknown-task", T + ["--task", "juggling"], ["juggling", "classification"]),
    ("not-an-int", T + ["--task", "classification", "--seeds", "three"],
     ["--seeds", "invalid int", "--help"]),
    # reorientation
    ("reo-train-missing-tables", T + ["--task", "reorientation", "--tables", "{tmp}/gone",
                                      "--out", "{tmp}/o"], ["--tables", "gone", "missing"]),
    ("reo-train-out-shipped", T + ["--task", "reorientation", "--out",
                                   str(DATA / "reorientation" / "checkpoints")],
     ["--out", "data/", "--force"]),
    ("reo-eval-case-out-of-range", E + ["--task", "reorientation", "--case", "999", "--plot",
                                        "{tmp}/p", "--out", "{tmp}/o"], ["--case 999", "0..206"]),
    ("reo-eval-case-without-plot", E + ["--task", "reorientation", "--case", "3",
                                        "--out", "{tmp}/o"], ["--case", "--plot"]),
    ("reo-eval-plot-is-file", E + ["--task", "reorientation", "--case", "3", "--plot",
                                   "{tmp}/afile", "--out", "{tmp}/o"], ["--plot", "afile"]),
    ("reo-eval-table-mismatch", E + ["--task", "reorientation", "--tables", "{tmp}/tables",
                                     "--out", "{tmp}/o"],
     ["--tables", "tables", "16 samples", "--allow-table-mismatch"]),
    ("reo-eval-tables-without-test", E + ["--task", "reorientation", "--tables", "{tmp}/empty",
                                          "--out", "{tmp}/o"], ["--tables", "empty", "test.npz"]),
    ("reo-eval-other-task", E + ["--task", "reorientation", "--checkpoints",
                                 str(DATA / "localization"), "--out", "{tmp}/o"],
     ["holds a localization checkpoint", "train.py --task reorientation"]),
    # localization
    ("loc-eval-untrained-k", E + ["--task", "localization", "--k", "7", "--out", "{tmp}/o"],
     ["--k 7", "5,9,15"]),
    ("loc-eval-even-k", E + ["--task", "localization", "--k", "6", "--out", "{tmp}/o"],
     ["--k 6", "odd"]),
    ("loc-eval-case-out-of-range", E + ["--task", "localization", "--case", "999", "--plot",
                                        "{tmp}/p", "--out", "{tmp}/o"], ["--case 999", "0..389"]),
    ("loc-eval-missing-dsom", E + ["--task", "localization", "--dsom", "{tmp}/gone",
                                   "--out", "{tmp}/o"], ["--dsom", "gone", "missing"]),
    ("loc-eval-other-task", E + ["--task", "localization", "--checkpoints",
                                 str(DATA / "classification"), "--out", "{tmp}/o"],
     ["holds a classification checkpoint", "train.py --task localization"]),
    ("loc-train-even-k", T + ["--task", "localization", "--k", "6", "--out", "{tmp}/o"],
     ["--k 6", "odd"]),
    ("loc-train-bad-method", T + ["--task", "localization", "--methods", "FMP-3",
                                  "--out", "{tmp}/o"], ["--methods", "FMP-3"]),
    ("loc-train-out-is-file", T + ["--task", "localization", "--out", "{tmp}/afile"],
     ["--out", "afile"]),
    # the reorientation table generator
    ("gen-final-dir-shipped", GEN + ["--split", "test", "--final-dir",
                                     str(DATA / "reorientation" / "tables")],
     ["--final-dir", "data/", "--force"]),
    ("gen-final-dir-holds-split", GEN + ["--split", "test", "--final-dir", "{tmp}/tables"],
     ["--final-dir", "tables", "test split", "--force"]),
    ("gen-zero-samples", GEN + ["--split", "train", "--num-samples", "0"],
     ["--num-samples 0", ">= 1"]),
    ("gen-zero-workers", GEN + ["--split", "train", "--workers", "0"], ["--workers 0"]),
    ("gen-unknown-split", GEN + ["--split", "val"], ["--split", "'val'", "train"]),
    ("gen-out-is-file", GEN + ["--split", "test", "--out", "{tmp}/afile"], ["--out", "afile"]),
    ("gen-missing-objects", GEN + ["--split", "test", "--objects", "{tmp}/meshes"],
     ["--objects", "meshes", "missing"]),
]


def _tree(folder: Path) -> dict:
    """Every file below ``folder``: size, mtime and mode (what a write would change)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(folder))] = (p.is_dir(), 0 if p.is_dir() else st.st_size,
                                           0 if p.is_dir() else st.st_mtime_ns, st.st_mode)
    return out


def _run(case, root: Path) -> dict:
    name, argv, _ = case
    tmp = root / name
    tmp.mkdir()
    _setup(tmp)
    before = _tree(tmp)
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, *[a.format(tmp=tmp) for a in argv]], cwd=tmp,
                          capture_output=True, text=True, timeout=300, env=env)
    return {"proc": proc, "unchanged": _tree(tmp) == before, "tmp": tmp}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_inputs")
    shipped = _tree(DATA)
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        done = dict(zip([c[0] for c in CASES], pool.map(lambda c: _run(c, root), CASES)))
    done["_shipped_unchanged"] = _tree(DATA) == shipped
    return done


def test_enough_cases_across_commands():
    assert len(CASES) >= 25
    argvs = [" ".join(c[1]) for c in CASES]
    for task in ("classification", "reorientation", "localization"):
        assert sum(f"--task {task}" in a for a in argvs) >= 5
    assert sum("tasks.reorientation.generate" in a for a in argvs) >= 5


def test_generator_defaults_stay_out_of_data():
    from tasks.reorientation.selfassess.generate import parse_args

    for split in ("train", "test"):
        a = parse_args(["--split", split])
        for folder in (a.out, a.final_dir):
            assert Path(folder).parts[0] == "runs", folder


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_touches_nothing(case, results):
    name, _, words = case
    r = results[name]
    proc = r["proc"]
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert proc.stdout == "", proc.stdout  # refused before any work was announced
    for w in words:
        assert w.format(tmp=r["tmp"]) in err, (w, err)
    assert r["unchanged"], f"{name} changed files in its folder"
    assert not (r["tmp"] / "runs").exists()


def test_shipped_data_untouched(results):
    assert results["_shipped_unchanged"]


# ----------------------------------------------------------------- the checks themselves

def test_output_dir_accepts_new_nested_folder_without_creating_it(tmp_path):
    path = cli_checks.output_dir("--out", tmp_path / "a" / "b")
    assert path == tmp_path / "a" / "b" and not (tmp_path / "a").exists()
    assert os.listdir(tmp_path) == []  # the write probe is gone


def test_output_dir_inside_shipped_data_needs_force():
    with pytest.raises(UserError, match="--force"):
        cli_checks.output_dir("--out", DATA / "new")
    assert cli_checks.output_dir("--out", DATA / "new", force=True) == DATA / "new"
    assert not (DATA / "new").exists()


def test_complete_run_needs_force(tmp_path):
    cli_checks.complete_run("--out", tmp_path, force=False)  # empty folder: fine
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(UserError, match="complete run"):
        cli_checks.complete_run("--out", tmp_path, force=False)
    cli_checks.complete_run("--out", tmp_path, force=True)


def test_together_and_case_index():
    class A:
        case, plot = 3, None

    with pytest.raises(UserError, match="--case and --plot go together"):
        cli_checks.together(A, "--case", "--plot")
    A.plot = "p"
    cli_checks.together(A, "--case", "--plot")
    cli_checks.case_index(0, 1, "x")
    cli_checks.case_index(None, 0, "x")
    with pytest.raises(UserError, match=r"--case -1: x hold 5 samples; use 0..4"):
        cli_checks.case_index(-1, 5, "x")


def test_table_mismatch_is_refused_or_with_the_flag_a_warning(tmp_path, capsys):
    import argparse

    from tasks.reorientation import cli

    _setup(tmp_path)
    args = argparse.Namespace(tables=str(tmp_path / "tables"), checkpoints=str(
        DATA / "reorientation" / "checkpoints"), case=None, plot=None, allow_table_mismatch=False)
    with pytest.raises(UserError, match="not the table"):
        cli.check_evaluate_args(args)
    args.allow_table_mismatch = True
    cli.check_evaluate_args(args)
    assert capsys.readouterr().err.startswith("warning: --tables")
    args.tables = str(DATA / "reorientation" / "tables")  # the shipped pair matches
    args.allow_table_mismatch = False
    cli.check_evaluate_args(args)


@pytest.mark.parametrize("task,flag,default", [("classification", "--num-updates", "3000"),
                                               ("localization", "--k", "15"),
                                               ("reorientation", "--pi0-epochs", "16")])
def test_task_help_lists_its_flags_with_defaults(task, flag, default):
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "--task", task, "--help"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = " ".join(proc.stdout.split())
    assert flag in text and f"(default: {default}" in text.split(flag, 2)[-1][:200], text
