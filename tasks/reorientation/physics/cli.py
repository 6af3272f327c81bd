"""``python -m tasks.reorientation.execute``: execute stored reorientation plans in MuJoCo.

    python -m tasks.reorientation.execute [--tables DIR] --split test [--sample N] [--seed S]
        [--workers W] [--json PATH] [--render PATH] [--outcomes DIR]
        [--settings default|legacy] [--friction MU] [--grip-force N] [--sweep-friction 0.3,0.5,0.7,1.0 --sweep-force 10,20,40,60 --sweep-sample N]

Every stored passing plan of the split (or ``--sample N`` of them drawn with ``--seed``) is
replayed in MuJoCo (`run` has the outcome rules, `scene` the model and every stated constant)
and classified: success (the object ends within 2 cm and 15 degrees of the target, was never
dropped, touched nothing it should not) or one reason. ``--json`` writes the report (plans,
succeeded, agreement, reasons, per object, grasp closure, per-plan outcomes; timings apart
under ``timing``), ``--outcomes DIR`` ships the outcomes beside a manifest for
``--labels physics`` (resumable: an interrupted run picks up from the last finished chunk
of 64 plans in ``DIR/.<split>.progress.jsonl``, which stays as the per-plan record, so the same
command after a finished run executes nothing and reports again), ``--render PATH`` draws a frame strip of one success and one failure.
Needs the ``[sim]`` extra (mujoco); the outcomes do not depend on ``--workers``.

Every flag and path is checked before a plan runs (`check_args`; the plan-count bounds once the
tables are read): one line, exit 2. ``--outcomes`` is written by one run at a time (a lock, as
``train.py --out``); any output inside the shipped ``data/`` needs ``--force``. Ctrl-C and SIGTERM
stop and reap the workers and say what was kept (exit 130 / 143); a full disk is exit 3
(`tasks.commands.tool`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import platform
import sys
import time

import numpy as np

from fapl_jax.errors import UserError
from tasks.commands import checks as cc
from tasks.commands.tool import add_tool_flags, checkout_relative, command_line, run_tool
from tasks.reorientation.selfassess.seeds import SPLIT_ID
from tasks.reorientation.selfassess.tables import SHIPPED

PROG = "python -m tasks.reorientation.execute"
PIP = "pip install -e '.[sim]'"
PRESET_NAMES = ("default", "legacy")   # `physics.scene.PRESETS` (named here: scene imports the compiled checker)
PATH_FLAGS = ("--tables", "--objects", "--json", "--outcomes", "--render")
FRICTION_MAX, GRIP_FORCE_MAX = 5.0, 1000.0     # stated bounds of --friction and --grip-force (N)
GL_BACKENDS = ("egl", "osmesa", "glfw")        # the values of MUJOCO_GL that MuJoCo accepts


def _floats(text: str, flag: str, high: float) -> list[float]:
    """Comma-separated numbers, each finite in (0, high]."""
    try:
        v = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise UserError(f"{flag} {text!r}: expected comma-separated numbers, e.g. 0.3,0.5,1.0") from None
    if not v or not all(np.isfinite(x) and 0 < x <= high for x in v):
        raise UserError(f"{flag} {text!r}: expected finite numbers in (0, {high:g}]")
    return v


def _versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version()}
    for p in ("mujoco", "numpy", "trimesh", "manifold3d", "scipy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def _strip(o: dict) -> dict:
    """A per-plan outcome without its timing (the deterministic part)."""
    return {k: v for k, v in o.items() if k != "cpu_seconds"}


def parse(argv):
    p = cc.OneLineParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--tables", default=SHIPPED, help="folder with manifest.json, <split>.npz, <split>.plans.npz")
    p.add_argument("--split", choices=sorted(SPLIT_ID), default="test")
    p.add_argument("--sample", type=int, default=None, help="execute N plans drawn at random (default: all; at most the split's plans)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --sample draw")
    p.add_argument("--workers", type=int, default=1, help="processes, at most the CPUs and the plans (outcomes do not depend on it)")
    p.add_argument("--objects", default=None, help="the --objects folder the tables were generated with")
    p.add_argument("--allow-other-geometry", action="store_true",
                   help="only warn when the tables were made on another object set / arm model than this checkout's")
    p.add_argument("--settings", choices=PRESET_NAMES, default="default",
                   help="physics preset (`physics.scene.PRESETS`): legacy = the settings of the v3.0 outcomes "
                        "(no sleeping, every motion simulated); --friction / --grip-force override it")
    p.add_argument("--friction", type=float, default=None,
                   help=f"sliding friction of every contact, in (0, {FRICTION_MAX:g}] (default 0.8)")
    p.add_argument("--grip-force", type=float, default=None,
                   help=f"force limit of each finger (N, in (0, {GRIP_FORCE_MAX:g}], default 40)")
    p.add_argument("--json", default=None, help="write the report here")
    p.add_argument("--outcomes", default=None, help="folder: write <split>.outcomes.npz + manifest.json (for --labels physics)")
    p.add_argument("--render", default=None, help="PNG frame strip of one success and one failure among the executed "
                   "plans (needs an OpenGL backend: MUJOCO_GL=egl on a GPU, MUJOCO_GL=osmesa on a CPU)")
    p.add_argument("--sweep-friction", default=None, help="comma-separated frictions for a sweep grid")
    p.add_argument("--sweep-force", default=None, help="comma-separated grip forces (N) for a sweep grid")
    p.add_argument("--sweep-sample", type=int, default=40, help="plans (drawn with --seed) the sweep runs per grid point")
    add_tool_flags(p, writes="--outcomes, --json or --render")
    cc.show_defaults(p)
    return p.parse_args(argv)


def check_args(a) -> dict:
    """Every flag and path before any plan runs (one-line UserError): the settings' keyword
    arguments and the sweep grid (None without one)."""
    cc.seed("--seed", a.seed)
    cc.at_least("--sample", a.sample, 1)
    cc.at_least("--sweep-sample", a.sweep_sample, 1)
    cc.workers("--workers", a.workers)
    kw = {}
    if a.friction is not None:
        kw["friction"] = _floats(a.friction, "--friction", FRICTION_MAX)[0]
    if a.grip_force is not None:
        kw["grip_force"] = _floats(a.grip_force, "--grip-force", GRIP_FORCE_MAX)[0]
    cc.together(a, "--sweep-friction", "--sweep-force")
    grid = None
    if a.sweep_friction is not None:
        grid = (_floats(a.sweep_friction, "--sweep-friction", FRICTION_MAX),
                _floats(a.sweep_force, "--sweep-force", GRIP_FORCE_MAX))
    cc.input_dir("--tables", a.tables, ("manifest.json",), "pass a folder written by python -m tasks.reorientation.generate")
    cc.input_dir("--objects", a.objects, (), "pass the folder of .obj/.stl meshes the tables were made with")
    from ..selfassess.mesh_input import check_object_dir
    check_object_dir("--objects", a.objects)
    if a.json:
        cc.output_file("--json", a.json, a.force)
    if a.render:
        cc.output_file("--render", a.render, a.force, suffixes=(".png",))
    if a.outcomes:
        cc.output_dir("--outcomes", a.outcomes, a.force)
    _check_mujoco(a.render)
    return {"settings": kw, "grid": grid}


def _check_mujoco(render: str | None) -> None:
    """MuJoCo importable under this MUJOCO_GL, and with --render able to draw here."""
    gl = os.environ.get("MUJOCO_GL")
    if gl is not None and gl.lower() not in GL_BACKENDS:
        raise UserError(f"MUJOCO_GL={gl}: not one of {', '.join(GL_BACKENDS)}; unset it, or set "
                        "MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU) for --render")
    try:
        import mujoco
    except ImportError:
        raise UserError(f"mujoco is not installed (needed to execute plans): {PIP}") from None
    from .batch import warnings_to_stderr
    warnings_to_stderr()      # this process renders and may execute too
    if render:
        import warnings
        try:
            with warnings.catch_warnings():   # GLFW warns before it fails
                warnings.simplefilter("ignore")
                model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
                with mujoco.Renderer(model, 8, 8) as r:
                    r.update_scene(mujoco.MjData(model))
                    r.render()
        except Exception as e:  # noqa: BLE001 -- each GL backend fails its own way
            why = (str(e).strip().split(", this")[0].splitlines() or [type(e).__name__])[0][:100]
            raise UserError(f"--render {render}: MuJoCo cannot draw here (MUJOCO_GL={gl or 'unset'}: {why}); "
                            "set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU), or leave out --render") from None


def _check_counts(a, n_plans: int, n_chosen: int) -> None:
    """The flags bounded by the split's plans."""
    what = f"the {n_plans} plans of the {a.split} split"
    cc.at_most("--sample", a.sample, n_plans, what)
    if a.sweep_friction is not None:
        cc.at_most("--sweep-sample", a.sweep_sample, n_plans, what)
    cc.workers("--workers", a.workers, n_chosen, "plans")


