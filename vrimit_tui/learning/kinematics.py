"""TCP features for the networks: batched forward kinematics in torch, from the robot's URDF.

With ``features = "tcp"`` a network sees, besides its normalised inputs, the TCP position its
joint inputs put the gripper at and, for every point in the input (``target_x/y/z``,
``cube_x/y/z``), that point relative to the TCP. Reaching a target to 2 cm then asks the network
for a locally linear map of a 3-vector it is given, instead of an inverse kinematics it has to
infer from a few demos. The chain (joint origins and axes, base to ``tcp``) is plain data stored
in the checkpoint, so a policy needs no URDF to act.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vrimit_tui.errors import ConfigError

FEATURES: tuple[str, ...] = ("none", "tcp")
TIP_LINK = "tcp"
_NEXT = "_next"
_AXES = ("_x", "_y", "_z")


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class Chain:
    """The kinematic chain from the base to the TCP: per joint its fixed origin and, if it moves, its axis."""

    rotations: tuple[tuple[float, ...], ...]
    """Origin rotation of each joint, row-major 3×3."""
    translations: tuple[tuple[float, float, float], ...]
    """Origin translation of each joint [m]."""
    axes: tuple[tuple[float, float, float] | None, ...]
    """Unit rotation axis of each revolute joint, None for a fixed one."""
    joint_names: tuple[str, ...]
    """The revolute joints in chain order (the arm joints q1..q6)."""

    @classmethod
    def from_urdf(cls, path: str | Path, tip: str = TIP_LINK) -> Chain:
        """Walk the URDF from ``tip`` up to its root; ConfigError when the chain cannot be read."""
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise ConfigError(f"cannot read the robot model {path}: {exc}") from exc
        by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
        joints, link = [], tip
        while link in by_child:
            joints.append(by_child[link])
            link = by_child[link].find("parent").get("link")
        if not joints:
            raise ConfigError(f"robot model {path} has no chain to link {tip!r}")
        rotations, translations, axes, names = [], [], [], []
        for joint in reversed(joints):
            origin = joint.find("origin")
            xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            rotations.append(tuple(_rpy_matrix(*rpy).ravel().tolist()))
            translations.append(tuple(xyz))
            if joint.get("type") in ("revolute", "continuous"):
                axis = np.array([float(v) for v in joint.find("axis").get("xyz", "1 0 0").split()])
                axes.append(tuple((axis / np.linalg.norm(axis)).tolist()))
                names.append(joint.get("name"))
            elif joint.get("type") == "fixed":
                axes.append(None)
            else:
                raise ConfigError(f"robot model {path}: joint {joint.get('name')!r} is {joint.get('type')}, "
                                  "only revolute and fixed joints are supported")
        return cls(tuple(rotations), tuple(translations), tuple(axes), tuple(names))

    def _constants(self, dtype: torch.dtype) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]]:
        cache = self.__dict__.setdefault("_cache", {})
        if dtype not in cache:
            rows = []
            for r0, t0, axis in zip(self.rotations, self.translations, self.axes, strict=True):
                skew = None
                if axis is not None:
                    x, y, z = axis
                    skew = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=dtype)
                rows.append((torch.tensor(r0, dtype=dtype).view(3, 3), torch.tensor(t0, dtype=dtype), skew))
            cache[dtype] = rows
        return cache[dtype]

    def tcp_position(self, q: torch.Tensor) -> torch.Tensor:
        """TCP positions ``(..., 3)`` [m] for joint angles ``(..., n_joints)`` in chain order."""
        rot: torch.Tensor | None = None
        pos = torch.zeros(*q.shape[:-1], 3, dtype=q.dtype)
        eye = torch.eye(3, dtype=q.dtype)
        k = 0
        for r0, t0, skew in self._constants(q.dtype):
            pos = pos + (t0 if rot is None else (rot @ t0.unsqueeze(-1)).squeeze(-1))
            rot = r0 if rot is None else rot @ r0
            if skew is not None:
                # Rodrigues: R = I + sin θ K + (1 − cos θ) K².
                angle = q[..., k, None, None]
                rot = rot @ (eye + torch.sin(angle) * skew + (1.0 - torch.cos(angle)) * (skew @ skew))
                k += 1
        return pos

    def to_dict(self) -> dict:
        return {"rotations": [list(r) for r in self.rotations], "translations": [list(t) for t in self.translations],
                "axes": [None if a is None else list(a) for a in self.axes], "joint_names": list(self.joint_names)}

    @classmethod
    def from_dict(cls, d: dict) -> Chain:
        return cls(tuple(tuple(float(v) for v in r) for r in d["rotations"]),
                   tuple(tuple(float(v) for v in t) for t in d["translations"]),
                   tuple(None if a is None else tuple(float(v) for v in a) for a in d["axes"]),
                   tuple(d["joint_names"]))


@dataclass(frozen=True)
class TcpFeatures:
    """Which input columns are the arm joints and which are points, and the chain to the TCP."""

    chain: Chain
    joint_cols: tuple[int, ...]
    point_cols: tuple[tuple[int, int, int], ...]
    point_names: tuple[str, ...]

    @classmethod
    def for_inputs(cls, in_names: tuple[str, ...], chain: Chain) -> TcpFeatures:
        """Find the joints (``qK`` or ``qK_next``) and the points (``P_x, P_y, P_z``) among ``in_names``."""
        index = {name: k for k, name in enumerate(in_names)}
        joint_cols = []
        for k in range(len(chain.joint_names)):
            name = f"q{k + 1}"
            col = index.get(name, index.get(name + _NEXT))
            if col is None:
                raise ConfigError(f"TCP features need the joint inputs q1..q{len(chain.joint_names)}; "
                                  f"{name} is not among {list(in_names)}")
            joint_cols.append(col)
        points, names = [], []
        for name in in_names:
            if name.endswith("_x"):
                stem = name[:-2]
                cols = [index.get(stem + a) for a in _AXES]
                if all(c is not None for c in cols):
                    points.append(tuple(cols))
                    names.append(stem)
        return cls(chain, tuple(joint_cols), tuple(points), tuple(names))

    @property
    def names(self) -> tuple[str, ...]:
        tcp = tuple(f"tcp{a}" for a in _AXES)
        return tcp + tuple(f"{p}_minus_tcp{a}" for p in self.point_names for a in _AXES)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Features ``(..., 3 + 3·points)`` of physical inputs ``(..., in)``."""
        tcp = self.chain.tcp_position(x[..., list(self.joint_cols)])
        parts = [tcp] + [x[..., list(cols)] - tcp for cols in self.point_cols]
        return torch.cat(parts, dim=-1)

    def to_dict(self) -> dict:
        return {"chain": self.chain.to_dict(), "joint_cols": list(self.joint_cols),
                "point_cols": [list(c) for c in self.point_cols], "point_names": list(self.point_names)}

    @classmethod
    def from_dict(cls, d: dict) -> TcpFeatures:
        return cls(Chain.from_dict(d["chain"]), tuple(int(c) for c in d["joint_cols"]),
                   tuple(tuple(int(v) for v in c) for c in d["point_cols"]), tuple(d["point_names"]))


def robot_chain() -> Chain:
    """The chain of the robot the engine simulates (the derived URDF with its ``tcp`` link)."""
    from vrimit_tui.robot.model import robot_urdf_path

    return Chain.from_urdf(robot_urdf_path())
