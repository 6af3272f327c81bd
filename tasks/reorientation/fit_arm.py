"""Fit the arm's collision capsules around the official UR5 meshes and write them with provenance.

    python -m tasks.reorientation.fit_arm [--reference ../shared/reference/ur5] [--out data/reorientation/arm_capsules.json] [--seed 0]

See `tasks.reorientation.selfassess.arm_reference`; `tasks.reorientation.selfassess.robot` loads the file.
"""

import argparse
import os
import sys
import time

from tasks.reorientation.selfassess import arm_reference as ar
from tasks.reorientation.selfassess.tables import save_json

DEFAULT_OUT = os.path.join("data", "reorientation", "arm_capsules.json")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", default=os.path.join("..", "shared", "reference", "ur5"),
                   help="folder with base.stl ... wrist3.stl, default_kinematics.yaml, ur_macro.xacro, ur5.srdf")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--seed", type=int, default=0, help="seed of the surface samples that measure the inflation")
    a = p.parse_args(argv)
    missing = [f for f in ar.LINK_FILES + ("default_kinematics.yaml", "ur_macro.xacro", "ur5.srdf")
               if not os.path.isfile(os.path.join(a.reference, f))]
    if missing:
        print(f"error: --reference {a.reference!r} lacks {', '.join(missing)}; pass the UR5 reference folder", file=sys.stderr)
        return 2
    t0 = time.time()
    caps = ar.fit_model(a.reference)
    enc = ar.enclosure(a.reference, caps, seed=a.seed)
    bad = [k for k, v in enc.items() if v["max_protrusion_m"] > 0 or not v["faces_in_one_capsule"]]
    if bad:
        print(f"error: the fitted capsules do not enclose {', '.join(bad)}", file=sys.stderr)
        return 1
    doc = {"schema_version": 1,
           "what": "capsules (DH body frames, metres) enclosing the official UR5 collision meshes",
           "source": "ros-industrial universal_robot ur_description (meshes/ur5/collision, ur5.srdf)",
           "reference_sha256": ar.reference_hashes(a.reference),
           "shoulder_offset_m": ar.SHOULDER_OFFSET, "elbow_offsets_m": list(ar.ELBOW_OFFSETS), "pad_m": ar.PAD,
           "command": "python -m tasks.reorientation.fit_arm " + " ".join(argv if argv is not None else sys.argv[1:]),
           "seed": a.seed, "capsules": caps, "enclosure": enc, "seconds": round(time.time() - t0, 1)}
    save_json(a.out, doc)
    for k, v in enc.items():
        print(f"{k:10s} protrusion {v['max_protrusion_m'] * 1e3:+.3f} mm  inflation mean {v['mean_inflation_m'] * 1e3:.1f} mm"
              f" max {v['max_inflation_m'] * 1e3:.1f} mm  volume x{v['volume_ratio']:.2f}")
    print(f"wrote {a.out} ({len(caps)} capsules)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