def run(a, argv, checked: dict) -> dict:
    from tasks.commands import progress, run_lock

    from . import batch
    from . import scene as sc
    kw, grid = checked["settings"], checked["grid"]
    st = dataclasses.replace(sc.PRESETS[a.settings], **kw)
    inp = batch.load_inputs(a.tables, a.split, a.objects, a.allow_other_geometry)
    for w in inp["geometry_warnings"]:
        print(f"warning: --tables {a.tables}: made on other geometry ({w}); executing anyway "
              f"(--allow-other-geometry)", file=sys.stderr)
    names = [o.name for o in inp["objects"]]
    n_plans = len(inp["plans"]["plan_index"])
    chosen = batch.choose(n_plans, a.sample, a.seed)
    _check_counts(a, n_plans, len(chosen))
    t0, c0 = time.time(), time.process_time()
    if a.outcomes:  # the long case (a whole split): resumable chunk by chunk, one writer
        header = {"split": a.split, "tables_sha256": inp["sha256"], "settings": st.to_dict(),
                  "plans": hashlib.sha256(chosen.astype(np.int64).tobytes()).hexdigest()}
        with run_lock.hold(a.outcomes, "--outcomes", a.outcomes) as lock:
            try:
                with progress.bar(len(chosen), f"executing {a.split} plans", unit="plan") as bar:
                    bar.update(len(batch.read_progress(_progress_path(a), header, chosen)))
                    outcomes = batch.execute_resumable(inp, chosen, st, a.workers, _progress_path(a), header,
                                                       log=lambda m: bar.write(m, file=sys.stderr),
                                                       on_done=lambda: bar.update(1))
                rep = _report(a, argv, inp, st, names, chosen, outcomes, t0, c0, grid, kw)
                _ship(a, inp, chosen, outcomes, rep)
            finally:
                run_lock.release_file(lock)
    else:
        with progress.bar(len(chosen), f"executing {a.split} plans", unit="plan") as bar:
            outcomes = batch.execute_plans(inp, chosen, st, a.workers, on_done=lambda: bar.update(1))
        rep = _report(a, argv, inp, st, names, chosen, outcomes, t0, c0, grid, kw)
    if a.render:
        from .render import render_pair
        rep["render"] = render_pair(inp, chosen, outcomes, st, a.render)
        rep["render"]["path"] = checkout_relative(a.render)
    return rep


