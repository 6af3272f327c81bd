"""train/evaluate commands for object reorientation (paper Table III)."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from fapl_jax import artifacts, evaluation, metrics, policies, training
from fapl_jax.episode import Policy
from fapl_jax.errors import UserError
from fapl_jax.curves import CurveLog
from tasks.commands import report, run_folder
from tasks.commands.progress import host_progress
from tasks.reorientation import learning, sp_sim, task
from tasks.reorientation.physics import labels as physics

LABELS = ("kinematic", "physics")

TASK = "reorientation"
SHIPPED = learning.REPO / "data" / "reorientation" / "checkpoints"
PAPER_TABLE_III = {"RE": (77.50, 3.07, 2.18), "LPRE": (79.33, 3.48, 1.90),
                   "SP": (81.64, 3.25, 2.05), "FMP-1": (86.96, 3.91, 1.77),
                   "FMP-2": (89.37, 4.55, 1.61)}
ORDER = ["RE", "LPRE", "SP", "SP-sim", "FMP-1", "FMP-2", "Oracle"]
QFS = {"fmp1": task.fmp1, "fmp2": task.fmp2}
FIRST_ACTIONS = ("head", "pi0")


def run_arch(manifest: dict) -> dict:
    """A run manifest's head options (``freeze``, ``first_action``), the defaults filled in for
    runs that predate them; a value this code does not build is a one-line error."""
    arch = manifest.get("arch") or {}
    full = {"freeze": "encoder", "first_action": "head", **arch} if isinstance(arch, dict) else {}
    if full.get("freeze") not in task.FREEZE or full.get("first_action") not in FIRST_ACTIONS:
        raise UserError(f"the run manifest's arch {arch!r} is not one this code reads (freeze in "
                        f"{task.FREEZE}, first_action in {FIRST_ACTIONS}): retrain with python train.py "
                        f"--task {TASK}")
    return full


def head_qf(name: str, arch: dict):
    """The Q-function of head ``name`` under ``arch`` (`run_arch`, or a training run's flags):
    the E_o part DQN trains (``freeze``) and who picks a_0 (``first_action``)."""
    qf = QFS[name](arch["freeze"])
    return policies.first_from_prior(qf) if arch["first_action"] == "pi0" else qf


def add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="runs/reorientation", help="checkpoint folder to write")
    p.add_argument("--tables", default=str(learning.TABLES), help="folder with train/test.npz")
    p.add_argument("--num-updates", type=int, default=task.DEFAULT_DQN.num_updates,
                   help="DQN updates per training seed")
    p.add_argument("--pi0-epochs", type=int, default=task.Pi0Config().epochs,
                   help="pi0 training epochs")
    p.add_argument("--weight-decay", type=float, default=task.DEFAULT_DQN.weight_decay,
                   help="DQN coupled weight decay (the paper prints 2^-5; read as 2e-5, the default; "
                        "0.03125 is the other reading)")
    p.add_argument("--retrain-pi0", action="store_true", help="ignore a pi0 already in --out")
    p.add_argument("--max-train-samples", type=int, default=0, help="use the first N (0 = all)")
    p.add_argument("--fa-split", choices=("train", "dqn"), default="dqn",
                   help="the tasks the FMP heads' DQN episodes draw from: generator 4.x's fresh DQN-task "
                        "split (dqn, the paper: a new task for every DQN episode) or the split pi0 was "
                        "cloned on (train, this project's default before generator 4.1)")
    p.add_argument("--freeze", choices=task.FREEZE, default="encoder",
                   help="what DQN keeps fixed of pi0's E_o: all of it, cached once per sample (encoder, "
                        "the default), or the point-cloud extractor NE alone (ne, the paper's Appendix "
                        "A-2; the rest trains from pi0's weights)")
    p.add_argument("--first-action", choices=FIRST_ACTIONS, default="head",
                   help="who picks the first trial: the FA head (head, the default; Arch. 2 feeds E_o(o) at "
                        "t = 0) or pi0 (pi0, Fig. 1's a_0 = pi0(o)), in training and evaluation")
    p.add_argument("--reward", choices=task.REWARDS, default="cost",
                   help="the FA heads' DQN reward: cost (r = min(1, c_ref / cost) on a pass, the default "
                        "reading of the paper's 'same as Xu et al.') or binary (r = 1 on a pass)")
    _add_label_args(p)


def _add_label_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--labels", choices=LABELS, default="kinematic",
                   help="the self-assessment: kinematic (a collision-free plan exists) or "
                        "physics (it exists and executes in MuJoCo; reads --physics)")
    p.add_argument("--physics", default=None,
                   help=f"MuJoCo outcomes folder (default {physics.PHYSICS}; written by "
                        "python -m tasks.reorientation.execute --outcomes)")


def add_evaluate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoints", default=str(SHIPPED), help="folder written by train.py")
    p.add_argument("--tables", default=str(learning.TABLES), help="folder with test.npz")
    p.add_argument("--split", choices=("test", "test2"), default="test",
                   help="the split to evaluate on: test, or generator 4.0's second test split test2 "
                        "(drawn with another seed stream: the spread of Table III across draws)")
    p.add_argument("--out", default="runs/reorientation/eval", help="folder for results.json")
    p.add_argument("--eval-seeds", type=int, default=5, help="evaluation keys for RE and LPRE")
    p.add_argument("--case", type=int, help="test sample to draw (with --plot)")
    p.add_argument("--plot", help="folder for the Fig. 5-style PNG of --case")
    p.add_argument("--allow-table-mismatch", action="store_true",
                   help="only warn when --tables differ from those the checkpoints were "
                        "trained with")
    _add_label_args(p)


def _check_tables(folder: str, splits: tuple[str, ...]) -> dict:
    """--tables holds a manifest and the splits' files; returns the tables' manifest."""
    import json

    from tasks.commands import checks

    fix = "generate them with python -m tasks.reorientation.generate (see its README)"
    checks.input_dir("--tables", folder, ("manifest.json",) +
                         tuple(f"{s}.npz" for s in splits), fix)
    try:
        manifest = json.loads((Path(folder) / "manifest.json").read_text())
        entries = {s: manifest["splits"][s] for s in splits}
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"--tables {folder}: manifest.json has no entry for {exc}; {fix}")
    return entries


def _physics_dir(args) -> str:
    return args.physics or str(learning.REPO / physics.PHYSICS)


def _check_labels(args, splits: tuple[str, ...], physics_alone: bool) -> None:
    """With --labels physics the outcomes of ``splits`` load and match --tables; --physics
    without it is refused unless ``physics_alone`` (evaluate reads it for *executed*)."""
    if args.labels != "physics":
        if args.physics is not None and not physics_alone:
            raise UserError(f"--physics {args.physics} is read only with --labels physics")
        return
    for split in splits:
        physics.load_outcomes(_physics_dir(args), split, args.tables)


def _outcome_shas(args, splits: tuple[str, ...]) -> dict | None:
    """sha256 of the outcome files a --labels physics run read (None for kinematic)."""
    if args.labels != "physics":
        return None
    folder = Path(_physics_dir(args))
    return {s: artifacts.file_sha256(folder / f"{s}.outcomes.npz") for s in splits}


def _labelled(table: dict, args, split: str) -> dict:
    """``table`` under the chosen check: as stored, or "plan exists and executes"."""
    if args.labels != "physics":
        return table
    return physics.apply_physics_labels(table, args.tables, split, _physics_dir(args))


def _train_splits(args: argparse.Namespace) -> tuple[str, ...]:
    """The table splits a training run reads: train (pi0), test, and dqn where the heads train on it."""
    return ("train", "test") + (("dqn",) if args.fa_split == "dqn" else ())


def check_train_args(args: argparse.Namespace) -> None:
    splits = _train_splits(args)
    _check_tables(args.tables, ("train", "test"))
    if "dqn" in splits:
        if not (Path(args.tables) / "dqn.npz").is_file():
            raise UserError(f"--tables {args.tables}: no dqn.npz, the fresh DQN tasks the FMP heads train on "
                            "(--fa-split dqn, the default); generate it with python -m tasks.reorientation.generate "
                            "--split dqn --final-dir THAT_FOLDER, or pass --fa-split train")
        _check_tables(args.tables, ("dqn",))
    _check_labels(args, splits, physics_alone=False)


def check_evaluate_args(args: argparse.Namespace) -> None:
    """--tables present and the ones the checkpoints were trained with; --case in range."""
    import json
    import sys

    from tasks.commands import checks

    split = getattr(args, "split", "test")
    entries = _check_tables(args.tables, (split,))
    _check_labels(args, (split,), physics_alone=True)
    checks.together(args, "--case", "--plot")
    checks.case_index(args.case, int(entries[split].get("num_samples", 0)),
                          f"the {split} tables in {args.tables}")
    try:
        trained = json.loads((Path(args.checkpoints) / "manifest.json").read_text()).get(
            "tables_sha256", {}).get(split)
    except (ValueError, AttributeError):
        trained = None  # a malformed manifest is reported when the run is loaded
    have = entries[split].get("sha256")
    if trained and have != trained:
        msg = (f"--tables {args.tables}: {split}.npz (sha256 {str(have)[:12]}, "
               f"{entries[split].get('num_samples')} samples) is not the table "
               f"--checkpoints {args.checkpoints} was trained with (sha256 {trained[:12]})")
        if not args.allow_table_mismatch:
            raise UserError(msg + "; pass those tables, or --allow-table-mismatch")
        print(f"warning: {msg}; evaluating anyway (--allow-table-mismatch)", file=sys.stderr)


def _subset(table: dict, n: int) -> dict:
    return table if n <= 0 else {k: v[:n] for k, v in table.items()}


def _pi0(out: Path, args, geo, table, c_ref, test_samples_fn, train_sha256: str | None):
    """Train pi0 by BC, or reuse OUT/pi0.msgpack made with the same config and train table
    (its sha256, and under --labels physics the train outcomes' sha256)."""
    path = out / "pi0.msgpack"
    cfg = task.Pi0Config(epochs=args.pi0_epochs)
    want = {"seed": args.seed, "config": dataclasses.asdict(cfg),
            "num_train": int(len(table["index"])), "c_ref": c_ref, "train_sha256": train_sha256}
    if args.labels != "kinematic":  # a pi0 without train_sha256 (before it was recorded) is retrained
        want["labels"] = args.labels
        want["train_outcomes_sha256"] = _outcome_shas(args, ("train",))["train"]
    found = None if args.retrain_pi0 else run_folder.reusable_checkpoint(
        path, run_folder.param_template(lambda: learning.pi0_template(geo)), TASK, want)
    if found is not None:
        return found
    started = time.time()
    print(f"behaviour cloning pi0 on {want['num_train']} samples x 25 candidates, "
          f"{cfg.epochs} epochs")
    with host_progress(cfg.epochs, "pi0 epochs") as tick:
        params, losses = learning.train_pi0(jax.random.PRNGKey(args.seed), geo, table, c_ref,
                                            cfg, tick)
    top1 = learning.pi0_top1_pass(test_samples_fn(params))
    print(f"pi0: final BC loss {losses[-1]:.4f}; held-out (test) top-1 candidate passes "
          f"{100 * top1:.2f}%")
    man = artifacts.make_manifest(TASK, args.seed, dataclasses.asdict(cfg), started,
                                  role="pi0", num_train=want["num_train"], c_ref=c_ref,
                                  labels=args.labels, train_sha256=train_sha256,
                                  train_outcomes_sha256=want.get("train_outcomes_sha256"),
                                  bc_loss=losses.tolist(), test_top1_pass=top1)
    artifacts.save_checkpoint(path, params, man)
    return params, man


def train(args: argparse.Namespace) -> None:
    from tasks.commands.tool import checkout_relative

    started = time.time()
    out = Path(args.out)
    if args.num_updates < 1 or args.seeds < 1 or args.pi0_epochs < 1:
        raise UserError("--num-updates, --seeds and --pi0-epochs must be >= 1")
    if not 0.0 <= args.weight_decay < 1.0:
        raise UserError(f"--weight-decay {args.weight_decay}: must be in [0, 1)")
    table, tmanifest = learning.load_tables(args.tables, "train")
    test, _ = learning.load_tables(args.tables, "test")
    table = _subset(_labelled(table, args, "train"), args.max_train_samples)
    test = _labelled(test, args, "test")
    geo = learning.load_geometry(tmanifest)
    c_ref = task.reference_cost(table["passed"], table["cost"])
    params0, pi0_man = _pi0(out, args, geo, table, c_ref, lambda p: learning.engine_samples(p, geo, test),
                            tmanifest.get("splits", {}).get("train", {}).get("sha256"))
    pi0_sha = artifacts.file_sha256(out / "pi0.msgpack")  # under the run's lock
    fa_table = table
    if args.fa_split == "dqn":
        fa_table = _subset(_labelled(learning.load_tables(args.tables, "dqn")[0], args, "dqn"), args.max_train_samples)
        print(f"FMP heads: DQN episodes on the {len(fa_table['index'])} fresh tasks of the dqn split "
              f"(pi0 cloned on the {len(table['index'])} train samples)")
    arch = {"freeze": args.freeze, "first_action": args.first_action}
    samples = learning.engine_samples(params0, geo, fa_table, args.freeze)
    spec = task.episode_spec(c_ref, args.reward)
    bandwidth, sweep = sp_sim.choose_bandwidth(spec, samples)
    print(f"SP-sim: bandwidth h = {bandwidth} chosen on the {args.fa_split} split (tsr "
          + ", ".join(f"{h}: {100 * v['tsr']:.2f}%" for h, v in sweep.items()) + ")")
    cfg = dataclasses.replace(task.DEFAULT_DQN, num_updates=args.num_updates,
                              weight_decay=args.weight_decay,
                              progress_every=max(1, args.num_updates // 100))
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    files, stats, curve_log = {}, {}, CurveLog(out)  # curves.csv/png of both heads
    for name in QFS:
        qf = head_qf(name, arch)
        init = task.init_from_pi0(name, args.freeze, qf, params0, obs0)
        t0 = time.time()
        print(f"training {name.upper()} by DQN: {args.seeds} seed(s) vmapped, "
              f"{cfg.num_updates} updates")
        keys = jax.random.split(jax.random.PRNGKey(args.seed + 1), args.seeds)
        params, hist = training.train_chunked(
            spec, qf, cfg, keys, samples, out=out, name=name, task=TASK, init_params=init,
            resume=args.resume, log=curve_log, variant={"arch": arch, "reward": args.reward},
            driver=training.DriverConfig(chunk_updates=args.chunk_updates))
        tail = max(1, cfg.num_updates // 10)
        stats[name] = {"wall_time_s": round(time.time() - t0, 1),
                       "final_loss": np.asarray(hist["loss"])[:, -tail:].mean(1).tolist(),
                       "final_collect_success":
                           np.asarray(hist["success"])[:, -tail:].mean(1).tolist()}
        man = artifacts.make_manifest(TASK, args.seed, dataclasses.asdict(cfg), started,
                                      role=name, num_seeds=args.seeds, pi0_sha256=pi0_sha,
                                      arch=arch, reward=args.reward, **stats[name])
        files[f"{name}.msgpack"] = artifacts.save_checkpoint(out / f"{name}.msgpack", params, man)
        print(f"{name}: {stats[name]['wall_time_s']} s")
    files["pi0.msgpack"] = pi0_sha
    manifest = artifacts.make_manifest(
        TASK, args.seed, dataclasses.asdict(cfg), started, num_seeds=args.seeds, c_ref=c_ref,
        num_train=int(len(table["index"])), tables=checkout_relative(args.tables), labels=args.labels,
        fa_split=args.fa_split, num_fa_tasks=int(len(fa_table["index"])), arch=arch, reward=args.reward,
        physics=_outcome_shas(args, _train_splits(args)),
        tables_sha256={s: e.get("sha256") for s, e in tmanifest.get("splits", {}).items()},
        pi0={k: pi0_man.get(k) for k in ("config", "bc_loss", "test_top1_pass", "wall_time_s")},
        sp_sim={"bandwidth": bandwidth, "train_sweep": sweep}, dqn=stats, files=files)
    artifacts.atomic_write_json(out / "manifest.json", manifest)
    print(f"wrote {artifacts.public_path(out)} in {time.time() - started:.1f} s")


def oracle_policy() -> Policy:
    """The ceiling: the cheapest passing candidate first (reads obs["oracle"] = 1/cost)."""
    return Policy(select=lambda params, obs, memory, tried, carry, key:
                  (policies.masked_argmax(obs["oracle"], tried), carry),
                  init_carry=lambda: (), stochastic=False)


def _load_run(ckpt: Path, tables: str, relabel=lambda table: table, split: str = "test"):
    """(``split`` table as stored, engine samples of ``relabel(table)``, FA params, manifest, c_ref)."""
    manifest = run_folder.read_run_manifest(ckpt, TASK, ("c_ref", "num_seeds"))
    arch = run_arch(manifest)  # before any work
    try:
        c_ref, num_seeds = float(manifest["c_ref"]), int(manifest["num_seeds"])
    except (ValueError, TypeError) as exc:
        raise UserError(f"--checkpoints {ckpt}: manifest.json is malformed ({exc!r}); "
                        f"rebuild with `{run_folder.rebuild_command(TASK, ckpt)}`")
    test, tmanifest = learning.load_tables(tables, split)
    geo = learning.load_geometry(tmanifest)
    params0, _ = run_folder.load_run_checkpoint(
        ckpt / "pi0.msgpack", run_folder.param_template(lambda: learning.pi0_template(geo)), TASK)
    samples = learning.engine_samples(params0, geo, relabel(test), arch["freeze"])
    obs0 = jax.tree_util.tree_map(lambda x: x[0], samples["obs"])
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    fa = {}
    for name in QFS:
        template = run_folder.param_template(
            jax.vmap(lambda k, name=name: head_qf(name, arch).init(k, obs0)), keys)
        fa[name], head = run_folder.load_run_checkpoint(ckpt / f"{name}.msgpack", template, TASK)
        run_folder.check_pi0_match(head, ckpt / "pi0.msgpack", ckpt / f"{name}.msgpack", TASK)
    return test, samples, fa, manifest, c_ref


def _executed(args, rollouts: dict, test: dict) -> dict | None:
    """Per method the *executed* column (``physics.executed_column``) under kinematic labels,
    when the test outcomes are there; None under --labels physics (it equals tsr there)."""
    if args.labels == "physics":
        return None
    try:
        outcomes = physics.load_outcomes(_physics_dir(args), getattr(args, "split", "test"), args.tables)
    except UserError as exc:
        if args.physics is not None:
            raise
        print(f"note: no executed column ({exc})")
        return None
    return {name: physics.executed_column(r, test, outcomes) for name, r in rollouts.items()}


def _physics_record(args) -> dict:
    """Which outcomes the executed column or the physics labels came from."""
    folder, split = Path(_physics_dir(args)), getattr(args, "split", "test")
    return {"folder": args.physics or physics.PHYSICS, "split": split,
            f"{split}_outcomes_sha256": artifacts.file_sha256(folder / f"{split}.outcomes.npz")}


def evaluate(args: argparse.Namespace) -> None:
    from tasks.reorientation import analysis

    started = time.time()
    if args.eval_seeds < 1:
        raise UserError(f"--eval-seeds {args.eval_seeds}: must be >= 1")
    ckpt, split = Path(args.checkpoints), getattr(args, "split", "test")
    test, samples, fa, train_manifest, c_ref = _load_run(
        ckpt, args.tables, lambda t: _labelled(t, args, split), split)
    trained_labels = train_manifest.get("labels", "kinematic")
    if trained_labels != args.labels:
        print(f"note: --checkpoints {ckpt} were trained under --labels {trained_labels}; "
              f"evaluating under --labels {args.labels}")
    spec, arch = task.episode_spec(c_ref), run_arch(train_manifest)
    num_seeds = int(jax.tree_util.tree_leaves(fa["fmp1"])[0].shape[0])
    bandwidth = (train_manifest.get("sp_sim") or {}).get("bandwidth")
    if bandwidth is None:
        print(f"note: --checkpoints {ckpt} predate SP-sim (no bandwidth in manifest.json): SP-sim is "
              f"left out; retrain with `python train.py --task {TASK}` to include it")
    methods = {
        **evaluation.baseline_methods(args.eval_seeds),
        "FMP-1": evaluation.head_method(head_qf("fmp1", arch), fa["fmp1"]),
        "FMP-2": evaluation.head_method(head_qf("fmp2", arch), fa["fmp2"]),
        "Oracle": evaluation.Method(oracle_policy(), None, False, 1),
    }
    if bandwidth is not None:
        methods["SP-sim"] = evaluation.Method(sp_sim.sp_sim_policy(), np.float32(bandwidth), False, 1)
    order = [m for m in ORDER if m in methods]
    key_roll, key_boot = jax.random.split(jax.random.PRNGKey(args.seed))
    rollouts = evaluation.run_methods(spec, methods, samples, key_roll, key_names=ORDER)
    summaries = evaluation.summarize_methods(rollouts, key_boot)
    executed = _executed(args, rollouts, test)
    for name, column in (executed or {}).items():
        summaries[name]["executed"] = column
        for seed, value in zip(summaries[name]["seeds"], column["per_seed"]):
            seed["executed"] = value  # paired like tsr in the orderings
    corr = analysis.candidate_correlation(samples)
    claim = analysis.claim_vs_sp(summaries)
    orderings = metrics.paired_claims(summaries, analysis.CLAIMS,
                                      ("tsr", "pc_inv") + (("executed",) if executed else ()))
    n = int(len(test["index"]))
    manifest = artifacts.make_manifest(TASK, args.seed, {"eval_seeds": args.eval_seeds},
                                       started, checkpoints=str(ckpt),
                                       trained_with=train_manifest)
    results = report.results_document(
        TASK, split, n, spec, summaries, order, manifest,
        pi0={"top1_pass": learning.pi0_top1_pass(samples)}, correlation=corr,
        claim_fmp_beat_sp=claim, orderings=orderings, sp_sim_bandwidth=bandwidth, c_ref=c_ref,
        labels=args.labels, trained_labels=trained_labels,
        physics=_physics_record(args) if executed or args.labels == "physics" else None)
    print(f"Object reorientation, {split} split: {n} samples, 25 candidates, T={spec.max_trials}; "
          f"pi0 top-1 passes {100 * results['pi0']['top1_pass']:.2f}%; "
          f"{num_seeds} training seeds")
    print(report.format_table(summaries, order, paper=PAPER_TABLE_III, with_pc=True))
    if executed:
        print(f"executed in MuJoCo (passing choice also succeeds), % of {split} samples: " +
              ", ".join(f"{m} {100 * executed[m]['mean']:.2f}" for m in order))
    print(analysis.format_claim(claim))
    print(report.format_paired_claims(orderings))
    print(analysis.format_correlation(corr))
    out = Path(args.out)
    artifacts.atomic_write_json(out / "results.json", results)
    print(f"wrote {out / 'results.json'}")
    if args.case is not None:  # range and --plot checked before any work (check_evaluate_args)
        from tasks.reorientation import plots

        import json

        names = json.loads((Path(args.tables) / "manifest.json").read_text()).get("object_names")
        heads = {name: head_qf(name, arch) for name in QFS}
        path = plots.plot_case(Path(args.plot), args.case, samples, fa, test, names, heads)
        print(f"wrote {path}")
