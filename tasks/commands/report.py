"""What the evaluate commands report: results.json's common schema, the paper-style table
of tsr / 100/pc / tns, and the paired orderings as text (from `fapl_jax.evaluation`'s and
`fapl_jax.metrics`' summaries)."""

from __future__ import annotations

import numpy as np

from fapl_jax.spec import EpisodeSpec


def results_document(task: str, split: str, num_samples: int, spec: EpisodeSpec,
                     summaries: dict[str, dict], order: list[str], manifest: dict,
                     **extra) -> dict:
    """The common results.json schema: task, split, sizes, methods in ``order``, manifest."""
    return {"task": task, "split": split, "num_samples": int(num_samples),
            "num_actions": int(spec.num_actions), "max_trials": spec.max_trials,
            "methods": {k: summaries[k] for k in order}, **extra, "manifest": manifest}


def _num(value: float, width: int) -> str:
    """A table cell: 2 decimals, or '-' where undefined (tns when nothing passed)."""
    return f"{value:{width}.2f}" if np.isfinite(value) else f"{'-':>{width}}"


def format_table(summaries: dict[str, dict], order: list[str], paper: dict | None = None,
                 with_pc: bool = False) -> str:
    """A plain-text table like the paper's: tsr/% [95% CI], (100/pc), tns, and paper values."""
    head = f"{'Method':<8} {'tsr/%':>7} {'95% CI':>16}"  # fits [100.00, 100.00]
    head += f" {'100/pc':>7}" if with_pc else ""
    paper_cols = "tsr/100pc/tns" if with_pc else "tsr/tns"
    head += f" {'tns':>5}" + (f"   paper {paper_cols}" if paper else "")
    lines = [head, "-" * len(head)]
    for name in order:
        s = summaries[name]
        lo, hi = s["tsr_ci"]
        row = f"{name:<8} {100 * s['tsr']:7.2f} {f'[{100 * lo:.2f}, {100 * hi:.2f}]':>16}"
        row += f" {_num(s['pc_inv'], 7)}" if with_pc else ""
        row += f" {_num(s['tns'], 5)}"
        if paper and name in paper:
            row += "   " + " / ".join(f"{v:g}" for v in paper[name])
        lines.append(row)
    return "\n".join(lines)


def format_paired_claims(claims: dict) -> str:
    """`fapl_jax.metrics.paired_claims` as text: tsr (and executed) in points, 100/pc where
    compared."""
    def part(e, scale, fmt):
        if e["ci95"] is None:
            return f"{scale * e['mean_diff']:{fmt}} (both deterministic: no seed interval)"
        lo, hi = e["ci95"]
        return (f"{scale * e['mean_diff']:{fmt}} [{scale * lo:{fmt}}, {scale * hi:{fmt}}] "
                f"{'holds' if e['holds'] else 'does not hold'}")

    lines = ["Orderings (A - B, tsr in points, 95% interval over seeds; holds = interval above 0):"]
    for name, e in claims.items():
        row = f"  {name:16s} tsr {part(e['tsr'], 100, '+6.2f')}"
        row += f"; 100/pc {part(e['pc_inv'], 1, '+.3f')}" if "pc_inv" in e else ""
        lines.append(row + (f"; executed {part(e['executed'], 100, '+6.2f')}"
                            if "executed" in e else ""))
    return "\n".join(lines)
