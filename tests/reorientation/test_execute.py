"""Physics execution (MuJoCo): the model's kinematics, resting and grasped objects, known-bad
executions, determinism, bad input, and the physics labels. Small scenes, cube plans only."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys

import numpy as np
import pytest
import trimesh

from fapl_jax.errors import UserError

mujoco = pytest.importorskip("mujoco")

from tasks.reorientation.physics import batch, labels, run as R, scene as sc  # noqa: E402
from tasks.reorientation.physics.cli import main  # noqa: E402
from tasks.reorientation.physics.decompose import convex_pieces  # noqa: E402
from tasks.reorientation.selfassess import kinematics as kin  # noqa: E402
from tasks.reorientation.selfassess import workcell as wc  # noqa: E402

TABLES = "data/reorientation/tables"


@pytest.fixture(scope="module")
def inp():
    try:
        return batch.load_inputs(TABLES, "test")
    except UserError as e:
        # tables older than the arm model: the physics behaviour is still tested on their plans
        # (cube plans, far from the obstacles), executed by this checkout's arm
        if "arm-model hash" not in str(e):
            raise
        return batch.load_inputs(TABLES, "test", allow_other_geometry=True)


@pytest.fixture(scope="module")
def cube_plans(inp):
    """Up to 2 stored test plans of the cube (object 0)."""
    P, t = inp["plans"], inp["table"]
    obj = dict(zip(t["index"].tolist(), t["object_id"].tolist()))
    ps = [p for p in range(len(P["plan_index"])) if obj[int(P["plan_index"][p])] == 0][:2]
    assert ps, "no cube plan in the test tables"
    return ps


def cube_sim(st=sc.Settings()):
    m = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    return m, R.Sim(m, convex_pieces(m), st)


def test_mujoco_bodies_are_the_dh_frames():
    m = mujoco.MjModel.from_xml_string(sc.build_xml(None))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, (25, 6)):
        d.qpos[:6] = q
        mujoco.mj_kinematics(m, d)
        F = kin.fk_frames(q)
        for i in range(1, 7):
            b = m.body(f"link{i}").id
            assert np.abs(d.xpos[b] - F[i, :3, 3]).max() < 1e-9
            assert np.abs(d.xmat[b].reshape(3, 3) - F[i, :3, :3]).max() < 1e-9


def test_capsules_follow_robot_link_segments():
    """MuJoCo's capsule geoms sit where robot.link_segments puts them, for another q."""
    from tasks.reorientation.selfassess import robot as rb
    m = mujoco.MjModel.from_xml_string(sc.build_xml(None))
    d = mujoco.MjData(m)
    q = np.array([-0.8, -1.9, 1.1, 0.4, -1.2, 2.0])
    d.qpos[:6] = q
    mujoco.mj_kinematics(m, d)
    p0, p1 = rb.link_segments(kin.fk_frames(q[None]))
    for k, name in enumerate(rb.LINK_NAMES):
        g = m.geom(f"link_{name}").id
        c, R3 = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        half = m.geom_size[g, 1]
        ends = sorted([c - half * R3[:, 2], c + half * R3[:, 2]], key=lambda e: np.linalg.norm(e - p0[0, k]))
        assert np.abs(ends[0] - p0[0, k]).max() < 1e-9 and np.abs(ends[1] - p1[0, k]).max() < 1e-9
        assert m.geom_size[g, 0] == pytest.approx(rb.LINK_RADII[k])


def test_dropped_box_rests_on_the_table():
    mesh, sim = cube_sim()
    W = np.eye(4)
    W[:3, 3] = (-0.5, 0.1, 0.03 + 0.05)                   # 5 cm above its resting height
    sim.reset(wc.HOME, W)
    assert sim.step(int(1.0 / sim.st.timestep), lambda: None) is None
    T = sim.pose(sim.obj)
    assert abs(T[2, 3] - 0.03) < 1e-3                        # half the side above z = 0
    assert np.abs(T[:2, 3] - (-0.5, 0.1)).max() < 1e-3
    assert R.rot_deg(T[:3, :3], np.eye(3)) < 1.0


def _run(inp, p, st=sc.Settings(), **override):
    oid, plan, _ = batch.plan_input(inp, p)
    for k, v in override.items():
        setattr(plan, k, v)
    return R.execute(batch._sim(inp["objects"][oid], st), plan)


