"""Why the learned policies win or not: how alike candidates look vs how alike they pass.

The paper's Discussion (Sec. V-D): re-choosing by learning beats elimination when actions are
correlated, i.e. when a failure says something about the remaining candidates. We measure it on
the frozen E_o(o) embeddings pi0 gives each candidate.
"""

from __future__ import annotations

import numpy as np

NUM_BINS = 5


def candidate_correlation(samples: dict) -> dict:
    """Pass/fail agreement of candidate pairs against their embedding similarity.

    Returns, over all (sample, j < k) pairs: the agreement rate per quintile of cosine
    similarity, the Pearson correlation of similarity with agreement, the agreement of index
    neighbours (|j - k| = 1) vs all pairs, and the pass rate of the candidate most similar to a
    failed one vs the overall pass rate (what a failure tells about the rest).
    """
    f = np.asarray(samples["obs"]["features"], np.float64)
    passed = np.asarray(samples["assess"]["passed"])
    f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-12)
    sim = np.einsum("nid,njd->nij", f, f)  # [N, 25, 25]
    agree = passed[:, :, None] == passed[:, None, :]
    j, k = np.triu_indices(passed.shape[1], 1)
    s, a = sim[:, j, k].ravel(), agree[:, j, k].ravel()
    edges = np.quantile(s, np.linspace(0, 1, NUM_BINS + 1))
    bins = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, NUM_BINS - 1)
    neighbour = (k - j) == 1
    masked = np.where(np.eye(passed.shape[1], dtype=bool)[None], -np.inf, sim)
    nearest = masked.argmax(-1)  # [N, 25] most similar other candidate
    failed = ~passed
    near_pass = np.take_along_axis(passed, nearest, axis=1)
    return {
        "similarity_quintile_edges": edges.tolist(),
        "agreement_by_similarity_quintile": [float(a[bins == b].mean()) for b in range(NUM_BINS)],
        "pearson_similarity_agreement": float(np.corrcoef(s, a.astype(np.float64))[0, 1]),
        "agreement_index_neighbours": float(agree[:, j, k][:, neighbour].mean()),
        "agreement_all_pairs": float(a.mean()),
        "pass_rate": float(passed.mean()),
        "pass_rate_of_most_similar_to_a_failure": float(near_pass[failed].mean()),
        "pass_rate_of_most_similar_to_a_pass": float(near_pass[passed].mean()),
    }


def claim_vs_sp(summaries: dict) -> dict:
    """Per learned policy: per-seed tsr and 100/pc minus SP's, with mean and a 95% interval
    over seeds (normal approximation; an interval above 0 means "beats SP")."""
    sp = summaries["SP"]
    out = {}
    for name in ("FMP-1", "FMP-2"):
        entry = {}
        for metric in ("tsr", "pc_inv"):
            diffs = np.array([s[metric] - sp[metric] for s in summaries[name]["seeds"]])
            half = 1.96 * diffs.std(ddof=1) / np.sqrt(len(diffs)) if len(diffs) > 1 else np.nan
            lo, hi = diffs.mean() - half, diffs.mean() + half
            entry[metric] = {"per_seed_diff": diffs.tolist(), "mean_diff": float(diffs.mean()),
                             "ci95": [float(lo), float(hi)], "beats_sp": bool(lo > 0)}
        out[name] = entry
    return out


def format_claim(claim: dict) -> str:
    lines = ["Claim 'FMP-1 and FMP-2 beat SP' (difference to SP, 95% interval over seeds):"]
    for name, entry in claim.items():
        t, p = entry["tsr"], entry["pc_inv"]
        lines.append(f"  {name}: tsr {100 * t['mean_diff']:+.2f} pts "
                     f"[{100 * t['ci95'][0]:+.2f}, {100 * t['ci95'][1]:+.2f}] -> "
                     f"{'holds' if t['beats_sp'] else 'does not hold'}; 100/pc "
                     f"{p['mean_diff']:+.3f} [{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}] -> "
                     f"{'holds' if p['beats_sp'] else 'does not hold'}")
    return "\n".join(lines)


def format_correlation(c: dict) -> str:
    q = ", ".join(f"{100 * v:.1f}" for v in c["agreement_by_similarity_quintile"])
    return (f"Candidate correlation: pass/fail agreement by embedding-similarity quintile "
            f"(low -> high) {q}%; Pearson r = {c['pearson_similarity_agreement']:.3f}; "
            f"index neighbours agree {100 * c['agreement_index_neighbours']:.1f}% vs all pairs "
            f"{100 * c['agreement_all_pairs']:.1f}%; the most similar candidate to a failure "
            f"passes {100 * c['pass_rate_of_most_similar_to_a_failure']:.1f}% (to a pass: "
            f"{100 * c['pass_rate_of_most_similar_to_a_pass']:.1f}%; base rate "
            f"{100 * c['pass_rate']:.1f}%)")


# The paper's orderings (Table III), each tested as a paired difference over seeds; SP-sim
# (structure-aware elimination) is compared with the learned policies too.
CLAIMS = (("FMP-2", "FMP-1"), ("FMP-1", "SP"), ("SP", "LPRE"), ("LPRE", "RE"),
          ("FMP-1", "SP-sim"), ("FMP-2", "SP-sim"), ("SP-sim", "SP"))
