"""The humanoid's description, read from the MJCF (the source of truth for the USD asset).

``HumanoidSpec`` holds what the rest of anyskill needs to know about the character without a
simulator: bodies and their tree, the 28 actuated degrees of freedom (names, axes, limits, PD
gains, armature, torque limits) and the collision geometry with densities. The MJCF's joint
``stiffness``/``damping`` are the PD gains of the AMP humanoid (not passive springs), and each
motor's ``gear`` is the joint's torque limit (ctrl in [-1, 1]).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["AssetError", "DofSpec", "GeomSpec", "BodySpec", "HumanoidSpec", "load_humanoid_spec"]


class AssetError(ValueError):
    """The MJCF asset is malformed or not the humanoid anyskill expects; the message names the file."""


@dataclass(frozen=True)
class DofSpec:
    """One hinge degree of freedom. Angles in radians, gains in N m/rad and N m s/rad."""

    name: str
    body: str
    axis: tuple[float, float, float]
    lower: float
    upper: float
    stiffness: float
    damping: float
    armature: float
    effort_limit: float


@dataclass(frozen=True)
class GeomSpec:
    """A collision primitive in its body's frame: sphere (radius), capsule (radius, from, to), box (half-extents)."""

    name: str
    kind: str
    density: float
    radius: float = 0.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    from_to: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    half_extents: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class BodySpec:
    """A rigid body: its parent (None for the root), offset in the parent frame [m], hinges and geoms."""

    name: str
    parent: str | None
    pos: tuple[float, float, float]
    dofs: tuple[DofSpec, ...]
    geoms: tuple[GeomSpec, ...]


@dataclass(frozen=True)
class HumanoidSpec:
    """The whole character, bodies in MJCF (depth-first) order; DOFs in MJCF order."""

    source: Path
    bodies: tuple[BodySpec, ...]
    friction: float = 1.0
    dofs: tuple[DofSpec, ...] = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "dofs", tuple(d for b in self.bodies for d in b.dofs))

    @property
    def body_names(self) -> list[str]:
        return [b.name for b in self.bodies]

    @property
    def dof_names(self) -> list[str]:
        return [d.name for d in self.dofs]

    @property
    def parent_indices(self) -> list[int]:
        names = self.body_names
        return [-1 if b.parent is None else names.index(b.parent) for b in self.bodies]

    def body(self, name: str) -> BodySpec:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"no body {name!r} in {self.source}")

    def dof_limits(self) -> np.ndarray:
        """(num_dofs, 2) lower/upper joint limits [rad]."""
        return np.array([(d.lower, d.upper) for d in self.dofs], dtype=np.float64)

    def foot_clearance(self) -> float:
        """[m] How high a foot body's origin (the ankle) stands above the floor with the foot flat: the depth
        of its collision geometry below the origin, in the rest pose (5.0 cm for the AMP humanoid's foot
        boxes); the deepest over the bodies named ``*foot``, 0 if there are none."""
        depth = 0.0
        for b in self.bodies:
            if b.name.endswith("foot"):
                depth = max(depth, max((-_geom_bottom(g) for g in b.geoms), default=0.0))
        return depth


def _geom_bottom(g: GeomSpec) -> float:
    """Lowest z of a collision primitive in its body's frame (boxes are axis-aligned in the MJCF)."""
    if g.kind == "capsule":
        return min(g.from_to[0][2], g.from_to[1][2]) - g.radius
    if g.kind == "box":
        return g.pos[2] - g.half_extents[2]
    return g.pos[2] - g.radius


def _floats(text: str | None, n: int, where: str) -> tuple[float, ...]:
    if text is None:
        raise AssetError(f"{where}: missing attribute")
    vals = tuple(float(v) for v in text.split())
    if len(vals) != n:
        raise AssetError(f"{where}: expected {n} numbers, got {text!r}")
    return vals


def _defaults(root: ET.Element) -> dict[str, dict[str, dict[str, str]]]:
    """Flatten ``<default class=...>`` into {class: {tag: attributes}} with inheritance applied."""
    out: dict[str, dict[str, dict[str, str]]] = {}

    def walk(node: ET.Element, inherited: dict[str, dict[str, str]]):
        cls = node.get("class", "main")
        mine = {tag: dict(attrs) for tag, attrs in inherited.items()}
        for child in node:
            if child.tag != "default":
                mine.setdefault(child.tag, {}).update(child.attrib)
        out[cls] = mine
        for child in node:
            if child.tag == "default":
                walk(child, mine)

    top = root.find("default")
    if top is not None:
        walk(top, {})
    return out