def test_grasped_cube_moves_with_the_gripper(inp, cube_plans):
    out = _run(inp, cube_plans[0])
    assert out["reason"] == "success", out
    assert out["max_slip_m"] < 0.005                          # a few mm of its grasp, the whole way
    assert out["target_pos_m"] < 0.02 and out["target_rot_deg"] < 15
    for g in out["grasps"]:                                   # closed on the cube's two faces
        assert g["width_measured_m"] == pytest.approx(0.06, abs=0.002)


def test_weak_grip_drops_the_object(inp, cube_plans):
    out = _run(inp, cube_plans[0], sc.Settings(grip_force=0.3, friction=0.3))
    assert out["reason"] == "dropped_or_slipped", out


def test_placement_off_the_table_edge_fails_at_the_intermediate_placement(inp, cube_plans):
    """Table only under the initial and target placements: released at the candidate spot, the
    cube falls off the edge."""
    _, plan, _ = batch.plan_input(inp, cube_plans[0])
    boxes = []
    for W in (plan.initial, plan.target):                     # 10 x 10 cm tables under the 6 cm cube
        x, y = W[:2, 3]
        assert np.hypot(*(plan.candidate[:2, 3] - (x, y))) > 0.05 + 0.045   # candidate over neither
        boxes.append(((x - 0.05, y - 0.05, -0.05), (x + 0.05, y + 0.05, 0.0)))
    out = _run(inp, cube_plans[0], sc.Settings(table_boxes=tuple(boxes)))
    assert out["reason"] == "tipped_or_slid", out
    assert out["intermediate_pos_m"] > 0.02


