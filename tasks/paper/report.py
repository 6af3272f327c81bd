"""The paper report: every table of the paper (`tasks.paper.tables`) from a run's
results.json files, each number beside its interval and the paper's, and whether each of
the paper's orderings holds in this run; as report.md (readable on GitHub, with the run's
figures) and report.json (the same, machine-readable).

    python -m tasks.paper.report RESULTS [RESULTS ...] --out DIR

RESULTS: results.json files, or folders holding them (``evaluate.py --task all``'s --out:
one folder per task). Every number of the report is read from them (each cell names its
``source``: the task and the path in its results.json) or computed from their per-seed
values (the intervals over seeds and the paired orderings); nothing else is read.
Exit codes: 0, 2 for bad input (one line).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from fapl_jax.errors import UserError
from tasks.paper.tables import PERCENT, Column, Table, paper_tables, paper_values

TASKS = ("classification", "reorientation", "localization")
SCHEMA = "fapl-jax/paper-report/1"


def find_results(inputs: list[str | os.PathLike]) -> dict[str, Path]:
    """{task: results.json path} from files and folders (a folder: its results.json and its
    subfolders' <task>/results.json). UserError for a missing input or a task given twice."""
    found: dict[str, Path] = {}
    for given in inputs:
        path = Path(given)
        if path.is_dir():
            files = [f for f in [path / "results.json", *sorted(path.glob("*/results.json"))]
                     if f.is_file()]
            if not files:
                raise UserError(f"{given}: no results.json in it or in its subfolders; pass "
                                "evaluate.py's --out folder or a results.json file")
        elif path.is_file():
            files = [path]
        else:
            raise UserError(f"{given}: no such file or folder; pass a results.json or the "
                            "folder evaluate.py --task all wrote")
        for f in files:
            task = read_results(f).get("task")
            if task not in TASKS:
                raise UserError(f"{f}: its 'task' is {task!r}, not one of {', '.join(TASKS)}; "
                                "pass the results.json of an evaluate.py command")
            if task in found and found[task].resolve() != f.resolve():
                raise UserError(f"{f}: a second results.json of task {task} (the first is "
                                f"{found[task]}); pass one per task")
            found[task] = f
    return found


def read_results(path: str | os.PathLike) -> dict:
    """A results.json as a dict (one-line UserError where it is unreadable or not an object)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: not a readable JSON file ({exc}); rerun the evaluate "
                        "command that wrote it")
    if not isinstance(doc, dict):
        raise UserError(f"{path}: holds a {type(doc).__name__}, not a results.json object")
    return doc


def _at(doc: dict, path: tuple[str, ...]):
    """doc[path[0]][path[1]]...; KeyError naming the path where it is not there."""
    node = doc
    for part in path:
        if not isinstance(node, dict) or part not in node:
            raise KeyError("/".join(path))
        node = node[part]
    return node


def _fill(where: tuple[str, ...], method: str, k: int | None) -> tuple[str, ...]:
    return tuple(p.format(k=k, method=method) for p in where)


def _seed_interval(values: list[float]) -> list[float] | None:
    """mean +- 1.96 standard errors over seeds (normal approximation), None for one seed."""
    if len(values) < 2:
        return None
    v = np.asarray(values, np.float64)
    half = 1.96 * v.std(ddof=1) / np.sqrt(len(v))
    return [float(v.mean() - half), float(v.mean() + half)]


def cell(task: str, doc: dict, where: tuple[str, ...], metric: str, paper: float | None) -> dict:
    """One number of this run at ``where`` (a method summary; KeyError where there is none),
    its interval and the paper's; value None where the summary lacks the metric."""
    summary = _at(doc, where)
    value, source = summary.get(metric), where + (metric,)
    if isinstance(value, dict):  # reorientation's executed column: {"mean", "per_seed"}
        value, source = value["mean"], source + ("mean",)
    if value is None or not np.isfinite(value):
        return {"value": None, "interval": None, "interval_kind": None, "paper": paper,
                "source": None}
    scale = 100.0 if metric in PERCENT else 1.0
    if f"{metric}_ci" in summary:
        interval, kind = summary[f"{metric}_ci"], "bootstrap 95% over samples"
    else:
        interval = _seed_interval([s[metric] for s in summary.get("seeds", [])])
        kind = "normal 95% over seeds" if interval else None
    return {"value": float(value) * scale,
            "interval": [float(x) * scale for x in interval] if interval else None,
            "interval_kind": kind, "paper": paper, "source": f"{task}:/" + "/".join(source)}


def _claim(table: Table, summaries: dict, paper: dict, a: str, b: str, metric: str,
           where: tuple[str, ...], k: int | None) -> dict:
    """One ordering A > B on ``metric``: the paper's two numbers (from the column of this
    metric at ``where``) and this run's difference (`fapl_jax.metrics.paired_claims`)."""
    from fapl_jax.metrics import paired_claims

    col = next((c for c in table.columns if c.metric == metric and c.where[:-1] == where), None)
    pa, pb = (paper.get((m, k), paper.get((m, None))) for m in (a, b))
    idx = None if col is None else col.paper_index
    p = None if idx is None or pa is None or pb is None else (pa[idx], pb[idx])
    claim = paired_claims(summaries, [(a, b)], (metric,))[f"{a} > {b}"][metric]
    scale = 100.0 if metric in PERCENT else 1.0
    at = _fill(where, "", k)
    return {"claim": f"{a} > {b}", "metric": metric, "k": k,
            "over": at[-2] if len(at) > 1 else "all samples",
            "paper": None if p is None else {"a": p[0], "b": p[1], "holds": p[0] > p[1]},
            "mean_diff": claim["mean_diff"] * scale,
            "ci95": None if claim["ci95"] is None else [x * scale for x in claim["ci95"]],
            "holds": claim["holds"], "same_direction_as_paper": None
            if p is None or claim["mean_diff"] == 0 or p[0] == p[1]
            else bool(np.sign(claim["mean_diff"]) == np.sign(p[0] - p[1]))}


def _claims(table: Table, doc: dict, paper: dict, ks: list) -> list[dict]:
    """Every ordering of ``table`` at every k and place it names that this run has."""
    out = []
    for k in ks:
        for where in table.claim_where:
            try:
                summaries = _at(doc, _fill(where, "", k))
            except KeyError:
                continue
            out += [_claim(table, summaries, paper, a, b, metric, where, k)
                    for a, b in table.claims if a in summaries and b in summaries
                    for metric in table.claim_metrics]
    return out


def build_table(table: Table, doc: dict, paper: dict) -> dict:
    """The JSON of one table: rows of cells (methods this run did not evaluate are left out,
    and named), and the orderings."""
    rows, absent, first_missing = [], [], None
    for row in table.rows:
        values = paper.get((row.method, row.k), paper.get((row.method, None)))
        try:
            cells = {c.label: cell(table.task, doc, _fill(c.where, row.method, row.k), c.metric,
                                   None if values is None or c.paper_index is None
                                   else values[c.paper_index])
                     for c in table.columns}
        except KeyError as exc:
            absent.append(row.method if row.k is None else f"{row.method} (k = {row.k})")
            first_missing = first_missing or exc
            continue
        rows.append({"method": row.method, "k": row.k, "cells": cells})
    if not rows:
        raise first_missing
    ks = sorted({r.k for r in table.rows}, key=lambda k: -1 if k is None else -k)
    return {"key": table.key, "title": table.title, "task": table.task,
            "columns": [c.label for c in table.columns], "rows": rows,
            "not_in_this_run": absent, "orderings": _claims(table, doc, paper, ks)}


def build_report(results: dict[str, Path]) -> dict:
    """The report's JSON from {task: results.json path} (tasks not given: named as missing)."""
    docs = {t: read_results(p) for t, p in results.items()}
    paper = paper_values()
    tables, missing = [], []
    for table in paper_tables():
        if table.task not in docs:
            missing.append(table.key)
            continue
        try:
            tables.append(build_table(table, docs[table.task], paper[table.key]))
        except (KeyError, TypeError) as exc:
            what = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            raise UserError(f"{results[table.task]}: lacks {what} for table {table.key} (no "
                            "method of it is there); rerun the evaluate command that wrote it")
    return {"schema": SCHEMA, "tables": tables, "missing_tables": missing,
            "sources": {t: {"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest(),
                            "code_version": docs[t].get("manifest", {}).get("code_version")}
                        for t, p in sorted(results.items())},
            "figures": _figures(results)}


def _figures(results: dict[str, Path]) -> list[str]:
    """The pictures the run wrote beside its results (curves, cases, heat maps)."""
    return sorted({str(f) for p in results.values() for f in p.parent.rglob("*.png")})


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _md_cell(c: dict) -> str:
    ci = "" if c["interval"] is None else f" [{_num(c['interval'][0])}, {_num(c['interval'][1])}]"
    return f"{_num(c['value'])}{ci} ({_num(c['paper'])})"


def _md_claim(o: dict) -> str:
    where = f"k = {o['k']}, " if o["k"] is not None else ""
    paper = "not in the paper" if o["paper"] is None else (
        f"paper {_num(o['paper']['a'])} vs {_num(o['paper']['b'])}: "
        f"{'holds' if o['paper']['holds'] else 'does not hold'}")
    ci = "no interval (one seed)" if o["ci95"] is None else \
        f"[{_num(o['ci95'][0])}, {_num(o['ci95'][1])}]"
    verdict = "holds" if o["holds"] else "does not hold"
    agree = {None: "", True: " (the paper's direction)", False: " (against the paper's)"}[
        o["same_direction_as_paper"]] if o["mean_diff"] != 0 else " (no difference)"
    return (f"- {o['claim']} ({o['metric']}; {where}{o['over']}): "
            f"{paper}; this run {o['mean_diff']:+.2f}{agree} {ci}: {verdict}")


def to_markdown(report: dict, out: Path) -> str:
    """report.md: per table, this run's number [interval] (the paper's), then the orderings."""
    lines = ["# fapl-jax: the paper's tables from this run", "",
             "Each cell: this run's number [95% interval] (the paper's number); tsr and "
             "executed tsr in %. Intervals: the bootstrap over samples where results.json "
             "has one (tsr, 100/pc), else normal over seeds; none for one seed. An ordering "
             "A > B holds when its paired difference over seeds has a 95% interval above 0.",
             "",
             "Sources: " + "; ".join(f"{t} `{s['path']}` (code {s['code_version']}, sha256 "
                                     f"{s['sha256'][:12]})" for t, s in report["sources"].items())]
    if report["missing_tables"]:
        lines += ["", "Not in this run: tables " + ", ".join(report["missing_tables"]) +
                  " (their task's results.json was not given)."]
    for t in report["tables"]:
        with_k = any(r["k"] is not None for r in t["rows"])
        head = ["method"] + (["k"] if with_k else []) + t["columns"]
        lines += ["", f"## {t['title']}", "", "| " + " | ".join(head) + " |",
                  "|" + "---|" * len(head)]
        for r in t["rows"]:
            lines.append("| " + " | ".join([r["method"]] + ([str(r["k"])] if with_k else [])
                                           + [_md_cell(r["cells"][c]) for c in t["columns"]])
                         + " |")
        if t["not_in_this_run"]:
            lines += ["", "Not evaluated in this run: " + ", ".join(t["not_in_this_run"]) + "."]
        if t["orderings"]:
            lines += ["", "Orderings:", ""] + [_md_claim(o) for o in t["orderings"]]
    if report["figures"]:
        lines += ["", "## Figures", ""] + [
            f"![{Path(f).name}]({os.path.relpath(Path(f).resolve(), out.resolve())})"
            for f in report["figures"]]
    return "\n".join(lines) + "\n"


def write_report(inputs: list[str | os.PathLike], out: str | os.PathLike) -> Path:
    """report.json and report.md in ``out`` from ``inputs`` (see `find_results`)."""
    from fapl_jax.artifacts import atomic_write_bytes, atomic_write_json

    started, out = time.time(), Path(out)
    report = build_report(find_results(inputs))
    report["manifest"] = {"command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
                          "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "wall_time_s": round(time.time() - started, 3)}
    atomic_write_json(out / "report.json", report)
    atomic_write_bytes(out / "report.md", to_markdown(report, out).encode())
    return out / "report.md"


def main(argv: list[str] | None = None) -> int:
    from tasks.commands import checks

    p = checks.OneLineParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("results", nargs="+", help="results.json files, or folders holding them")
    p.add_argument("--out", required=True, help="folder for report.md and report.json")
    p.add_argument("--force", action="store_true", help="allow --out inside data/")
    args = p.parse_args(argv)
    try:
        checks.output_dir("--out", args.out, args.force)
        print(f"wrote {write_report(args.results, args.out)}")
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
