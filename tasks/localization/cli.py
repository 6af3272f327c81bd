"""train/evaluate commands for global localization (k x k self-assessment).

    python train.py --task localization [--k 15|5|9|all] [--preset default|tiny] [--out DIR]
                    [--dsom-train DIR [--dsom-fa DIR]]
    python evaluate.py --task localization [--k 5|9|15|all] [--case N --plot DIR] [--dsom DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from fapl_jax import artifacts, dqn, evaluation, metrics, policies, training
from fapl_jax.errors import UserError
from fapl_jax.curves import CurveLog
from tasks.commands import progress, report, run_folder
from tasks.localization import data, dsom, pi0, presets, pretrain, task
from tasks.localization.heads import (fa_checkpoint as _fa_checkpoint, load_head,  # noqa: F401
                                     provenance, trained_by)  # (load_head: cli.load_head)

TASK = "localization"
SHIPPED = Path(__file__).resolve().parents[2] / "data" / "localization"
BASELINES = ("LPRE", "SP", "SP-k")
TEST_DATA = "test_data.npz"  # S-1..S-3 as generated at training time (see README)
ORDER = ("LPRE", "SP", "SP-k", "FMP-1", "FMP-1.5", "FMP-2")
# The paper's localization claims (Tables IV-VI), each a paired tsr difference over seeds
# (training seeds for the heads, evaluation keys for LPRE; SP and SP-k are deterministic).
CLAIMS = (("FMP-1", "SP"), ("FMP-1.5", "SP"), ("FMP-2", "SP"), ("FMP-1", "SP-k"),
          ("FMP-1.5", "FMP-1"), ("FMP-2", "FMP-1"), ("LPRE", "SP"))
# Paper Table V (k = 5, 9, 15) and Table VI (FMP-1.5, k = 15): tsr/% for S-1, S-2, S-3, avg,
# then tns for S-1, S-2, S-3, avg. SP-k is ours (not in the paper).
PAPER = {
    15: {"LPRE": (91.54, 74.16, 86.15, 83.95, 1.03, 1.00, 1.00, 1.01),
         "SP": (90.77, 75.00, 86.92, 84.23, 1.00, 1.01, 1.01, 1.01),
         "FMP-1": (98.46, 86.67, 98.46, 94.53, 1.22, 1.75, 1.45, 1.47),
         "FMP-1.5": (96.92, 95.83, 94.62, 95.79, 1.13, 1.60, 1.21, 1.31),
         "FMP-2": (90.77, 75.83, 88.46, 85.02, 1.01, 1.09, 1.03, 1.04)},
    9: {"LPRE": (89.23, 74.16, 83.85, 82.41, 1.00, 1.00, 1.00, 1.00),
        "SP": (90.77, 75.00, 85.38, 83.72, 1.03, 1.01, 1.05, 1.03),
        "FMP-1": (91.54, 84.59, 93.85, 89.99, 1.08, 1.65, 1.13, 1.29),
        "FMP-2": (87.69, 79.17, 83.85, 83.57, 1.01, 1.01, 1.02, 1.01)},
    5: {"LPRE": (71.54, 52.50, 72.31, 65.45, 1.00, 1.00, 1.00, 1.00),
        "SP": (84.61, 69.17, 81.54, 78.44, 1.31, 1.37, 1.14, 1.27),
        "FMP-1": (86.15, 76.67, 91.54, 84.79, 1.21, 1.46, 1.44, 1.37),
        "FMP-2": (66.15, 59.17, 66.15, 63.82, 2.38, 1.17, 1.01, 1.08)},
}


def parse_ks(value: str, size: int) -> list[int]:
    """'15' | '5,9' | 'all' -> sorted list of k; one-line error otherwise."""
    if value == "all":
        return list(task.KS)
    try:
        ks = sorted({int(v) for v in value.split(",")})
    except ValueError:
        raise UserError(f"--k {value!r}: use an odd integer such as 15, a list like 5,9, "
                        "or 'all'")
    for k in ks:
        task.check_k(k, size)
    return ks


def parse_methods(value: str) -> list[str]:
    methods = [m.strip() for m in value.split(",") if m.strip()]
    bad = [m for m in methods if m not in task.FA_METHODS]
    if bad or not methods:
        raise UserError(f"--methods {value!r}: use a comma list of {', '.join(task.FA_METHODS)}")
    return methods


def add_train_args(p: argparse.ArgumentParser) -> None:
    p.set_defaults(seeds=1)  # one DQN seed by default here: each costs ~5 min per head and k
    p.add_argument("--out", default="runs/localization", help="checkpoint folder to write")
    p.add_argument("--k", default="15", help="neighbourhood size(s): 15, 5,9 or all")
    p.add_argument("--methods", default=",".join(task.FA_METHODS),
                   help="FA heads to train (comma list)")
    p.add_argument("--preset", default="default", choices=presets.PRESETS,
                   help="default: 128x128 maps; tiny: 32x32 smoke run")
    p.add_argument("--data-seed", type=int, default=0, help="seed of the generated data")
    p.add_argument("--num-updates", type=int, default=task.DEFAULT_DQN.num_updates,
                   help="DQN updates per training seed")
    p.add_argument("--lr", type=float, default=task.DEFAULT_DQN.learning_rate,
                   help="DQN learning rate (Adam)")
    p.add_argument("--pi0-epochs", type=int, help="behaviour-cloning epochs (preset's default)")
    p.add_argument("--pi0-target", choices=pi0.TARGETS, default=pi0.Pi0Config.target,
                   help="pi0's behaviour-cloning target: dsom (the paper's: DSOM's 7x7 sigma-3 "
                   "blur of the pose pixel) or gaussian (sigma 1.5 cells, the shipped pi0's)")
    p.add_argument("--fa-layouts", choices=data.FA_LAYOUTS, default=data.DataConfig.fa_layouts,
                   help="layouts of the FA (DQN) maps: test (the test maps' two self-similar "
                   "layouts, default) or any (all four, the shipped heads')")
    p.add_argument("--weight-decay", type=float, default=task.DEFAULT_DQN.weight_decay,
                   help="DQN coupled weight decay (default the paper's 2^-6; 2e-6: the shipped heads')")
    p.add_argument("--fmp15-encoder", choices=task.FMP15_ENCODERS,
                   default=task.DEFAULT_ARCH["FMP-1.5"],
                   help="FMP-1.5's memory encoder: paper (the observation encoder's "
                   "architecture on m_t at full resolution) or coarse (at H/4, the shipped "
                   "heads')")
    p.add_argument("--fmp2-decoder", choices=task.FMP2_DECODERS, default=task.DEFAULT_ARCH["FMP-2"],
                   help="FMP-2's decoder input (L8): gru (the paper's Q = D(GRU(e)), a GRU per cell at "
                   "H x W; default) or bypass (D reads f gated by a GRU at H/4: the previous release's)")
    p.add_argument("--retrain-pi0", action="store_true", help="ignore a pi0 already in --out")
    p.add_argument("--dsom-train", help="train on a DSOM (AdaM_MCL) folder instead of the "
                   "generated data: pi0 on it (its train/), the FA heads on --dsom-fa")
    p.add_argument("--dsom-fa", help="DSOM folder for the FA heads (default: --dsom-train's "
                   "val/, else a held-out quarter of it)")


def add_evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoints", default=str(SHIPPED), help="folder written by train.py")
    p.add_argument("--out", default="runs/localization/eval", help="folder for results.json")
    p.add_argument("--k", default="all", help="5, 9, 15, a list like 5,15, or all (trained)")
    p.add_argument("--eval-seeds", type=int, default=5, help="evaluation keys for LPRE")
    p.add_argument("--dsom", help="evaluate on a DSOM (AdaM_MCL) folder instead of S-1..S-3: "
                   "a sample folder, its val/ (else train/), or each sample subfolder")
    p.add_argument("--case", type=int, help="test sample index (S-1, S-2, S-3 concatenated)")
    p.add_argument("--plot", help="folder for the --case PNGs (Fig. 4 style)")


def check_train_args(args: argparse.Namespace) -> None:
    """--k, --methods and the DSOM folders before the (long) data generation and training."""
    dcfg, _, _ = presets.configs(args.preset)
    parse_ks(args.k, dcfg.size)
    parse_methods(args.methods)
    if args.dsom_fa is not None and args.dsom_train is None:
        raise UserError("--dsom-fa DIR goes with --dsom-train DIR (the folder pi0 trains on)")
    for flag, value in (("--dsom-train", args.dsom_train), ("--dsom-fa", args.dsom_fa)):
        _dsom_scans(flag, value, "train")


def _dsom_scans(flag: str, value: str | None, role: str) -> int:
    """Scans in the sample folders a DSOM folder gives ``role`` (layout checked, one line)."""
    if value is None:
        return 0
    try:
        parts = dsom.dataset_parts(value, role)
        return sum(len(dsom.numbered(path / "scan", ".png")) for _, path in parts)
    except UserError as exc:
        raise UserError(f"{flag}: {exc}")


def _num_test_samples(args, manifest: dict) -> int:
    """How many samples --case can index: the stored S-1..S-3 (or the DSOM folder's scans)."""
    if args.dsom:
        return _dsom_scans("--dsom", args.dsom, "evaluate")
    stored = Path(args.checkpoints) / TEST_DATA
    if stored.is_file():
        try:
            with np.load(stored, allow_pickle=False) as f:
                return sum(len(f[f"{n}/poses"]) for n in data.SEQUENCES)
        except Exception:  # a bad file is reported, with its fix, when it is loaded
            pass
    return len(data.SEQUENCES) * int(manifest["config"]["data"]["sequence_length"])


def check_evaluate_args(args: argparse.Namespace) -> None:
    """--k among the trained heads, --case in range, --dsom present; before any compute."""
    from tasks.commands import checks

    manifest = load_run(Path(args.checkpoints))
    size = int(manifest["config"]["data"]["size"])
    trained = sorted({_split_head(h)[0] for h in manifest["heads"]})
    if not trained:
        raise UserError(f"--checkpoints {args.checkpoints} has no trained heads; train with "
                        f"`python train.py --task {TASK} --k 15`")
    if args.k != "all":
        untrained = [k for k in parse_ks(args.k, size) if k not in trained]
        if untrained:
            raise UserError(f"--k {args.k}: no FA heads trained for k={untrained} in "
                            f"{args.checkpoints}; trained: {','.join(map(str, trained))} "
                            "(or --k all)")
    checks.together(args, "--case", "--plot")
    if manifest["config"].get("dsom") and not args.dsom:
        raise UserError(f"--checkpoints {args.checkpoints} was trained on DSOM folders and has "
                        "no generated test sequences: evaluate with --dsom DIR")
    checks.case_index(args.case, _num_test_samples(args, manifest), "the test sequences")


# --------------------------------------------------------------------------------- train

def _fa_samples(params0: dict, ncfg: pi0.NetConfig, split: dict) -> dict:
    feats, logits = pi0.features_and_logits(params0, ncfg, split)
    return task.make_samples(feats, logits, split["poses"])


def _train_head(method: str, k: int, size: int, channels: int, samples: dict, head: dict,
                cfg: dqn.DQNConfig, seed: int, num_seeds: int, out: Path, curve_log: CurveLog,
                resume: bool = False, chunk_updates: int = 0,
                arch: str | None = None) -> tuple[dict, dict, float]:
    """DQN of one FA head, seeds vmapped. Returns (params [S, ...], stats, seconds)."""
    spec = task.episode_spec(k, size)
    qf = task.fa_qfunction(method, size, channels, arch)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    started = time.time()
    keys = jax.random.split(jax.random.PRNGKey(seed), num_seeds)
    params, hist = training.train_chunked(
        spec, qf, cfg, keys, samples, out=out, name=f"{method}_k{k}", task=TASK,
        init_params=task.init_from_pi0(qf, obs0, head), resume=resume, log=curve_log,
        driver=training.DriverConfig(chunk_updates=chunk_updates))
    seconds = time.time() - started
    tail = max(1, cfg.num_updates // 10)
    stats = {"final_loss": np.asarray(hist["loss"])[:, -tail:].mean(1).tolist(),
             "final_collect_success": np.asarray(hist["success"])[:, -tail:].mean(1).tolist(),
             "first_collect_success": np.asarray(hist["success"])[:, :tail].mean(1).tolist()}
    return params, stats, seconds


def train(args: argparse.Namespace) -> None:
    started = time.time()
    out = Path(args.out)
    dcfg, ncfg, bcfg = presets.configs(args.preset)
    dcfg = dataclasses.replace(dcfg, fa_layouts=args.fa_layouts)
    bcfg = dataclasses.replace(bcfg, target=args.pi0_target)
    if args.pi0_epochs is not None:
        if args.pi0_epochs < 1:
            raise UserError("--pi0-epochs must be >= 1")
        bcfg = dataclasses.replace(bcfg, epochs=args.pi0_epochs)
    if args.num_updates < 1 or args.seeds < 1:
        raise UserError("--num-updates and --seeds must be >= 1")
    ks, methods = parse_ks(args.k, dcfg.size), parse_methods(args.methods)
    t0 = time.time()
    splits, dsom_record = _training_data(args, dcfg)
    data_s = time.time() - t0
    print(f"{'read' if dsom_record else 'generated'} data in {data_s:.1f} s: " +
          ", ".join(f"{k} {len(v['poses'])}" for k, v in splits.items()))
    source = {"pi0_sha256": data.split_hash(splits["pi0"])} if dsom_record else None
    params0, pi0_manifest = pretrain.train_or_load_pi0(out, args.seed, args.data_seed, splits,
                                                       dcfg, ncfg, bcfg, args.retrain_pi0,
                                                       source=source)
    pi0_sha = artifacts.file_sha256(out / "pi0.msgpack")  # under the run's lock
    t0 = time.time()
    samples = _fa_samples(params0, ncfg, splits["fa"])
    cache_s = time.time() - t0
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=args.num_updates,
                              learning_rate=args.lr, weight_decay=args.weight_decay,
                              progress_every=max(1, args.num_updates // 100))
    archs = dict(task.DEFAULT_ARCH, **{"FMP-1.5": args.fmp15_encoder, "FMP-2": args.fmp2_decoder})
    run_path = out / "manifest.json"
    previous = json.loads(run_path.read_text()).get("heads", {}) if run_path.is_file() else {}
    heads = {h: v for h, v in previous.items() if _fa_checkpoint(out, *_split_head(h)).is_file()}
    for h, v in heads.items():
        v.setdefault("trained_by", trained_by(_fa_checkpoint(out, *_split_head(h))))
    curve_log = CurveLog(out)  # curves.csv/png of the heads trained in this run
    for k in ks:
        for i, method in enumerate(methods):
            params, stats, seconds = _train_head(method, k, dcfg.size, ncfg.c1, samples,
                                                 params0["head"], cfg, args.seed + 1 + i,
                                                 args.seeds, out, curve_log, args.resume,
                                                 args.chunk_updates, archs[method])
            arch = {"arch": archs[method]} if archs[method] else {}
            manifest = artifacts.make_manifest(
                TASK, args.seed, dataclasses.asdict(cfg), started, role=method, k=k, **arch,
                num_seeds=args.seeds, train_seconds=round(seconds, 1), pi0_sha256=pi0_sha,
                fa_samples=int(len(splits["fa"]["poses"])), **stats)
            sha = artifacts.save_checkpoint(_fa_checkpoint(out, k, method), params, manifest)
            heads[f"k{k}/{method}"] = {"file": _fa_checkpoint(out, k, method).name,
                                       "sha256": sha, "train_seconds": round(seconds, 1),
                                       "num_seeds": args.seeds, "dqn": dataclasses.asdict(cfg),
                                       "trained_by": provenance(manifest),
                                       **arch, **stats}
            print(f"{method} k={k}: {seconds:.0f} s, collect success "
                  f"{stats['first_collect_success']} -> {stats['final_collect_success']}")
    cost = _cost_per_sample(dsom_record, pi0_manifest, bcfg, len(splits["pi0"]["poses"]),
                            cache_s / len(splits["fa"]["poses"]), heads, cfg)
    print("cost per sample: " + ", ".join(f"{k} {v}" for k, v in cost.items()))
    run_manifest = artifacts.make_manifest(
        TASK, args.seed,
        pretrain.pi0_config_dict(args.seed, args.data_seed, dcfg, ncfg, bcfg, source),
        started, role="run", preset=args.preset, data_seconds=round(data_s, 1),
        data_hashes={k: data.split_hash(v) for k, v in splits.items()},
        pi0={"file": "pi0.msgpack", "top1_within_k": pi0_manifest["top1_within_k"],
             "train_seconds": pi0_manifest.get("train_seconds")},
        heads=heads, dsom=dsom_record, cost_per_sample=cost)
    if dsom_record is None:
        data.save_splits(out / TEST_DATA, {n: splits[n] for n in data.SEQUENCES})
    artifacts.atomic_write_json(run_path, run_manifest)
    print(f"wrote {artifacts.public_path(out)}/manifest.json in {time.time() - started:.0f} s")


def _training_data(args, dcfg: data.DataConfig) -> tuple[dict, dict | None]:
    """Generated splits (--data-seed), or DSOM folders (--dsom-train [--dsom-fa]) and the
    reader's record for the manifest."""
    if args.dsom_train is None:
        return data.make_splits(args.data_seed, dcfg), None
    return dsom.training_splits(args.dsom_train, args.dsom_fa, dcfg.size, args.data_seed,
                                dcfg.fa_maps * dcfg.fa_poses_per_map)


def _cost_per_sample(record, pi0_manifest: dict, bcfg, n_pi0: int, cache_s: float,
                     heads: dict, cfg: dqn.DQNConfig) -> dict:
    """Wall milliseconds per sample of each stage (this run's, or the reused pi0's)."""
    episodes = cfg.num_updates * cfg.episodes_per_update
    cost = {"read_ms": record["read_ms_per_sample"] if record else None,
            "pi0_bc_ms_per_epoch": round(1000 * (pi0_manifest.get("train_seconds") or 0.0)
                                         / (bcfg.epochs * n_pi0), 2),
            "E_o_cache_ms": round(1000 * cache_s, 2)}
    for name, h in heads.items():
        cost[f"dqn_{name}_ms_per_episode"] = round(
            1000 * h["train_seconds"] / (episodes * h["num_seeds"]), 2)
    return cost


def _split_head(name: str) -> tuple[int, str]:
    k, method = name.split("/")
    return int(k[1:]), method


# ------------------------------------------------------------------------------ evaluate

def load_run(ckpt: Path) -> dict:
    """The run manifest of a checkpoint folder, checked; one-line errors."""
    mpath = ckpt / "manifest.json"
    rebuild = f"run `{run_folder.rebuild_command(TASK, ckpt)}` first"
    if not mpath.is_file():
        raise UserError(f"--checkpoints {ckpt}: no manifest.json; {rebuild}")
    try:
        manifest = json.loads(mpath.read_text())
        if manifest["task"] != TASK or manifest["role"] != "run":
            raise KeyError("task/role")
        manifest["heads"], manifest["config"]  # noqa: B018 (presence check)
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"--checkpoints {ckpt}: manifest.json is not a {TASK} run manifest "
                        f"({exc}); {rebuild}")
    return manifest


def eval_splits(args, manifest: dict, dcfg: data.DataConfig,
                infos: list | None = None) -> dict[str, dict]:
    """S-1..S-3: stored CKPT/test_data.npz if present, else regenerated from the run's data
    seed; either way checked against the run's hashes. Or the sequences of a DSOM folder
    (the reader's info of each appended to ``infos``)."""
    if getattr(args, "dsom", None):
        parts, read = dsom.read_parts(args.dsom, "evaluate", dcfg.size)
        if infos is not None:
            infos.extend(dict(i, name=n) for (n, _), i in zip(parts, read))
        return dict(parts)
    if manifest["config"].get("dsom"):
        raise UserError(f"--checkpoints {args.checkpoints} was trained on DSOM folders and has "
                        "no generated test sequences: evaluate with --dsom DIR")
    stored = Path(args.checkpoints) / TEST_DATA
    if stored.is_file():
        return data.load_splits(stored, manifest.get("data_hashes", {}))
    seed = int(manifest["config"]["data_seed"])
    splits = data.make_splits(seed, dcfg, which=data.SEQUENCES)
    for name, split in splits.items():
        want = manifest.get("data_hashes", {}).get(name)
        if want and data.split_hash(split) != want:
            raise UserError(f"test split {name} regenerated from data seed {seed} does not "
                            f"match the run's hash (another code version or platform?): "
                            f"retrain with `python train.py --task {TASK}`")
    return splits


def heat_map_stats(logits: np.ndarray, poses: np.ndarray, size: int, k: int) -> dict:
    """How multimodal pi0 is: mass of softmax(pi0) outside the k x k box of its argmax, and
    how often a cell outside that box has >= half the peak probability (a second mode)."""
    p = jax.nn.softmax(jnp.asarray(logits), -1)
    top = jnp.argmax(p, -1)
    box = jax.vmap(task.make_footprint(k, size, size))(top)
    outside = jnp.where(box, 0.0, p)
    peak = p.max(-1)
    return {"mass_outside_top1_box": float((outside.sum(-1)).mean()),
            "second_mode_ge_half_peak": float((outside.max(-1) >= 0.5 * peak).mean()),
            "top1_within_k": float(pi0.within_k(np.asarray(top), poses, size, k).mean())}


def _methods_for_k(ckpt: Path, manifest: dict, k: int, size: int, channels: int, obs0: dict,
                   eval_seeds: int) -> dict:
    methods = {
        "LPRE": evaluation.Method(policies.learned_then_random(), None, False, eval_seeds),
        "SP": evaluation.Method(policies.sorting_policy(), None, False, 1),
        "SP-k": evaluation.Method(policies.eliminating_policy(), None, False, 1),
    }
    for method in task.FA_METHODS:
        info = manifest["heads"].get(f"k{k}/{method}")
        if info is None:
            continue
        arch = task.head_arch(method, info)
        _, params = load_head(ckpt, k, method, size, channels, obs0, int(info["num_seeds"]), arch)
        methods[method] = evaluation.Method(task.fa_greedy(method, size, channels, arch), params,
                                            True, int(info["num_seeds"]))
    return methods


def _average(per_seq: dict[str, dict], names: list[str]) -> dict:
    """The paper's 'avg' column: per method the mean over sequences of tsr and tns, and the
    same per seed (seed s averaged over the sequences) for the paired orderings."""
    out = {}
    for n in names:
        seeds = [per_seq[s]["methods"][n]["seeds"] for s in per_seq]
        per_seed = [{m: float(np.nanmean([sq[i][m] for sq in seeds])) for m in ("tsr", "tns")}
                    for i in range(len(seeds[0]))]
        out[n] = {m: float(np.nanmean([per_seq[s]["methods"][n][m] for s in per_seq]))
                  for m in ("tsr", "tns")}
        out[n].update(seeds=per_seed, tsr_seed_std=float(np.std([p["tsr"] for p in per_seed])))
    return out


def orderings(per_seq: dict[str, dict], avg: dict) -> dict:
    """`CLAIMS` as paired tsr differences with 95% seed intervals, per sequence and averaged."""
    out = {s: metrics.paired_claims(v["methods"], CLAIMS, ("tsr",)) for s, v in per_seq.items()}
    out["average"] = metrics.paired_claims(avg, CLAIMS, ("tsr",))
    return out


def format_localization_table(k: int, per_seq: dict, avg: dict, names: list[str]) -> str:
    seqs = list(per_seq)
    head = f"{'Method':<8}" + "".join(f"{s:>8}" for s in seqs + ["avg"]) + " |" + \
        "".join(f"{s:>6}" for s in seqs + ["avg"])
    paper = PAPER.get(k, {})
    lines = [f"k = {k}: tsr/% per sequence | tns per sequence" +
             ("   (paper tsr avg / tns avg)" if paper else ""), head, "-" * len(head)]
    for n in names:
        tsr = [100 * per_seq[s]["methods"][n]["tsr"] for s in seqs] + [100 * avg[n]["tsr"]]
        tns = [per_seq[s]["methods"][n]["tns"] for s in seqs] + [avg[n]["tns"]]
        row = f"{n:<8}" + "".join(f"{v:8.2f}" for v in tsr) + " |" + \
            "".join(f"{v:6.2f}" for v in tns)
        if n in paper:
            row += f"   ({paper[n][3]:.2f} / {paper[n][7]:.2f})"
        lines.append(row)
    return "\n".join(lines)


def evaluate(args: argparse.Namespace) -> None:
    started = time.time()
    ckpt = Path(args.checkpoints)
    manifest = load_run(ckpt)
    dcfg, ncfg, _ = presets.from_manifest(manifest["config"])
    size = dcfg.size
    trained_ks = sorted({_split_head(h)[0] for h in manifest["heads"]})
    for head, info in manifest["heads"].items():  # an unknown arch is refused before any work
        if _split_head(head)[1] in task.FA_METHODS:
            task.head_arch(_split_head(head)[1], info)
    ks = trained_ks if args.k == "all" else parse_ks(args.k, size)
    if not ks:
        raise UserError(f"--checkpoints {ckpt} has no trained heads; train with --k")
    missing = [k for k in ks if k not in trained_ks]
    if missing:
        print(f"note: no FA heads trained for k={missing}; evaluating the baselines only")
    if args.eval_seeds < 1:
        raise UserError("--eval-seeds must be >= 1")
    if (args.case is None) != (args.plot is None):
        raise UserError("--case N and --plot DIR go together")
    params0, _ = pretrain.load_pi0(ckpt / "pi0.msgpack", ncfg, size)
    infos: list = []
    splits = eval_splits(args, manifest, dcfg, infos)
    total = sum(len(s["poses"]) for s in splits.values())
    if args.case is not None and not 0 <= args.case < total:
        raise UserError(f"--case {args.case}: the test sequences hold {total} samples; "
                        f"use 0..{total - 1}")
    samples = {}
    with progress.bar(len(splits), "pi0 on the test sequences", "seq") as bar:
        for name, s in splits.items():
            samples[name] = _fa_samples(params0, ncfg, s)
            bar.update(1)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], next(iter(samples.values()))["obs"])
    results = {"task": TASK, "num_actions": size * size, "max_trials": task.MAX_TRIALS,
               "map_size": size, "k": {}}
    base = jax.random.PRNGKey(args.seed)
    bar = progress.bar(len(ks) * len(samples), "evaluating (k, sequence)", "seq")
    printed = []
    for k in ks:
        key = jax.random.fold_in(base, k)  # results for one k do not depend on the other ks
        spec = task.episode_spec(k, size)
        methods = _methods_for_k(ckpt, manifest, k, size, ncfg.c1, obs0, args.eval_seeds)
        names = [n for n in ORDER if n in methods]
        per_seq = {}
        for name, s in samples.items():
            bar.set_postfix_str(f"k={k} {name}")
            key, k_roll, k_boot = jax.random.split(key, 3)
            t0 = time.time()
            rollouts = evaluation.run_methods(spec, methods, s, k_roll, strategy="compacted",
                                              key_names=ORDER)
            summaries = evaluation.summarize_methods(rollouts, k_boot)
            per_seq[name] = {
                "split": name, "num_samples": int(len(splits[name]["poses"])),
                "methods": {n: summaries[n] for n in names},
                "pi0": heat_map_stats(np.asarray(s["obs"]["prior"]), splits[name]["poses"],
                                      size, k),
                "eval_seconds": round(time.time() - t0, 2)}
            bar.update(1)
        avg = _average(per_seq, names)
        claims = orderings(per_seq, avg)
        results["k"][str(k)] = {"sequences": per_seq, "average": {"methods": avg},
                                "orderings": claims}
        printed.append(format_localization_table(k, per_seq, avg, names) + "\n" +
                       "averaged over the sequences: " +
                       report.format_paired_claims(claims["average"]) + "\n" +
                       "pi0 heat maps: " + "; ".join(
            f"{n} top-1-within-k {v['pi0']['top1_within_k']:.3f}, mass outside top-1 box "
            f"{v['pi0']['mass_outside_top1_box']:.3f}, 2nd mode >= peak/2 "
            f"{v['pi0']['second_mode_ge_half_peak']:.3f}" for n, v in per_seq.items()) + "\n")
    bar.close()
    print("\n".join(printed))
    results["manifest"] = artifacts.make_manifest(
        TASK, args.seed, {"eval_seeds": args.eval_seeds, "k": ks}, started,
        checkpoints=str(ckpt), dsom=args.dsom, dsom_files=infos or None, trained_with={
            "code_version": manifest.get("code_version"), "config": manifest["config"],
            "heads": manifest["heads"]})
    out = Path(args.out)
    artifacts.atomic_write_json(out / "results.json", results)
    print(f"wrote {out / 'results.json'}")
    if args.case is not None:
        from tasks.localization import plots

        paths = plots.plot_case(args.case, ks[-1], splits, samples, ckpt, manifest, size,
                                ncfg.c1, Path(args.plot))
        print("wrote " + ", ".join(str(p) for p in paths))
