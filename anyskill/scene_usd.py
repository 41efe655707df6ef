"""Author the interaction scenes as USD (usd-core): a ball, a door, a chair and a pillar.

Each stage (Z up, metres, kilograms) holds one object the instruction is about, placed near the
humanoid's start (the world origin), plus static decoration (the door's frame). The rigid body
that matters is named by the layer's ``customLayerData["anyskill"]``:

- ``object``: the prim name (last path element) of that body: the camera aims at it and the
  offline scorer watches it (``anyskill.scene``);
- ``noun``: what a text calls it ("ball"), used in the scorer's object phrases;
- ``camera_offset``: the eye relative to the world origin [m];
- ``look_at_offset``: added to the look-at point, chosen so that the object and a humanoid near
  the origin are both in the 45-degree view;
- ``look_at_humanoid`` (optional, default 0): the share of the way from the object to the pelvis
  the look-at point moves (0.5 for the ball, which rolls away when kicked).

Any USD with these keys (and a rigid body of that name) is a scene; these four are the shipped
ones (``make assets`` rewrites ``assets_usd/scenes/``). Free objects (ball, chair) are rigid
bodies; the door is a body on a revolute joint to the world with a damping drive (a door that
swings freely for ever is not a door); the pillar is a body welded to the world, so that it is
a body the camera can aim at.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SCENE_NAMES", "write_scene_usd", "write_all_scenes"]

SCENE_NAMES = ("ball", "door", "chair", "pillar")

_WOOD = (0.50, 0.32, 0.18)
_WHITE = (0.88, 0.88, 0.84)
_RED = (0.85, 0.16, 0.12)
_STONE = (0.72, 0.70, 0.66)


def _stage(path: Path, meta: dict):
    from pxr import Gf, Usd, UsdGeom, UsdPhysics

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    data = {k: (Gf.Vec3d(*v) if isinstance(v, tuple) else v) for k, v in meta.items()}
    stage.GetRootLayer().customLayerData = {"anyskill": data}
    return stage


def _body(stage, path: str, pos, mass: float):
    from pxr import Gf, UsdGeom, UsdPhysics

    x = UsdGeom.Xform.Define(stage, path)
    x.AddTranslateOp().Set(Gf.Vec3d(*pos))
    UsdPhysics.RigidBodyAPI.Apply(x.GetPrim())
    UsdPhysics.MassAPI.Apply(x.GetPrim()).CreateMassAttr(float(mass))
    return x


def _box(stage, path: str, center, size, color):
    """A collider box of full extents ``size`` [m] centred at ``center`` (in its parent's frame)."""
    from pxr import Gf, UsdGeom, UsdPhysics

    c = UsdGeom.Cube.Define(stage, path)
    c.CreateSizeAttr(1.0)
    c.AddTranslateOp().Set(Gf.Vec3d(*center))
    c.AddScaleOp().Set(Gf.Vec3f(*size))
    c.CreateDisplayColorAttr([Gf.Vec3f(*color)])
    UsdPhysics.CollisionAPI.Apply(c.GetPrim())
    return c


def _ball(stage) -> None:
    from pxr import Gf, UsdGeom, UsdPhysics

    _body(stage, "/ball", (0.8, 0.0, 0.11), 0.45)  # a size-5 football: 0.11 m radius, 0.45 kg
    s = UsdGeom.Sphere.Define(stage, "/ball/geom")
    s.CreateRadiusAttr(0.11)
    s.CreateDisplayColorAttr([Gf.Vec3f(*_RED)])
    UsdPhysics.CollisionAPI.Apply(s.GetPrim())


def _door(stage) -> None:
    from pxr import Gf, UsdPhysics

    centre, width, height, thick = (0.0, 1.2, 1.02), 0.9, 1.96, 0.04  # panel in the x-z plane, 1.2 m to the left, 4 cm above the floor
    _body(stage, "/door", centre, 15.0)
    _box(stage, "/door/panel", (0.0, 0.0, 0.0), (width, thick, height), _WOOD)
    for side in (-1.0, 1.0):  # a knob on each face, near the free edge
        _box(stage, f"/door/knob_{'a' if side < 0 else 'b'}", (0.35, side * 0.05, 0.0), (0.06, 0.06, 0.06), _STONE)
    hinge = UsdPhysics.RevoluteJoint.Define(stage, "/door_hinge")
    hinge.CreateBody1Rel().SetTargets(["/door"])
    hinge.CreateAxisAttr("Z")
    hinge.CreateLocalPos0Attr(Gf.Vec3f(centre[0] - width / 2, centre[1], centre[2]))  # world frame (no body0)
    hinge.CreateLocalPos1Attr(Gf.Vec3f(-width / 2, 0.0, 0.0))
    hinge.CreateLowerLimitAttr(-110.0)
    hinge.CreateUpperLimitAttr(110.0)
    drive = UsdPhysics.DriveAPI.Apply(hinge.GetPrim(), "angular")  # damping only: the door slows and stays
    drive.CreateStiffnessAttr(0.0)
    drive.CreateDampingAttr(5.0 * 3.14159265 / 180.0)  # per degree (USD): 5 N m s / rad
    for name, x in (("post_hinge", -0.52), ("post_latch", 0.52)):  # the frame: static colliders
        _box(stage, f"/frame/{name}", (centre[0] + x, centre[1], 1.025), (0.06, 0.12, 2.05), _WHITE)
    _box(stage, "/frame/lintel", (centre[0], centre[1], 2.08), (1.1, 0.12, 0.06), _WHITE)


def _chair(stage) -> None:
    _body(stage, "/chair", (0.0, 0.8, 0.0), 6.0)  # seat faces +x (the camera), 0.8 m to the left
    _box(stage, "/chair/seat", (0.0, 0.0, 0.45), (0.46, 0.46, 0.05), _WOOD)
    for i, (x, y) in enumerate(((0.2, 0.2), (0.2, -0.2), (-0.2, 0.2), (-0.2, -0.2))):
        _box(stage, f"/chair/leg_{i}", (x, y, 0.2125), (0.04, 0.04, 0.425), _WOOD)
    _box(stage, "/chair/back", (-0.21, 0.0, 0.75), (0.04, 0.46, 0.55), _WOOD)


def _pillar(stage) -> None:
    from pxr import Gf, UsdPhysics

    pos = (0.0, 0.8, 1.1)
    _body(stage, "/pillar", pos, 200.0)
    _box(stage, "/pillar/geom", (0.0, 0.0, 0.0), (0.3, 0.3, 2.2), _STONE)
    weld = UsdPhysics.FixedJoint.Define(stage, "/pillar_weld")
    weld.CreateBody1Rel().SetTargets(["/pillar"])
    weld.CreateLocalPos0Attr(Gf.Vec3f(*pos))


_SCENES = {
    "ball": (_ball, dict(object="ball", noun="ball", camera_offset=(3.5, 0.0, 1.2), look_at_offset=(0.0, 0.0, 0.2),
                         look_at_humanoid=0.5)),
    "door": (_door, dict(object="door", noun="door", camera_offset=(3.0, -0.3, 1.2), look_at_offset=(0.0, -0.6, 0.0))),
    "chair": (_chair, dict(object="chair", noun="chair", camera_offset=(3.0, 0.0, 1.2), look_at_offset=(0.0, -0.4, 0.4))),
    "pillar": (_pillar, dict(object="pillar", noun="pillar", camera_offset=(3.0, 0.0, 1.2), look_at_offset=(0.0, -0.4, -0.2))),
}  # fmt: skip


def write_scene_usd(name: str, path: str | Path) -> Path:
    """Write the shipped scene ``name`` (one of :data:`SCENE_NAMES`) to ``path`` (.usda); returns the path."""
    if name not in _SCENES:
        raise ValueError(f"unknown scene {name!r}; shipped scenes: {SCENE_NAMES}")
    build, meta = _SCENES[name]
    path = Path(path)
    stage = _stage(path, meta)
    build(stage)
    stage.GetRootLayer().Save()
    return path


def write_all_scenes(folder: str | Path) -> list[Path]:
    return [write_scene_usd(n, Path(folder) / f"{n}.usda") for n in SCENE_NAMES]