def test_unplanned_contact_is_reported(inp, cube_plans):
    """An obstacle box put on the carry path: the carried cube or the gripper hits it."""
    _, plan, _ = batch.plan_input(inp, cube_plans[0])
    q = plan.segments[3][len(plan.segments[3]) // 2] if len(plan.segments[3]) > 2 else plan.segments[3].mean(0)
    F = kin.fk_frames(q[None])[0]
    tcp = F[6, :3, 3] + wc.TCP_OFFSET * F[6, :3, 2]
    block = ((tcp[0] - 0.05, tcp[1] - 0.05, 0.0), (tcp[0] + 0.05, tcp[1] + 0.05, tcp[2] + 0.05))
    out = _run(inp, cube_plans[0], sc.Settings(extra_obstacles=(block,)))
    assert out["reason"] == "unplanned_contact", out
    assert "extra0" in out["event"]["bodies"]


@pytest.mark.parametrize("preset", ["default", "legacy"])
def test_obstacle_on_a_free_motion_is_an_unplanned_contact(inp, cube_plans, preset):
    """A box on the first free motion: the kinematic replay of the default settings hands over
    to the dynamics before the arm reaches it, which report the contact as the legacy run does."""
    _, plan, _ = batch.plan_input(inp, cube_plans[0])
    seg = plan.segments[0]
    q = seg[len(seg) // 2] if len(seg) > 2 else seg.mean(0)
    F = kin.fk_frames(q[None])[0]
    tcp = F[6, :3, 3] + wc.TCP_OFFSET * F[6, :3, 2]
    block = ((tcp[0] - 0.03, tcp[1] - 0.03, tcp[2] - 0.03), (tcp[0] + 0.03, tcp[1] + 0.03, tcp[2] + 0.03))
    st = dataclasses.replace(sc.PRESETS[preset], extra_obstacles=(block,))
    out = _run(inp, cube_plans[0], st)
    assert out["reason"] == "unplanned_contact", out
    assert "extra0" in out["event"]["bodies"] and out["event"]["force_n"] > R.CONTACT_FORCE
    assert not out["grasps"]                                   # during the first motion


def test_default_settings_agree_with_legacy_on_a_cube_plan(inp, cube_plans):
    """Sleeping and the kinematic free motions change the work, not the outcome: same reason, the
    target reached within a millimetre and a tenth of a degree of the legacy run."""
    new, old = _run(inp, cube_plans[0]), _run(inp, cube_plans[0], sc.LEGACY)
    assert new["reason"] == old["reason"] == "success"
    assert abs(new["target_pos_m"] - old["target_pos_m"]) < 1e-3
    assert abs(new["target_rot_deg"] - old["target_rot_deg"]) < 0.1
    assert new["sim_seconds"] == pytest.approx(old["sim_seconds"], abs=0.2)


def test_same_seed_same_outcomes(inp, cube_plans):
    a = batch.execute_plans(inp, np.array(cube_plans), sc.Settings())
    b = batch.execute_plans(inp, np.array(cube_plans), sc.Settings())
    strip = lambda o: [{k: v for k, v in x.items() if k != "cpu_seconds"} for x in o]  # noqa: E731
    assert strip(a) == strip(b)
    assert list(batch.choose(1476, 20, 0)) == list(batch.choose(1476, 20, 0))


def test_interrupted_outcomes_resume_from_the_last_chunk(tmp_path, inp, cube_plans):
    """A progress file cut inside its last line resumes with only the missing plans run, to the
    outcomes of an uninterrupted run; another header is refused with the fix."""
    chosen, st, prog = np.array(cube_plans), sc.Settings(), str(tmp_path / "p.jsonl")
    header = {"split": "test", "plans": chosen.tolist()}
    full = batch.execute_resumable(inp, chosen, st, 1, prog, header, chunk=1, log=lambda m: None)
    lines = open(prog).read().split("\n")
    assert len(lines) == 2 + len(chosen)  # header, one line per plan, the final ""
    with open(prog, "w") as f:  # torn while appending the second plan
        f.write("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    said = []
    again = batch.execute_resumable(inp, chosen, st, 1, prog, header, chunk=1, log=said.append)
    assert said[0].startswith("resuming: 1 of 2") and said[-1] == "executed 2 / 2 plans"
    strip = lambda o: [{k: v for k, v in x.items() if k != "cpu_seconds"} for x in o]  # noqa: E731
    assert strip(again) == strip(json.loads(json.dumps(full)))
    with pytest.raises(UserError, match="other tables, settings or plans; delete"):
        batch.execute_resumable(inp, chosen, st, 1, prog, dict(header, split="train"))


def test_one_pool_over_chunks_gives_the_serial_outcomes(tmp_path, inp, cube_plans):
    """Two worker processes kept across chunks (each reusing its models) give the outcomes of
    one process, in the order of the plans."""
    chosen, st = np.array(cube_plans), sc.Settings()
    header = {"split": "test", "plans": chosen.tolist()}
    serial = batch.execute_plans(inp, chosen, st, workers=1)
    pooled = batch.execute_resumable(inp, chosen, st, 2, str(tmp_path / "p.jsonl"), header, chunk=1,
                                     log=lambda m: None)
    strip = lambda o: [{k: v for k, v in x.items() if k != "cpu_seconds"} for x in o]  # noqa: E731
    assert strip(pooled) == strip(serial)
    assert [o["plan"] for o in pooled] == chosen.tolist()


def test_without_mujoco_one_line_with_the_pip_command(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["--split", "test", "--sample", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pip install -e '.[sim]'" in err


def _copy_tables(tmp_path):
    d = tmp_path / "tables"
    d.mkdir()
    for f in ("manifest.json", "test.npz", "test.plans.npz"):
        shutil.copy(f"{TABLES}/{f}", d / f)
    return d


@pytest.mark.parametrize("break_it, words", [
    ("object_set_hash", "object-set hash"),
    ("arm_model", "arm-model hash"),
    ("table_sha", "sha256 does not match"),
    ("plans_sha", "sha256 does not match"),
])
def test_plans_from_other_geometry_are_refused(tmp_path, capsys, break_it, words):
    from tasks.reorientation.selfassess import robot as rb
    d = _copy_tables(tmp_path)
    man = json.loads((d / "manifest.json").read_text())
    if break_it != "arm_model":      # today's tables may predate the arm model: make them match it
        man["parameters"]["arm_model_sha256"] = rb.ARM_MODEL_SHA256
    if break_it == "object_set_hash":
        man["object_set_hash"] = "0" * 64
    elif break_it == "arm_model":
        man["parameters"]["arm_model_sha256"] = "0" * 64
    elif break_it == "table_sha":
        man["splits"]["test"]["sha256"] = "0" * 64
    else:
        man["splits"]["test"]["plans_sha256"] = "0" * 64
    (d / "manifest.json").write_text(json.dumps(man))
    assert main(["--tables", str(d), "--split", "test", "--sample", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err


def test_physics_labels():
    table = {"index": np.array([5, 9]), "passed": np.zeros((2, 25), bool),
             "cost": np.full((2, 25), np.inf, np.float32), "reason": np.ones((2, 25), np.int8)}
    for r, c in ((0, 3), (0, 4), (1, 0)):
        table["passed"][r, c], table["cost"][r, c], table["reason"][r, c] = True, 10.0, 0
    out = {"plan_index": np.array([5, 5, 9]), "plan_candidate": np.array([3, 4, 0]),
           "executed": np.ones(3, bool), "success": np.array([True, False, True])}
    lab = labels.physics_labels(table, out)
    assert lab.sum() == 2 and lab[0, 3] and not lab[0, 4] and lab[1, 0]
    t2 = labels.relabel(table, lab)
    assert np.isinf(t2["cost"][0, 4]) and t2["reason"][0, 4] == labels.PHYSICS_FAILED
    assert np.array_equal(np.isfinite(t2["cost"]), t2["passed"]) and np.array_equal(t2["reason"] == 0, t2["passed"])
    # executed column: sample 5 chose candidate 4 (kinematic pass, physical failure), 9 chose 0
    assert labels.executed_rate(table, out, np.array([4, 0])) == 0.5
    assert labels.executed_rate(table, out, np.array([3, -1])) == 0.5
    roll = {"passed": np.array([[True, True], [True, False]]), "trials": np.array([[2, 1], [1, 3]]),
            "actions": np.array([[[3, 4, 1], [0, 2, 5]], [[3, 1, 2], [1, 2, 6]]])}
    col = labels.executed_column(roll, table, out)
    assert col["per_seed"] == [0.5, 0.5] and col["mean"] == 0.5
    with pytest.raises(UserError, match="executed 2 of 3"):
        labels.physics_labels(table, dict(out, executed=np.array([True, True, False])))
    with pytest.raises(UserError, match="cover"):
        labels.physics_labels(table, dict(out, plan_candidate=np.array([3, 5, 0])))


def test_shipped_outcomes_and_cli_outcomes_roundtrip(tmp_path, inp, cube_plans):
    """--outcomes writes npz + manifest that load_outcomes accepts for these tables (and refuses
    for a changed table)."""
    st = sc.Settings()
    chosen = np.array(cube_plans[:1])
    outs = batch.execute_plans(inp, chosen, st)
    arr = batch.outcome_arrays(inp, chosen, outs)
    d = tmp_path / "phys"
    batch.write_outcomes(str(d / "test.outcomes.npz"), arr)
    batch.write_json(str(d / "manifest.json"), {"schema": batch.OUTCOMES_SCHEMA, "splits": {"test": {
        "sha256": batch.sha256(str(d / "test.outcomes.npz")), "tables_sha256": inp["sha256"]}}})
    with pytest.raises(UserError, match=r"a partial run \(1 of \d+ plans executed"):
        labels.load_outcomes(str(d), "test", TABLES)   # read back, a partial run is refused
    with pytest.raises(UserError, match="executed 1 of"):
        labels.physics_labels(inp["table"], arr)
    t2 = _copy_tables(tmp_path)
    with open(t2 / "test.npz", "ab") as f:
        f.write(b"x")
    with pytest.raises(UserError, match="another test.npz"):
        labels.load_outcomes(str(d), "test", str(t2))


def test_settings_flag_picks_a_preset_and_the_report_records_it(tmp_path):
    out = tmp_path / "r.json"
    assert main(["--split", "test", "--sample", "1", "--settings", "legacy", "--friction", "0.7",
                 "--json", str(out)]) == 0
    st = json.loads(out.read_text())["settings"]
    assert st == json.loads(json.dumps(dataclasses.replace(sc.LEGACY, friction=0.7).to_dict()))
    assert not st["sleep"] and not st["kinematic_free"]
    from tasks.reorientation.physics.cli import PRESET_NAMES
    assert set(PRESET_NAMES) == set(sc.PRESETS)


def test_rerun_of_a_finished_outcomes_run_executes_nothing(tmp_path, monkeypatch):
    """The progress file stays as the per-plan record: the same command after a finished run reports
    the same outcomes without executing a plan (a rerun must not cost the split's hours again)."""
    out, j1, j2 = tmp_path / "phys", tmp_path / "a.json", tmp_path / "b.json"
    argv = ["--split", "test", "--sample", "2", "--seed", "0", "--outcomes", str(out)]
    assert main(argv + ["--json", str(j1)]) == 0
    npz = (out / "test.outcomes.npz").read_bytes()
    monkeypatch.setattr(batch, "execute_plans", lambda *a, **k: pytest.fail("a finished plan ran again"))
    monkeypatch.setattr(batch, "runner", lambda *a, **k: pytest.fail("a worker pool started again"))
    assert main(argv + ["--json", str(j2)]) == 0
    a, b = json.loads(j1.read_text()), json.loads(j2.read_text())
    assert a["outcomes"] == b["outcomes"] and len(a["outcomes"]) == 2
    assert (out / "test.outcomes.npz").read_bytes() == npz