def load_humanoid_spec(path: str | Path | None = None) -> HumanoidSpec:
    """Parse the AMP humanoid MJCF (default: the data folder's ``assets/amp_humanoid.xml``)."""
    if path is None:
        from .paths import humanoid_mjcf_path

        path = humanoid_mjcf_path()
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"humanoid MJCF {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise AssetError(f"{path}: not valid XML ({exc})") from None
    defaults = _defaults(root)
    gear = {m.get("joint"): float(m.get("gear", "1")) for m in root.iter("motor")}
    worldbody = root.find("worldbody")
    if worldbody is None:
        raise AssetError(f"{path}: no <worldbody>")

    bodies: list[BodySpec] = []

    def attrs(el: ET.Element, cls: str) -> dict[str, str]:
        merged = dict(defaults.get(cls, {}).get(el.tag, {}))
        merged.update(el.attrib)
        return merged

    def walk(el: ET.Element, parent: str | None, cls: str):
        cls = el.get("childclass", cls)
        name = el.get("name")
        where = f"{path}: body {name!r}"
        pos = _floats(el.get("pos", "0 0 0"), 3, f"{where} pos")
        dofs = []
        for j in el.findall("joint"):
            a = attrs(j, j.get("class", cls))
            jname = a.get("name")
            if a.get("type", "hinge") != "hinge":
                raise AssetError(f"{where}: joint {jname!r} is {a.get('type')}, only hinges are supported")
            if _floats(a.get("pos", "0 0 0"), 3, f"{where} joint {jname} pos") != (0.0, 0.0, 0.0):
                raise AssetError(f"{where}: joint {jname!r} is not at the body origin")
            if jname not in gear:
                raise AssetError(f"{path}: joint {jname!r} has no <motor> (its gear is the torque limit)")
            lo, hi = _floats(a.get("range"), 2, f"{where} joint {jname} range")
            dofs.append(
                DofSpec(
                    name=jname,
                    body=name,
                    axis=_floats(a.get("axis", "0 0 1"), 3, f"{where} joint {jname} axis"),
                    lower=math.radians(lo),
                    upper=math.radians(hi),
                    stiffness=float(a.get("stiffness", "0")),
                    damping=float(a.get("damping", "0")),
                    armature=float(a.get("armature", "0")),
                    effort_limit=gear[jname],
                )
            )
        geoms = []
        for g in el.findall("geom"):
            a = attrs(g, g.get("class", cls))
            gname, kind = a.get("name"), a.get("type", "sphere")
            gw = f"{where} geom {gname}"
            size = tuple(float(v) for v in a.get("size", "").split())
            density = float(a.get("density", "1000"))
            gpos = _floats(a.get("pos", "0 0 0"), 3, f"{gw} pos")
            if kind == "sphere":
                geoms.append(GeomSpec(gname, "sphere", density, radius=size[0], pos=gpos))
            elif kind == "capsule":
                ft = _floats(a.get("fromto"), 6, f"{gw} fromto")
                geoms.append(GeomSpec(gname, "capsule", density, radius=size[0], from_to=(ft[:3], ft[3:])))
            elif kind == "box":
                geoms.append(GeomSpec(gname, "box", density, pos=gpos, half_extents=tuple(size[:3])))
            else:
                raise AssetError(f"{gw}: geom type {kind!r} is not supported")
        bodies.append(BodySpec(name, parent, pos, tuple(dofs), tuple(geoms)))
        for child in el.findall("body"):
            walk(child, name, cls)

    top = worldbody.findall("body")
    if len(top) != 1:
        raise AssetError(f"{path}: expected one root body under <worldbody>, found {len(top)}")
    walk(top[0], None, "main")
    friction = float(defaults.get("body", {}).get("geom", {}).get("friction", "1").split()[0])
    return HumanoidSpec(source=path, bodies=tuple(bodies), friction=friction)
