"""train/evaluate commands for sequential image classification."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from fapl_jax import artifacts, evaluation, metrics, policies, training
from fapl_jax.errors import UserError
from tasks.classification import data, pi0, task
from tasks.commands import report, run_folder

TASK = "classification"
SHIPPED = Path(__file__).resolve().parents[2] / "data" / "classification"
PAPER_TABLE_I = {"RE": (0.54, 2.93), "LPRE": (70.06, 1.01), "SP": (89.05, 1.39),
                 "FMP-1": (89.05, 1.39), "FMP-2": (89.07, 1.39)}
ORDER = ["RE", "LPRE", "SP", "FMP-1", "FMP-2"]


def add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/classification", help="checkpoint folder to write")
    p.add_argument("--train-logits", help=".npz with logits [N, C], labels [N] for DQN training")
    p.add_argument("--test-logits", help=".npz with logits [N, C], labels [N] (checked, noted)")
    p.add_argument("--num-updates", type=int, help="DQN updates (default: "
                   f"{task.DEFAULT_DQN.num_updates}, {task.LARGE_DQN.num_updates} above 100 labels)")
    p.add_argument("--lr", type=float, help="DQN learning rate (default: "
                   f"{task.DEFAULT_DQN.learning_rate:g}, {task.LARGE_DQN.learning_rate:g} above "
                   "100 labels)")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="FA-training samples held out for the validation tsr curve")
    p.add_argument("--pi0-epochs", type=int, default=pi0.Pi0Config().epochs,
                   help="pi0 training epochs")
    p.add_argument("--retrain-pi0", action="store_true", help="ignore a pi0 already in --out")


def add_evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoints", default=str(SHIPPED), help="folder written by train.py")
    p.add_argument("--out", default="runs/classification/eval", help="folder for results.json")
    p.add_argument("--test-logits", help="test .npz (required if trained from logits files)")
    p.add_argument("--eval-seeds", type=int, default=5, help="evaluation keys for RE and LPRE")
    p.add_argument("--eval-batch", type=int, default=5000,
                   help="test samples per jitted pass (bounds memory for 50,000 x 1000)")


def _logits(args: argparse.Namespace, flag: str):
    """(logits, labels) of ``--train-logits``/``--test-logits``, read once and checked (also
    against T: see `check_classes`); None when the flag was not given."""
    attr = flag.lstrip("-").replace("-", "_")
    cache = vars(args).setdefault("_loaded_logits", {})
    if getattr(args, attr, None) is None:
        return None
    if flag not in cache:
        cache[flag] = data.load_logits_file(getattr(args, attr), flag)
        check_classes(flag, getattr(args, attr), cache[flag][0].shape[1])
    return cache[flag]


def check_classes(flag: str, path, num_classes: int) -> None:
    """Refuse logits with fewer classes than the T trials of an episode.

    Decided (issue 19): refuse rather than define T = min(T, A). With A <= T every method
    tries every label and passes every sample, tns and the paper's T = 5 comparison mean
    nothing, and SP's top-T identity would silently change meaning.
    """
    if num_classes < task.MAX_TRIALS:
        raise UserError(f"{flag} {path}: has {num_classes} classes, fewer than the "
                        f"T = {task.MAX_TRIALS} trials of an episode (every method would pass "
                        f"every sample); pass logits with at least {task.MAX_TRIALS} classes")


def check_train_args(args: argparse.Namespace) -> None:
    """The logits files (read, checked, kept for train) before any folder is made."""
    if args.test_logits and not args.train_logits:
        raise UserError("--test-logits needs --train-logits too (digits needs neither)")
    train, test = _logits(args, "--train-logits"), _logits(args, "--test-logits")
    if train is not None and test is not None and test[0].shape[1] != train[0].shape[1]:
        raise UserError(f"--test-logits has {test[0].shape[1]} classes but "
                        f"--train-logits has {train[0].shape[1]}: use files of one model")
    if train is not None and int(round(args.val_fraction * len(train[1]))) >= len(train[1]):
        raise UserError(f"--val-fraction {args.val_fraction} leaves no training samples of "
                        f"the {len(train[1])} in --train-logits")


def check_evaluate_args(args: argparse.Namespace) -> None:
    """--test-logits read and checked (against T too) before any compute."""
    _logits(args, "--test-logits")


def _digits_pi0(out: Path, seed: int, cfg: pi0.Pi0Config, retrain: bool, splits) -> dict:
    """Train pi0 on the digits pi0 split, or reuse OUT/pi0.msgpack made with the same config."""
    path = out / "pi0.msgpack"
    template = run_folder.param_template(
        lambda: pi0.DigitsCNN().init(jax.random.PRNGKey(0), splits["pi0"][0][:1])["params"])
    want = {"seed": seed, "config": dataclasses.asdict(cfg)}
    found = None if retrain else run_folder.reusable_checkpoint(path, template, TASK, want)
    if found is not None:
        return found[0]
    started = time.time()
    print(f"training pi0 (DigitsCNN, {cfg.epochs} epochs) on {len(splits['pi0'][1])} images")
    params, losses = pi0.train_pi0(jax.random.PRNGKey(seed), *splits["pi0"], cfg)
    acc = {k: float((pi0.pi0_logits(params, x).argmax(1) == y).mean())
           for k, (x, y) in splits.items()}
    print(f"pi0 top-1 accuracy: " + ", ".join(f"{k} {v:.4f}" for k, v in acc.items()))
    artifacts.save_checkpoint(path, params, artifacts.make_manifest(
        TASK, seed, dataclasses.asdict(cfg), started, role="pi0", top1=acc,
        final_loss=float(losses[-1])))
    return params


def _split_validation(logits: np.ndarray, labels: np.ndarray, fraction: float):
    """(train, validation) logits/labels: a fixed 1/10-style held-out part (seed 0)."""
    if not 0.0 <= fraction < 1.0:
        raise UserError(f"--val-fraction {fraction}: must be in [0, 1)")
    n_val = int(round(fraction * len(labels)))
    if n_val == 0:
        return (logits, labels), None
    if n_val == len(labels):
        raise UserError(f"--val-fraction {fraction} leaves no training samples")
    perm = np.random.default_rng(0).permutation(len(labels))
    val, fit = perm[:n_val], np.sort(perm[n_val:])
    return (logits[fit], labels[fit]), (logits[val], labels[val])


def train(args: argparse.Namespace) -> None:
    started = time.time()
    out = Path(args.out)
    check_train_args(args)  # read once by the pre-compute checks; cached on args
    pi0_sha = None
    if args.train_logits:
        fa_logits, fa_labels = _logits(args, "--train-logits")
        source = {"kind": "logits", "train_logits": str(args.train_logits)}
    else:
        splits = data.load_digits_splits()
        params0 = _digits_pi0(out, args.seed, pi0.Pi0Config(epochs=args.pi0_epochs),
                              args.retrain_pi0, splits)
        pi0_sha = artifacts.file_sha256(out / "pi0.msgpack")  # under the run's lock
        fa_logits, fa_labels = pi0.pi0_logits(params0, splits["fa"][0]), splits["fa"][1]
        source = {"kind": "digits"}
    num_actions = fa_logits.shape[1]
    (fit_logits, fit_labels), val = _split_validation(fa_logits, fa_labels, args.val_fraction)
    base = task.dqn_config(num_actions)
    cfg = dataclasses.replace(
        base, num_updates=base.num_updates if args.num_updates is None else args.num_updates,
        learning_rate=base.learning_rate if args.lr is None else args.lr)
    spec, qf = task.episode_spec(num_actions), task.fmp2(num_actions)
    samples = task.make_samples(fit_logits, fit_labels)
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    print("FMP-1 has identity E_m and D here: no parameters to train (it is SP by construction)")
    print(f"training FMP-2 by DQN (started as SP): {args.seeds} seed(s) vmapped, "
          f"{cfg.num_updates} updates, lr {cfg.learning_rate:g}, {len(fit_labels)} FA-training "
          f"samples (+{0 if val is None else len(val[1])} validation), {num_actions} actions")
    keys = jax.random.split(jax.random.PRNGKey(args.seed + 1), args.seeds)
    params, hist = training.train_chunked(
        spec, qf, cfg, keys, samples, out=out, name="fmp2", task=TASK,
        init_params=task.fmp2_init_near_sp(qf, obs0),
        validation=None if val is None else task.make_samples(*val), resume=args.resume,
        driver=training.DriverConfig(chunk_updates=args.chunk_updates))
    tail = max(1, cfg.num_updates // 10)
    train_stats = {"final_loss": hist["loss"][:, -tail:].mean(1).tolist(),
                   "final_collect_success": hist["success"][:, -tail:].mean(1).tolist()}
    manifest = artifacts.make_manifest(
        TASK, args.seed, dataclasses.asdict(cfg), started, role="fmp2", num_seeds=args.seeds,
        num_actions=num_actions, source=source, val_fraction=args.val_fraction,
        **({"pi0_sha256": pi0_sha} if pi0_sha else {}), **train_stats)
    files = {"fmp2.msgpack": artifacts.save_checkpoint(out / "fmp2.msgpack", params, manifest)}
    if source["kind"] == "digits":
        files["pi0.msgpack"] = artifacts.file_sha256(out / "pi0.msgpack")
    for name in ("curves.csv", "curves.png"):
        files[name] = artifacts.file_sha256(out / name)
    artifacts.atomic_write_json(out / "manifest.json", manifest | {"files": files})
    print(f"wrote {artifacts.public_path(out)}/fmp2.msgpack, curves.csv, curves.png and "
          f"manifest.json in {time.time() - started:.1f} s")


def _load_run(ckpt: Path, test_logits_path: str | None):
    """Test samples, FMP-2 params [S, ...] and the run manifest from a checkpoint folder."""
    manifest = run_folder.read_run_manifest(ckpt, TASK, ("num_actions", "num_seeds", "source"))
    try:
        num_actions, num_seeds = int(manifest["num_actions"]), int(manifest["num_seeds"])
        kind = manifest["source"]["kind"]
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"--checkpoints {ckpt}: manifest.json is malformed ({exc!r}); "
                        f"rebuild with `{run_folder.rebuild_command(TASK, ckpt)}`")
    if kind == "logits":
        if not test_logits_path:
            raise UserError(f"--checkpoints {ckpt} was trained from logits files: "
                            "pass --test-logits FILE.npz")
        logits, labels = data.load_logits_file(test_logits_path, "--test-logits")
        check_classes("--test-logits", test_logits_path, logits.shape[1])
        split = str(test_logits_path)
    else:
        if test_logits_path:
            raise UserError(f"--test-logits given, but --checkpoints {ckpt} was trained on the "
                            "bundled digits: drop --test-logits or pass a logits-trained folder")
        splits = data.load_digits_splits()
        template = run_folder.param_template(
            lambda: pi0.DigitsCNN().init(jax.random.PRNGKey(0), splits["test"][0][:1])["params"])
        params0, _ = run_folder.load_run_checkpoint(ckpt / "pi0.msgpack", template, TASK)
        logits, labels = pi0.pi0_logits(params0, splits["test"][0]), splits["test"][1]
        split = "digits/test"
    if logits.shape[1] != num_actions:
        raise UserError(f"--test-logits has {logits.shape[1]} classes but the checkpoint was "
                        f"trained with {num_actions}: use the same model's logits")
    obs0 = jax.tree_util.tree_map(lambda x: x[0], task.make_samples(logits[:1], labels[:1])["obs"])
    qf = task.fmp2(num_actions)
    template = run_folder.param_template(jax.vmap(lambda k: qf.init(k, obs0)),
                                         jax.random.split(jax.random.PRNGKey(0), num_seeds))
    params, head = run_folder.load_run_checkpoint(ckpt / "fmp2.msgpack", template, TASK)
    if kind != "logits":
        run_folder.check_pi0_match(head, ckpt / "pi0.msgpack", ckpt / "fmp2.msgpack", TASK)
    return (logits, labels), params, manifest, split


def _rollouts_in_batches(spec, methods, logits, labels, key, batch: int) -> dict:
    """``evaluation.run_methods`` (its two-stage strategy) over test batches of
    ``batch`` samples, joined along N.

    Bounds memory: only one batch's samples (softmax features, pass table) exist at a time.
    Batch i uses ``fold_in(key, i)``; the last batch is padded to the same size (one compile)
    and its padding dropped.
    """
    n, parts = len(labels), []
    for i, lo in enumerate(range(0, n, batch)):
        idx = np.arange(lo, lo + batch) % n
        samples = task.make_samples(logits[idx], labels[idx])
        r = evaluation.run_methods(spec, methods, samples, jax.random.fold_in(key, i),
                                   strategy="two_stage", key_names=ORDER)
        keep = min(batch, n - lo)
        parts.append(jax.tree_util.tree_map(lambda x: x[:, :keep], r))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=1), *parts)


def _pi0_topk(logits: np.ndarray, labels: np.ndarray, k: int, batch: int) -> dict:
    """pi0's top-1 and top-k accuracy of the test file, in batches (no [N, C] argsort)."""
    top1 = hits = 0
    for lo in range(0, len(labels), batch):
        x, y = logits[lo:lo + batch], labels[lo:lo + batch]
        top = np.argpartition(-x, k - 1, axis=1)[:, :k]
        hits += int((top == y[:, None]).any(1).sum())
        top1 += int((x.argmax(1) == y).sum())
    return {"top1": top1 / len(labels), f"top{k}": hits / len(labels)}


