"""The arm's collision model against the official UR5 meshes (``../shared/reference/ur5``): it
encloses every link, it is what `fit_arm` derives from them, its self pairs follow ur5.srdf, and
verify's mesh scene places the meshes where the capsules are."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from tasks.reorientation.selfassess import arm_reference as ar
from tasks.reorientation.selfassess import robot as rb
from tasks.reorientation.selfassess.kinematics import fk_frames
from tasks.reorientation.selfassess.tables import TableError, check_geometry

ROOT = Path(__file__).resolve().parents[2]
REF = os.environ.get("FAPL_UR5_REFERENCE", str(ROOT.parent / "shared" / "reference" / "ur5"))
needs_ref = pytest.mark.skipif(not os.path.isfile(os.path.join(REF, "wrist2.stl")),
                               reason=f"UR5 reference meshes not at {REF} (set FAPL_UR5_REFERENCE)")


def _caps(body: int) -> list:
    return [(rb._P0[k], rb._P1[k], rb.LINK_RADII[k]) for k in range(rb.NUM_LINKS) if rb.LINK_BODY[k] == body]


@needs_ref
def test_model_encloses_every_link_mesh_and_reports_its_inflation():
    enc = ar.enclosure(REF, json.load(open(rb.ARM_MODEL))["capsules"], samples=20000, seed=1)
    print("\nlink        protrusion    inflation mean / max   volume ratio")
    for link, e in enc.items():
        print(f"{link:10s}  {e['max_protrusion_m'] * 1e3:+8.3f} mm  {e['mean_inflation_m'] * 1e3:6.1f} / "
              f"{e['max_inflation_m'] * 1e3:5.1f} mm   x{e['volume_ratio']:.2f}")
        assert e["max_protrusion_m"] <= 0.0, link          # every vertex and surface sample inside
        assert e["faces_in_one_capsule"], link             # the proof: each triangle in one convex capsule
    moving = [e for k, e in enc.items() if k != "base"]
    assert max(e["volume_ratio"] for e in moving) < 2.5     # keep it tight where it moves


@needs_ref
def test_shipped_model_is_what_fit_arm_derives_from_the_reference():
    doc = json.load(open(rb.ARM_MODEL))
    assert doc["reference_sha256"] == ar.reference_hashes(REF)
    fresh = ar.fit_model(REF)
    assert [c["name"] for c in fresh] == list(rb.LINK_NAMES)
    for a, b in zip(fresh, doc["capsules"]):
        np.testing.assert_allclose(a["p0"], b["p0"], atol=1e-12)
        np.testing.assert_allclose(a["p1"], b["p1"], atol=1e-12)
        assert a["radius"] == pytest.approx(b["radius"], abs=1e-12) and a["body"] == b["body"]


@needs_ref
def test_urdf_chain_matches_the_dh_kinematics_and_tool0_is_the_flange():
    origins = ar.read_joint_origins(REF)
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, (50, 6))
    for qi in q:
        U = ar.urdf_link_frames(qi, origins)
        flange = U[6] @ ar._rpy((0, 0, 0), (0, -np.pi / 2, -np.pi / 2)) @ ar._rpy((0, 0, 0), (np.pi / 2, 0, np.pi / 2))
        np.testing.assert_allclose(flange, fk_frames(qi)[6], atol=1e-9)
    assert len(ar.mesh_in_dh(REF, ar.ELBOW_OFFSETS[0])) == 7       # raises if the transforms vary with q


@needs_ref
def test_mesh_scene_puts_every_mesh_vertex_inside_the_world_capsules():
    import trimesh

    from tasks.reorientation.selfassess.verify import MeshScene

    scene = MeshScene(REF)
    q = np.random.default_rng(4).uniform(-np.pi, np.pi, (5, 6))
    F = fk_frames(q)
    p0, p1 = rb.link_segments(F)
    for n in range(len(q)):
        for name, b, T in zip(scene.mesh_names, scene.mesh_body, scene.mesh_T):
            f = ar.LINK_FILES[b]
            V = trimesh.transform_points(trimesh.load(os.path.join(REF, f), force="mesh").vertices, F[n, b] @ T)
            ks = np.flatnonzero(rb.LINK_BODY == b)
            ex = np.min(np.stack([ar.point_capsule_excess(V, p0[n, k], p1[n, k], rb.LINK_RADII[k]) for k in ks], 1), 1)
            assert ex.max() < 0, name


@needs_ref
def test_mesh_scene_contacts_known_answers():
    from tasks.reorientation.selfassess import workcell as wc
    from tasks.reorientation.selfassess.verify import MeshScene

    scene = MeshScene(REF)
    scene.place_robot(fk_frames(wc.HOME))
    assert scene.robot_contacts() == []
    q = np.array([0.0, -0.1, 2.2, 0.6, -np.pi / 2, 0.0])        # the arm folded down through the table top
    scene.place_robot(fk_frames(q))
    assert any(b == "table" for _, b, _ in scene.robot_contacts())


def test_self_pairs_follow_the_srdf_and_leave_out_only_structural_contacts():
    enabled = {(a, b) for a, b in rb.SRDF_ENABLED}
    want = {(i, j) for i in range(rb.NUM_LINKS) for j in range(rb.NUM_LINKS) if (rb.LINK_OF[i], rb.LINK_OF[j]) in enabled}
    left_out = want - set(rb.SELF_LINK_PAIRS)
    assert {(rb.LINK_NAMES[i], rb.LINK_NAMES[j]) for i, j in left_out} == set(rb.STRUCTURAL)
    assert set(rb.SELF_LINK_PAIRS) <= want
    # a left-out pair touches in most random configurations: checking it would reject most of the space
    q = np.random.default_rng(5).uniform(-np.pi, np.pi, (4000, 6))
    p0, p1 = rb.link_segments(fk_frames(q))
    for i, j in left_out:
        d = np.sqrt(rb.seg_seg_dist2(p0[:, i], p1[:, i], p0[:, j], p1[:, j])) - rb.LINK_RADII[i] - rb.LINK_RADII[j]
        assert (d < 0).mean() > 0.5


def test_model_file_problems_are_one_line_errors(tmp_path):
    bad = tmp_path / "arm.json"
    bad.write_text('{"capsules": [{"p0": [0, 0], "p1": [0, 0, 1], "radius": 0.1, "body": 1}]}')
    with pytest.raises(RuntimeError, match=r"arm\.json: unreadable arm model .*fit_arm"):
        rb._load_capsules(str(bad))


def test_geometry_mismatch_is_refused_naming_both_hashes():
    manifest = {"object_set_hash": "a" * 64, "parameters": {"arm_model_sha256": "b" * 64}}
    with pytest.raises(TableError, match=r"object-set hash aaaaaaaaaaaa in the tables, cccccccccccc from the meshes"):
        check_geometry(manifest, "t", "c" * 64)
    with pytest.raises(TableError, match=r"arm-model hash bbbbbbbbbbbb .*--allow-other-geometry"):
        check_geometry(manifest, "t", "a" * 64, "d" * 64)
    assert check_geometry(manifest, "t", "a" * 64, "b" * 64) == []
    assert len(check_geometry(manifest, "t", "c" * 64, "d" * 64, allow=True)) == 2
