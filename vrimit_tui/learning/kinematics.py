"""TCP and IK features for the networks: batched forward kinematics and Jacobian in torch, from the robot's URDF.

With ``features = "tcp"`` a network sees, besides its normalised inputs, the TCP position its
joint inputs put the gripper at and, for every point in the input (``target_x/y/z``,
``cube_x/y/z``), that point relative to the TCP. Reaching a target to 2 cm then asks the network
for a locally linear map of a 3-vector it is given, instead of an inverse kinematics it has to
infer from a few demos. With ``features = "ik"`` it also sees, for every point, the joint step that
damped least squares on the TCP position Jacobian gives toward it (``IK_DAMPING_M``): the direction
in joint space to the point, which holds anywhere in the scene, where the demos show ten targets;
and the same step with the error shortened to ``IK_NEAR_M``, which stays large close to the point.
The chain (joint origins and axes, base to ``tcp``) is plain data stored in the checkpoint, so a
policy needs no URDF to act.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from vrimit_tui.errors import ConfigError

FEATURES: tuple[str, ...] = ("none", "tcp", "ik")
"""``none``: the named inputs only; ``tcp``: + the TCP and each point relative to it; ``ik``: + the
joint steps toward each point as well (``TcpFeatures.ik_steps``)."""
IK_DAMPING_M = 0.05
"""Damping λ of the least-squares joint step J^T (J J^T + λ² I)^-1 e [m]: it bounds the step where the
arm is near a singularity; the network sees the step normalised, so its scale matters little."""
IK_NEAR_M = 0.03
"""The second IK step feature shortens the error to this length [m]: normalised over a whole reach,
the plain step of a TCP 2–3 cm short of its target is a few percent of its spread, and policies
settled there; the shortened one is a full step until the target is within this distance."""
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

    def _constants(self, dtype: torch.dtype) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None,
                                                            torch.Tensor | None]]:
        cache = self.__dict__.setdefault("_cache", {})
        if dtype not in cache:
            rows = []
            for r0, t0, axis in zip(self.rotations, self.translations, self.axes, strict=True):
                skew = vec = None
                if axis is not None:
                    x, y, z = axis
                    skew = torch.tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=dtype)
                    vec = torch.tensor(axis, dtype=dtype)
                rows.append((torch.tensor(r0, dtype=dtype).view(3, 3), torch.tensor(t0, dtype=dtype), skew, vec))
            cache[dtype] = rows
        return cache[dtype]

    def _walk(self, q: torch.Tensor) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
        """The TCP position ``(..., 3)`` and, per revolute joint, its position and axis in the base frame."""
        rot: torch.Tensor | None = None
        pos = torch.zeros(*q.shape[:-1], 3, dtype=q.dtype)
        eye = torch.eye(3, dtype=q.dtype)
        joints = []
        k = 0
        for r0, t0, skew, vec in self._constants(q.dtype):
            pos = pos + (t0 if rot is None else (rot @ t0.unsqueeze(-1)).squeeze(-1))
            rot = r0 if rot is None else rot @ r0
            if skew is not None:
                joints.append((pos, (rot @ vec.unsqueeze(-1)).squeeze(-1)))
                # Rodrigues: R = I + sin θ K + (1 − cos θ) K².
                angle = q[..., k, None, None]
                rot = rot @ (eye + torch.sin(angle) * skew + (1.0 - torch.cos(angle)) * (skew @ skew))
                k += 1
        return pos, joints

    def tcp_position(self, q: torch.Tensor) -> torch.Tensor:
        """TCP positions ``(..., 3)`` [m] for joint angles ``(..., n_joints)`` in chain order."""
        return self._walk(q)[0]

    def tcp_jacobian(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """TCP positions ``(..., 3)`` and their Jacobian ``(..., 3, n_joints)`` [m/rad]: column k is
        axis_k × (tcp − joint_k), the TCP's velocity per unit speed of revolute joint k."""
        tcp, joints = self._walk(q)
        columns = [torch.linalg.cross(axis.expand_as(tcp), tcp - origin, dim=-1) for origin, axis in joints]
        return tcp, torch.stack(columns, dim=-1)

    def ik_step(self, q: torch.Tensor, points: torch.Tensor, clip_m: float | None = None) -> torch.Tensor:
        """Damped least-squares joint steps ``(..., P, n_joints)`` toward ``points`` ``(..., P, 3)`` from ``q``:
        J^T (J J^T + λ² I)^-1 (point − tcp), λ = ``IK_DAMPING_M``; ``clip_m`` shortens longer errors to it."""
        tcp, jac = self.tcp_jacobian(q)
        gram = jac @ jac.transpose(-1, -2) + IK_DAMPING_M**2 * torch.eye(3, dtype=q.dtype)
        error = points - tcp.unsqueeze(-2)
        if clip_m is not None:
            length = torch.linalg.norm(error, dim=-1, keepdim=True)
            error = error * torch.clamp(clip_m / length.clamp_min(1e-9), max=1.0)
        solved = torch.linalg.solve(gram.unsqueeze(-3), error.unsqueeze(-1)).squeeze(-1)
        return (jac.unsqueeze(-3).transpose(-1, -2) @ solved.unsqueeze(-1)).squeeze(-1)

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
    ik_steps: bool = False
    """Also the damped least-squares joint step toward each point (``features = "ik"``)."""
    ik_clip_m: float | None = None
    """And the step toward each point with the error shortened to this length [m] (``features = "ik"``:
    ``IK_NEAR_M``); None: not (a checkpoint from before the shortened step)."""

    @classmethod
    def for_inputs(cls, in_names: tuple[str, ...], chain: Chain, ik_steps: bool = False,
                   ik_clip_m: float | None = None) -> TcpFeatures:
        """Find the joints (``qK`` or ``qK_next``) and the points (``P_x, P_y, P_z``) among ``in_names``
        (inputs without a point, such as the IBC model's actions, get no IK steps)."""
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
        return cls(chain, tuple(joint_cols), tuple(points), tuple(names), ik_steps, ik_clip_m)

    @property
    def names(self) -> tuple[str, ...]:
        tcp = tuple(f"tcp{a}" for a in _AXES)
        relative = tuple(f"{p}_minus_tcp{a}" for p in self.point_names for a in _AXES)
        n = len(self.chain.joint_names)
        steps = tuple(f"{p}_ik_q{k + 1}" for p in self.point_names for k in range(n)) if self.ik_steps else ()
        near = tuple(f"{p}_ik_near_q{k + 1}" for p in self.point_names for k in range(n)) if self.ik_clip_m else ()
        return tcp + relative + steps + near

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """Features ``(..., 3 + 3·points [+ joints·points])`` of physical inputs ``(..., in)``."""
        q = x[..., list(self.joint_cols)]
        tcp = self.chain.tcp_position(q)
        parts = [tcp] + [x[..., list(cols)] - tcp for cols in self.point_cols]
        if self.ik_steps and self.point_cols:
            points = torch.stack([x[..., list(cols)] for cols in self.point_cols], dim=-2)
            parts.append(self.chain.ik_step(q, points).flatten(-2))
            if self.ik_clip_m:
                parts.append(self.chain.ik_step(q, points, self.ik_clip_m).flatten(-2))
        return torch.cat(parts, dim=-1)

    def to_dict(self) -> dict:
        return {"chain": self.chain.to_dict(), "joint_cols": list(self.joint_cols),
                "point_cols": [list(c) for c in self.point_cols], "point_names": list(self.point_names),
                "ik_steps": self.ik_steps, "ik_clip_m": self.ik_clip_m}

    @classmethod
    def from_dict(cls, d: dict) -> TcpFeatures:
        """Inverse of ``to_dict``; a checkpoint from before IK features (no ``ik_steps``) has none."""
        return cls(Chain.from_dict(d["chain"]), tuple(int(c) for c in d["joint_cols"]),
                   tuple(tuple(int(v) for v in c) for c in d["point_cols"]), tuple(d["point_names"]),
                   bool(d.get("ik_steps", False)), d.get("ik_clip_m"))


def robot_chain() -> Chain:
    """The chain of the robot the engine simulates (the derived URDF with its ``tcp`` link)."""
    from vrimit_tui.robot.model import robot_urdf_path

    return Chain.from_urdf(robot_urdf_path())