def _report(a, argv, inp, st, names, chosen, outcomes, t0, c0, grid, kw) -> dict:
    """The JSON report of the executed plans (and of the sweep grid, run here)."""
    from . import batch
    wall = time.time() - t0
    rep = {"command": command_line(PROG, argv, PATH_FLAGS), "tables": checkout_relative(a.tables), "split": a.split,
           "sample": a.sample, "seed": a.seed, "plans_total": int(len(inp["plans"]["plan_index"])),
           "sha256": inp["sha256"], "object_set_hash": inp["object_set_hash"],
           "arm_model_sha256": inp["arm_model_sha256"], "geometry_warnings": inp["geometry_warnings"],
           "settings": st.to_dict(),
           "tolerance": {"pos_m": 0.02, "rot_deg": 15.0, "slip_m": 0.01, "slip_deg": 10.0, "contact_force_n": 1.0}}
    rep.update(batch.summarize(outcomes, names))
    timing = {"wall_seconds": round(wall, 1), "workers": a.workers,
              "cpu_seconds_executions": rep.pop("cpu_seconds_total"),
              "executions_per_cpu_second": rep.pop("executions_per_cpu_second"),
              "main_process_cpu_seconds": round(time.process_time() - c0, 1)}
    if grid is not None:
        from tasks.commands import progress
        sweep_plans = batch.choose(len(inp["plans"]["plan_index"]), a.sweep_sample, a.seed)
        rows = []
        bar = progress.bar(len(grid[0]) * len(grid[1]) * len(sweep_plans), "sweep", unit="plan")
        with bar, batch.runner(a.workers) as pool:
            for mu in grid[0]:
                for f in grid[1]:
                    settings = dataclasses.replace(st, friction=mu, grip_force=f)
                    o = batch.execute_plans(inp, sweep_plans, settings, a.workers, pool, lambda: bar.update(1))
                    s = batch.summarize(o, names)
                    rows.append({"friction": mu, "grip_force_n": f, "plans": s["plans"], "succeeded": s["succeeded"],
                                 "agreement": s["agreement"], "reasons": s["reasons"]})
        rep["sweep"] = {"plans": [int(p) for p in sweep_plans], "grid": rows}
        timing["wall_seconds_with_sweep"] = round(time.time() - t0, 1)
    rep["outcomes"] = [_strip(o) for o in outcomes]
    rep["timing"] = timing
    rep["versions"] = _versions()
    return rep


