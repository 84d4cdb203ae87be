#!/usr/bin/env python3
"""Writes the shipped Jaco 2 model files (robot-model) from the figures collected in tests/data/models/ (copied from the reference folder).

Run once by hand when those figures change (python3 >= 3.11, standard library only):
    python3 robot-model/models/generate.py tests/data/models
The output files are this project's own model files; the product embeds them and never reads
shared/ at run time.
"""
import os
import sys
import tomllib

VARIANTS = {
    "jaco2.toml": ("jaco2_j2n6s300.toml", "6 DoF, curved 60-degree wrist, 3-finger hand", "j2n6s300.xacro",
                   [3.14159265358979, 1.5707963267949, 3.14159265358979, 3.14159265358979, 0.0, 1.5707963267949]),
    "jaco2_7dof.toml": ("jaco2_j2s7s300.toml", "7 DoF, spherical wrist, 3-finger hand", "j2s7s300.xacro",
                        [3.14159265358979, 1.5707963267949] + [3.14159265358979] * 5),
}


def fmt(v):
    return repr(v)


def write(src_path, out_path, title, xacro, horizontal):
    src = tomllib.load(open(src_path, "rb"))
    un, act = src["unmodelled"], src["actuators"]
    name = src["model"]["name"]
    n = src["model"]["dof"]
    hand = src["end_effector"]["parent"]
    out = []
    w = out.append
    w(f"# Kinova Jaco 2, {title} (robot type {name}): the shipped robot model.")
    w("# Written for this project by robot-model/models/generate.py from the public figures collected in")
    w(f"# shared/models/{os.path.basename(src_path)} (kinova-ros kinova_description {xacro} and kinova_inertial.xacro,")
    w("# noetic-devel 924781d3; see that file's [source]).")
    w("# Format: robot-model TOML model, schema_version 1 (documented in robot-model/src/loader.rs).")
    w("# SI units: m, kg, kg*m^2, rad, rad/s, N*m. Values marked ASSUMED are not published figures.")
    w("")
    w("schema_version = 1")
    w(f'name = "{name}"')
    w("gravity = [0.0, 0.0, -9.81]   # m/s^2; assumed standard gravity, base mounted upright (the URDF has none)")
    w('end_effector = "end_effector"')
    w("")
    w("# Links: URDF inertials (solid-cylinder approximations, not CAD). inertia = [ixx, ixy, ixz, iyy, iyz, izz]")
    w("# about the COM in link-frame axes. The wrist and hand tensors were computed upstream with older masses")
    w("# (kept as published; see shared/models/README.md).")
    for l in src["links"]:
        i = l["inertia"]
        w("[[links]]")
        w(f'name = "{l["name"]}"')
        w(f"mass = {fmt(l['mass'])}   # kg")
        w(f"com = {fmt(l['com'])}   # m")
        w(f"inertia = [{fmt(i['ixx'])}, {fmt(i['ixy'])}, {fmt(i['ixz'])}, {fmt(i['iyy'])}, {fmt(i['iyz'])}, {fmt(i['izz'])}]   # kg*m^2")
        w("")
    w("[[links]]")
    w('name = "end_effector"   # massless frame between the fingertips (fingers open)')
    w("")
    w("# Joints. Joint frame = parent link frame * Trans(origin_xyz) * Rz(y) Ry(p) Rx(r); rotation about local +z.")
    w("# viscous_damping, coulomb_friction and armature are ASSUMED (no public Jaco 2 figure; shared/models")
    w(f"# {os.path.basename(src_path)} [unmodelled]); the plant applies them only when its friction / armature flags are on.")
    for k, j in enumerate(src["joints"]):
        w("[[joints]]")
        w(f'name = "{j["name"]}"')
        w(f'type = "{j["type"]}"')
        w(f'parent = "{j["parent"]}"')
        w(f'child = "{j["child"]}"')
        w(f"origin_xyz = {fmt(j['origin_xyz'])}")
        w(f"origin_rpy = {fmt(j['origin_rpy'])}")
        w(f"axis = {fmt(j['axis'])}")
        if j.get("position_limited"):
            w(f"position_limit = {fmt(j['position_limit'])}   # rad")
        w(f"velocity_limit = {fmt(j['velocity_limit'])}   # rad/s ({j['actuator']})")
        w(f"effort_limit = {fmt(j['effort_limit'])}   # N*m")
        w(f"viscous_damping = {fmt(un['viscous_damping'][k])}   # N*m*s/rad, ASSUMED")
        w(f"coulomb_friction = {fmt(un['coulomb_friction'][k])}   # N*m, ASSUMED")
        w(f"armature = {fmt(un['reflected_rotor_inertia'][k])}   # kg*m^2 reflected rotor inertia, ASSUMED")
        w("")
    ee = src["end_effector"]
    w("[[joints]]")
    w('name = "end_effector_fixed"')
    w('type = "fixed"')
    w(f'parent = "{ee["parent"]}"')
    w('child = "end_effector"')
    w(f"origin_xyz = {fmt(ee['origin_xyz'])}")
    w(f"origin_rpy = {fmt(ee['origin_rpy'])}")
    w("")
    d = src["derived"][f"{hand}_with_fingers"]
    i = d["inertia"]
    w("# Hand plus the six finger links (10 g each) at finger angle 0, lumped rigidly into the hand frame (derived")
    w(f"# upstream, shared/models/{os.path.basename(src_path)} [derived.{hand}_with_fingers]); used when the plant's fingers flag is on.")
    w("[hand_with_fingers]")
    w(f'link = "{hand}"')
    w(f"mass = {fmt(d['mass'])}")
    w(f"com = {fmt(d['com'])}")
    w(f"inertia = [{fmt(i['ixx'])}, {fmt(i['ixy'])}, {fmt(i['ixz'])}, {fmt(i['iyy'])}, {fmt(i['iyz'])}, {fmt(i['izz'])}]")
    w("")
    w("[friction]")
    w(f"coulomb_smoothing_velocity = {fmt(un['coulomb_smoothing_velocity'])}   # rad/s, tanh(qd / v) smoothing; ASSUMED")
    w("")
    w("[sensing]")
    ql, qs = act["position_quantization_large"], act["position_quantization_small"]
    large = set(act["large_joints"])
    w("# rad per encoder count: 2 pi / 3 686 400 (KA-75+) and 2 pi / 2 534 400 (KA-58), Kinova support in")
    w(f"# kinova-ros issue 243; large actuators on joints {sorted(large)}.")
    res = [ql if (k + 1) in large else qs for k in range(n)]
    w(f"encoder_resolution = [{', '.join(fmt(r) for r in res)}]")
    w(f"reported_velocity_scale = {fmt(un['reported_velocity_scale'])}   # firmware reports about half the true joint velocity (kinova-ros x2 fix)")
    w("")
    w("[named_poses]   # rad")
    for k, v in src["named_poses"].items():
        w(f"{k} = {fmt(v)}")
    w(f"horizontal = {fmt(horizontal)}   # shared/models/README.md section 5")
    open(out_path, "w").write("\n".join(out) + "\n")


def main():
    shared = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "../../tests/data/models")
    here = os.path.dirname(os.path.abspath(__file__))
    for src, (out, title, xacro, horizontal) in VARIANTS.items():
        write(os.path.join(shared, src), os.path.join(here, out), title, xacro, horizontal)


if __name__ == "__main__":
    main()