def evaluate(args: argparse.Namespace) -> None:
    started = time.time()
    if args.eval_seeds < 1:
        raise UserError(f"--eval-seeds {args.eval_seeds}: must be >= 1")
    if args.eval_batch < 1:
        raise UserError(f"--eval-batch {args.eval_batch}: must be >= 1")
    ckpt = Path(args.checkpoints)
    (logits, labels), fmp2_params, train_manifest, split = _load_run(ckpt, args.test_logits)
    num_actions = logits.shape[1]
    spec = task.episode_spec(num_actions)
    methods = {
        **evaluation.baseline_methods(args.eval_seeds),
        "FMP-1": evaluation.Method(policies.greedy_policy(task.fmp1(num_actions)), {}, False, 1),
        "FMP-2": evaluation.head_method(task.fmp2(num_actions), fmp2_params),
    }
    key_roll, key_boot = jax.random.split(jax.random.PRNGKey(args.seed))
    batch = min(args.eval_batch, len(labels))
    rollouts = _rollouts_in_batches(spec, methods, logits, labels, key_roll, batch)
    summaries = evaluation.summarize_methods(rollouts, key_boot)
    # one correct label per sample: RE's analytic pass rate is the same for every sample
    summaries["RE"]["tsr_analytic"] = float(
        metrics.re_pass_probability(np.ones(1), num_actions, spec.max_trials).mean())
    pi0_stats = _pi0_topk(logits, labels, spec.max_trials, batch)
    manifest = artifacts.make_manifest(TASK, args.seed, {"eval_seeds": args.eval_seeds},
                                       started, checkpoints=str(ckpt),
                                       trained_with=train_manifest)
    results = report.results_document(TASK, split, len(labels), spec, summaries, ORDER,
                                          manifest, pi0=pi0_stats)
    print(f"Sequential classification, {split}: {len(labels)} samples, {num_actions} actions, "
          f"T={spec.max_trials}; pi0 top-1 {pi0_stats['top1']:.4f}, "
          f"top-{spec.max_trials} {pi0_stats[f'top{spec.max_trials}']:.4f}")
    print(report.format_table(summaries, ORDER, paper=PAPER_TABLE_I))
    print(f"RE analytic tsr (1 - C(A-1,T)/C(A,T)): {100 * summaries['RE']['tsr_analytic']:.2f}%")
    out = Path(args.out)
    artifacts.atomic_write_json(out / "results.json", results)
    print(f"wrote {out / 'results.json'}")
