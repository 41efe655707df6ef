"""Author the humanoid as USD (usd-core) from its MJCF description.

Layout of the stage (Z up, metres, kilograms):

- ``/humanoid`` articulation root; one ``Xform`` + ``RigidBodyAPI`` per body at its rest pose
  (flat, ``/humanoid/<body>``), with sphere / capsule / cube colliders carrying the MJCF
  densities;
- ``/humanoid/joints/<child>_<k>_<dof>``: one ``PhysicsRevoluteJoint`` per MJCF hinge, with
  limits [deg], an angular force drive holding the PD gains and the torque limit (``maxForce``),
  and ``newton:armature``. Newton's ``add_usd`` merges the stacked hinges of a body into one D6
  joint in prim-name order, so the ``k`` index keeps the MJCF (intrinsic x, y, z) order;
- a fixed joint for each body without hinges (the hands); the root gets Newton's free joint.

USD angular drives are per degree: stiffness and damping are written as gain * pi / 180.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .asset import BodySpec, GeomSpec, HumanoidSpec

__all__ = ["write_humanoid_usd", "ROOT_PRIM"]

ROOT_PRIM = "/humanoid"
_AXIS_NAMES = {(1.0, 0.0, 0.0): "X", (0.0, 1.0, 0.0): "Y", (0.0, 0.0, 1.0): "Z"}


def _rest_positions(spec: HumanoidSpec) -> dict[str, np.ndarray]:
    """World position of each body origin at the rest pose (all joint angles zero)."""
    pos: dict[str, np.ndarray] = {}
    for body in spec.bodies:
        offset = np.asarray(body.pos, dtype=np.float64)
        pos[body.name] = offset if body.parent is None else pos[body.parent] + offset
    return pos


def _quat_z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) rotating +Z onto ``direction`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, direction))
    if c < -1.0 + 1e-9:
        return (0.0, 1.0, 0.0, 0.0)
    axis = np.cross(z, direction)
    w = math.sqrt((1.0 + c) / 2.0)
    xyz = axis / (2.0 * w)
    return (w, float(xyz[0]), float(xyz[1]), float(xyz[2]))


def _add_collider(stage, body_path: str, geom: GeomSpec, material_path: str):
    from pxr import Gf, Sdf, UsdGeom, UsdPhysics, UsdShade

    path = f"{body_path}/{geom.name}"
    if geom.kind == "sphere":
        prim = UsdGeom.Sphere.Define(stage, path)
        prim.CreateRadiusAttr(geom.radius)
        center, orient = np.asarray(geom.pos), (1.0, 0.0, 0.0, 0.0)
    elif geom.kind == "capsule":
        p0, p1 = (np.asarray(p, dtype=np.float64) for p in geom.from_to)
        length = float(np.linalg.norm(p1 - p0))
        prim = UsdGeom.Capsule.Define(stage, path)
        prim.CreateAxisAttr("Z")
        prim.CreateRadiusAttr(geom.radius)
        prim.CreateHeightAttr(length)
        center, orient = (p0 + p1) / 2.0, _quat_z_to((p1 - p0) / length)
    elif geom.kind == "box":
        prim = UsdGeom.Cube.Define(stage, path)
        prim.CreateSizeAttr(2.0)  # a unit-half-extent cube scaled to the half-extents
        center, orient = np.asarray(geom.pos), (1.0, 0.0, 0.0, 0.0)
    else:
        raise ValueError(f"geom {geom.name}: unsupported kind {geom.kind}")
    xf = UsdGeom.Xformable(prim)
    xf.AddTranslateOp().Set(Gf.Vec3d(*center.tolist()))
    xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(orient[0], Gf.Vec3d(*orient[1:])))
    if geom.kind == "box":
        xf.AddScaleOp().Set(Gf.Vec3f(*geom.half_extents))
    UsdPhysics.CollisionAPI.Apply(prim.GetPrim())
    UsdPhysics.MassAPI.Apply(prim.GetPrim()).CreateDensityAttr(geom.density)
    binding = UsdShade.MaterialBindingAPI.Apply(prim.GetPrim())
    binding.Bind(UsdShade.Material.Get(stage, Sdf.Path(material_path)), UsdShade.Tokens.weakerThanDescendants, "physics")


def _add_joints(stage, body: BodySpec, parent_rest: np.ndarray, child_rest: np.ndarray):
    from pxr import Gf, Sdf, UsdPhysics

    parent_path, child_path = f"{ROOT_PRIM}/{body.parent}", f"{ROOT_PRIM}/{body.name}"
    local0 = Gf.Vec3f(*(child_rest - parent_rest).tolist())

    def common(joint):
        joint.CreateBody0Rel().SetTargets([Sdf.Path(parent_path)])
        joint.CreateBody1Rel().SetTargets([Sdf.Path(child_path)])
        joint.CreateLocalPos0Attr(local0)
        joint.CreateLocalRot0Attr(Gf.Quatf(1.0))
        joint.CreateLocalPos1Attr(Gf.Vec3f(0.0))
        joint.CreateLocalRot1Attr(Gf.Quatf(1.0))
        joint.CreateCollisionEnabledAttr(False)  # no contacts between a body and its parent

    if not body.dofs:
        common(UsdPhysics.FixedJoint.Define(stage, f"{ROOT_PRIM}/joints/{body.name}_fixed"))
        return
    for k, dof in enumerate(body.dofs):
        axis = _AXIS_NAMES.get(tuple(float(a) for a in dof.axis))
        if axis is None:
            raise ValueError(f"joint {dof.name}: axis {dof.axis} is not a coordinate axis")
        joint = UsdPhysics.RevoluteJoint.Define(stage, f"{ROOT_PRIM}/joints/{body.name}_{k}_{dof.name}")
        common(joint)
        joint.CreateAxisAttr(axis)
        joint.CreateLowerLimitAttr(math.degrees(dof.lower))
        joint.CreateUpperLimitAttr(math.degrees(dof.upper))
        prim = joint.GetPrim()
        drive = UsdPhysics.DriveAPI.Apply(prim, "angular")
        drive.CreateTypeAttr("force")
        drive.CreateStiffnessAttr(dof.stiffness * math.pi / 180.0)
        drive.CreateDampingAttr(dof.damping * math.pi / 180.0)
        drive.CreateMaxForceAttr(dof.effort_limit)
        prim.CreateAttribute("newton:armature", Sdf.ValueTypeNames.Float).Set(dof.armature)
        prim.CreateAttribute("anyskill:dof_name", Sdf.ValueTypeNames.String).Set(dof.name)


def write_humanoid_usd(spec: HumanoidSpec, path: str | Path) -> Path:
    """Write ``spec`` as a USD stage at ``path`` (``.usda`` for text) and return the path."""
    from pxr import Gf, Usd, UsdGeom, UsdPhysics, UsdShade

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    scene = UsdPhysics.Scene.Define(stage, "/physicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)

    root = UsdGeom.Xform.Define(stage, ROOT_PRIM)
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetDocumentation(f"AMP humanoid (15 bodies, 28 DOF), generated from {spec.source.name}")
    UsdPhysics.ArticulationRootAPI.Apply(root.GetPrim())

    material_path = f"{ROOT_PRIM}/materials/body"
    material = UsdShade.Material.Define(stage, material_path)
    mat_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    mat_api.CreateStaticFrictionAttr(spec.friction)
    mat_api.CreateDynamicFrictionAttr(spec.friction)
    mat_api.CreateRestitutionAttr(0.0)

    rest = _rest_positions(spec)
    UsdGeom.Scope.Define(stage, f"{ROOT_PRIM}/joints")
    for body in spec.bodies:
        body_path = f"{ROOT_PRIM}/{body.name}"
        xf = UsdGeom.Xform.Define(stage, body_path)
        xf.AddTranslateOp().Set(Gf.Vec3d(*rest[body.name].tolist()))
        UsdPhysics.RigidBodyAPI.Apply(xf.GetPrim())
        for geom in body.geoms:
            _add_collider(stage, body_path, geom, material_path)
        if body.parent is not None:
            _add_joints(stage, body, rest[body.parent], rest[body.name])
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    stage.GetRootLayer().Export(str(tmp))
    tmp.replace(path)
    return path