def _progress_path(a) -> str:
    return os.path.join(a.outcomes, f".{a.split}.progress.jsonl")


def _ship(a, inp, chosen, outcomes, rep) -> None:
    """Write ``<split>.outcomes.npz`` and merge its entry into ``manifest.json`` (both atomic)."""
    import json

    from . import batch
    from .run import REASONS
    path = os.path.join(a.outcomes, f"{a.split}.outcomes.npz")
    batch.write_outcomes(path, batch.outcome_arrays(inp, chosen, outcomes))
    mpath = os.path.join(a.outcomes, "manifest.json")
    man = {"schema": batch.OUTCOMES_SCHEMA, "splits": {}}
    if os.path.isfile(mpath):
        try:
            with open(mpath) as f:
                old = json.load(f)
            if old.get("schema") == batch.OUTCOMES_SCHEMA and isinstance(old.get("splits"), dict):
                man = old
        except (OSError, ValueError, AttributeError):
            pass
    man["reasons"] = list(REASONS)
    man["splits"][a.split] = {
        "file": os.path.basename(path), "sha256": batch.sha256(path), "command": rep["command"],
        "seed": a.seed, "sample": a.sample, "plans_total": rep["plans_total"], "plans_executed": rep["plans"],
        "succeeded": rep["succeeded"], "agreement": rep["agreement"], "reasons": rep["reasons"],
        "tables_sha256": inp["sha256"], "object_set_hash": inp["object_set_hash"],
        "arm_model_sha256": inp["arm_model_sha256"], "geometry_warnings": inp["geometry_warnings"], "settings": rep["settings"],
        "tolerance": rep["tolerance"], "versions": rep["versions"], "wall_seconds": rep["timing"]["wall_seconds"],
        "workers": a.workers, "cpu_seconds_executions": rep["timing"]["cpu_seconds_executions"],
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    batch.write_json(mpath, man)


def _kept(a) -> str:
    """What an interrupted or failed run left, and how to go on."""
    if a.outcomes and os.path.isfile(_progress_path(a)):
        return (f"the plans executed so far are kept in {_progress_path(a)}: rerun the same command "
                "to continue from them")
    if a.outcomes:
        return f"nothing was written to --outcomes {a.outcomes}"
    return "nothing was kept (pass --outcomes DIR to make a run resumable)"


def _body(a, argv) -> int:
    import json

    from . import batch
    checked = check_args(a)
    rep = run(a, argv, checked)
    if a.json:
        batch.write_json(a.json, rep)
    short = {k: rep[k] for k in ("plans", "succeeded", "agreement", "reasons")}
    short["executions_per_cpu_second"] = rep["timing"]["executions_per_cpu_second"]
    if "sweep" in rep:
        short["sweep"] = [(r["friction"], r["grip_force_n"], r["succeeded"], r["plans"]) for r in rep["sweep"]["grid"]]
    print(json.dumps(short))
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = parse(argv)
    return run_tool(PROG, lambda: _body(a, argv), kept=lambda: _kept(a),
                    disk_hint=lambda: "free disk space where --outcomes / --json live, or write them elsewhere",
                    debug=a.debug)


if __name__ == "__main__":
    sys.exit(main())
