"""``python -m tasks.commands.compare A/results.json B/results.json``: one method, two runs.

Each method present in both ``results.json`` files (two `evaluate.py` runs of one task on one
split, e.g. a default against a variant flag) is compared seed by seed: the per-seed difference
A - B of tsr and of every other per-seed metric both carry, its mean and 95% interval
(`fapl_jax.metrics.paired_claims`: training seed s of A pairs with seed s of B, the pairing the
vmapped seeds of one ``--seed`` give). Prints a table; ``--json`` also writes it. Refuses
(one line, exit 2) files of different tasks, splits or sample counts.

Localization's ``results.json`` holds one table per k and per test sequence: ``--k`` picks the
k (default 15) and ``--part`` the sequence (``S-1`` .. ``S-3``) or ``average`` (the default:
the mean over the sequences, per seed, as the README's tables report).
"""

from __future__ import annotations

from fapl_jax.errors import UserError

PROG = "python -m tasks.commands.compare"
METRICS = ("tsr", "pc_inv", "tns", "executed")


def _load(path: str) -> dict:
    from tasks.paper.report import read_results

    doc = read_results(path)
    if not isinstance(doc.get("methods"), dict) and not isinstance(doc.get("k"), dict):
        raise UserError(f"{path}: not a readable results.json (no methods); pass a file evaluate.py wrote")
    return doc


def select(doc: dict, k: int = 15, part: str = "average", path: str = "results.json") -> dict:
    """The ``{task, split, num_samples, methods}`` table of ``doc``: itself, or for a per-k
    document (localization) the table of ``k`` and ``part`` (a sequence name or ``average``),
    compared on tsr and tns only (its per-sequence ``pc_inv`` is 100 x tsr, not a cost)."""
    if "k" not in doc:
        return doc
    tables = doc["k"]
    if str(k) not in tables:
        raise UserError(f"--k {k}: {path} has k = {', '.join(sorted(tables, key=int))}; pass one of those")
    per_k = tables[str(k)]
    if part == "average":
        return {"task": doc.get("task"), "split": f"average k={k}", "methods": per_k["average"]["methods"],
                "num_samples": sum(s.get("num_samples", 0) for s in per_k["sequences"].values()),
                "metrics": ("tsr", "tns")}
    if part not in per_k["sequences"]:
        raise UserError(f"--part {part}: {path} has {', '.join(per_k['sequences'])} or average")
    seq = per_k["sequences"][part]
    return {"task": doc.get("task"), "split": f"{part} k={k}", "methods": seq["methods"],
            "num_samples": seq.get("num_samples"), "metrics": ("tsr", "tns")}


def compare(a: dict, b: dict, methods: list[str] | None = None) -> dict:
    """{method: {metric: paired_claims entry}} for the methods of both documents (or ``methods``)."""
    from fapl_jax.metrics import paired_claims

    for key in ("task", "split", "num_samples"):
        if a.get(key) != b.get(key):
            raise UserError(f"the two results differ in {key} ({a.get(key)} vs {b.get(key)}); "
                            "compare runs of one task on one split")
    names = [m for m in a["methods"] if m in b["methods"]] if methods is None else methods
    out = {}
    for name in names:
        if name not in a["methods"] or name not in b["methods"]:
            raise UserError(f"--methods {name}: not in both results (A: {sorted(a['methods'])})")
        sa, sb = a["methods"][name]["seeds"], b["methods"][name]["seeds"]
        metrics = tuple(m for m in a.get("metrics", METRICS) if all(m in s for s in sa + sb))
        claim = paired_claims({"A": {"seeds": sa}, "B": {"seeds": sb}}, [("A", "B")], metrics)["A > B"]
        out[name] = {"num_seeds": claim["num_seeds"], **{m: claim[m] for m in metrics},
                     "a_tsr": a["methods"][name]["tsr"], "b_tsr": b["methods"][name]["tsr"]}
    return out


def format_table(result: dict) -> str:
    rows = ["| method | seeds | A tsr | B tsr | A - B tsr (points) [95%] | A - B 100/pc [95%] | A - B tns [95%] |",
            "|---|---|---|---|---|---|---|"]
    for name, r in result.items():
        cells = []
        for metric, scale in (("tsr", 100.0), ("pc_inv", 1.0), ("tns", 1.0)):
            if metric not in r:
                cells.append("-")
                continue
            m, ci = r[metric]["mean_diff"] * scale, r[metric]["ci95"]
            cells.append(f"{m:+.2f}" + ("" if ci is None else f" [{ci[0] * scale:+.2f}, {ci[1] * scale:+.2f}]"))
        rows.append(f"| {name} | {r['num_seeds']} | {100 * r['a_tsr']:.2f} | {100 * r['b_tsr']:.2f} | "
                    f"{cells[0]} | {cells[1]} | {cells[2]} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    from tasks.commands.checks import OneLineParser
    from tasks.commands.tool import add_tool_flags, run_tool

    p = OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("a", help="results.json of run A")
    p.add_argument("b", help="results.json of run B")
    p.add_argument("--methods", default=None, help="comma-separated methods (default: all in both)")
    p.add_argument("--k", type=int, default=15, help="localization: the k whose table is compared (default 15)")
    p.add_argument("--part", default="average",
                   help="localization: a test sequence (S-1, S-2, S-3) or average (default)")
    p.add_argument("--json", default=None, help="also write the comparison here")
    p.add_argument("--seed", type=int, default=0, help="unused (the comparison is exact); kept for CLI uniformity")
    add_tool_flags(p, writes="--json")
    args = p.parse_args(argv)

    def body() -> int:
        from tasks.commands import checks

        if args.json:
            checks.output_file("--json", args.json, args.force)
        a, b = (select(_load(f), args.k, args.part, f) for f in (args.a, args.b))
        result = compare(a, b, args.methods.split(",") if args.methods else None)
        print(format_table(result))
        if args.json:
            from fapl_jax.artifacts import atomic_write_json
            atomic_write_json(args.json, {"a": args.a, "b": args.b, "methods": result})
        return 0

    return run_tool(PROG, body, kept=lambda: "nothing was written", debug=args.debug)


if __name__ == "__main__":
    raise SystemExit(main())
