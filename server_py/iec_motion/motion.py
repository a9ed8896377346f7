"""The Motion: a skeleton plus frames of channel values, as a BVH file holds them.

A Motion keeps the channels exactly as the file lists them (per-joint Euler orders, any
subset of channels), so that writing it back gives the same file. Everything else
(rotations, world positions) is derived from the channel values on demand.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from . import rotations as rot
from .kinematics import positions_from_channels

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
VALID_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS
_VALID = frozenset(VALID_CHANNELS)


@dataclass(eq=False)
class Motion:
    name: str
    joint_names: list[str]
    parents: np.ndarray  # (J,) int64, -1 for a root; parents come before children
    offsets: np.ndarray  # (J, 3) float64, file units
    is_end_site: np.ndarray  # (J,) bool
    channels: list[tuple[str, ...]]  # per joint, in file order; () for End Sites
    frame_time: float  # seconds per frame, as written
    values: np.ndarray  # (F, C) float64, channel values in file column order
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        self.is_end_site = np.asarray(self.is_end_site, dtype=bool)
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.ndim != 2:
            self.values = self.values.reshape(len(self.values), -1)
        n = len(self.joint_names)
        for what, arr in (
            ("parents", self.parents),
            ("offsets", self.offsets),
            ("is_end_site", self.is_end_site),
        ):
            if len(arr) != n:
                raise ValueError(f"{what} has {len(arr)} entries for {n} joints")
        if len(self.channels) != n:
            raise ValueError(f"channels has {len(self.channels)} entries for {n} joints")
        # One set operation over every channel (a library of 3,000 motions makes 3,000
        # of these at every start); the joint is looked for only when one is wrong.
        if not _VALID.issuperset(itertools.chain.from_iterable(self.channels)):
            for name, chans in zip(self.joint_names, self.channels, strict=True):
                bad = [c for c in chans if c not in _VALID]
                if bad:
                    raise ValueError(f"joint {name!r} has unknown channels {bad}")
        if self.values.shape[1] != self.num_channels:
            raise ValueError(
                f"values have {self.values.shape[1]} columns, the channels need {self.num_channels}"
            )
        if not self.frame_time > 0:
            raise ValueError(f"frame_time must be positive, got {self.frame_time}")

    # ------------------------------------------------------------------ layout

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        return self.num_frames * self.frame_time

    @cached_property
    def channel_start(self) -> np.ndarray:
        """(J,) column of each joint's first channel."""
        sizes = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)

    @cached_property
    def _position_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(joints, axes, columns) of every position channel, in file order."""
        cols = [
            (j, axis, c) for j in range(self.num_joints) for c, axis in self.position_columns(j)
        ]
        arr = np.array(cols, dtype=np.int64).reshape(-1, 3)
        return arr[:, 0], arr[:, 1], arr[:, 2]

    def rotation_order(self, joint: int) -> str:
        """The joint's rotation axes in listed order, e.g. "ZYX"; "" if it has none."""
        return "".join(c[0] for c in self.channels[joint] if c in ROTATION_CHANNELS)

    def rotation_columns(self, joint: int) -> list[int]:
        start = int(self.channel_start[joint])
        return [start + i for i, c in enumerate(self.channels[joint]) if c in ROTATION_CHANNELS]

    def position_columns(self, joint: int) -> list[tuple[int, int]]:
        """(value column, axis 0..2) pairs of the joint's position channels."""
        start = int(self.channel_start[joint])
        return [
            (start + i, POSITION_CHANNELS.index(c))
            for i, c in enumerate(self.channels[joint])
            if c in POSITION_CHANNELS
        ]

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r} in {self.name!r}") from None

    def children(self, joint: int) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.parents == joint)]

    # --------------------------------------------------------------- rotations

    def _rotation_groups(self) -> dict[str, list[int]]:
        groups: dict[str, list[int]] = {}
        for j in range(self.num_joints):
            order = self.rotation_order(j)
            if order:
                groups.setdefault(order, []).append(j)
        return groups

    def _angles(self, joints: list[int]) -> np.ndarray:
        cols = np.array([self.rotation_columns(j) for j in joints], dtype=np.int64)
        return self.values[:, cols]  # (F, n, k)

    def local_rotation_matrices(self) -> np.ndarray:
        """(F, J, 3, 3) local rotations; identity where a joint has no rotation channel."""
        out = np.broadcast_to(np.eye(3), (self.num_frames, self.num_joints, 3, 3)).copy()
        for order, joints in self._rotation_groups().items():
            angles = self._angles(joints)
            if len(order) == 3:
                out[:, joints] = rot.euler_to_matrix(angles, order)
            else:
                m = out[:, joints]
                for k, axis in enumerate(order):
                    m = m @ rot._elementary(axis, np.deg2rad(angles[..., k]))
                out[:, joints] = m
        return out

    def local_rotations(self) -> np.ndarray:
        """(F, J, 4) local rotations as quaternions (x, y, z, w)."""
        out = np.zeros((self.num_frames, self.num_joints, 4))
        out[..., 3] = 1.0
        for order, joints in self._rotation_groups().items():
            angles = self._angles(joints)
            if len(order) == 3:
                out[:, joints] = rot.euler_to_quat(angles, order)
            else:
                padded, full = _pad_order(order, angles)
                out[:, joints] = rot.euler_to_quat(padded, full)
        return out

    def local_translations(self) -> np.ndarray:
        """(F, J, 3) each joint's offset from its parent; position channels replace the
        matching OFFSET components (as Blender, BVHView and bvhio read them)."""
        out = np.broadcast_to(self.offsets, (self.num_frames, self.num_joints, 3)).copy()
        joints, axes, cols = self._position_map
        out[:, joints, axes] = self.values[:, cols]
        return out

    def positions(self) -> np.ndarray:
        """(F, J, 3) world positions in file units, End Sites included."""
        return positions_from_channels(self.parents, self.offsets, self.channels, self.values)

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions from OFFSETs alone (no rotations, root at the origin)."""
        out = np.zeros((self.num_joints, 3))
        for j, p in enumerate(self.parents):
            out[j] = self.offsets[j] if p < 0 else out[p] + self.offsets[j]
        return out

    # ------------------------------------------------------------- new motions

    def with_values(self, values: np.ndarray, **changes: object) -> Motion:
        return replace(self, values=np.array(values, dtype=np.float64), **changes)  # type: ignore[arg-type]

    def slice_frames(self, start: int, stop: int | None = None) -> Motion:
        return self.with_values(self.values[start:stop])

    def with_pose(
        self,
        rotations: np.ndarray,
        translations: np.ndarray | None = None,
        frame_time: float | None = None,
    ) -> Motion:
        """A Motion on this skeleton with new local rotations (F, J, 4) and, optionally,
        new local translations (F, J, 3) for the joints that have position channels.

        Rotations are written back in each joint's own Euler order, unwrapped over time
        so that the channels stay continuous.
        """
        rotations = np.asarray(rotations, dtype=np.float64)
        frames = rotations.shape[0]
        if rotations.shape[1:] != (self.num_joints, 4):
            raise ValueError(
                f"rotations must have shape (frames, {self.num_joints}, 4), got {rotations.shape}"
            )
        values = np.zeros((frames, self.num_channels))
        if frames == self.num_frames:
            values[:] = self.values
        for order, joints in self._rotation_groups().items():
            full = order if len(order) == 3 else _pad_order(order, None)[1]
            angles = rot.quat_to_euler(rotations[:, joints], full)[..., : len(order)]
            angles = rot.unwrap_degrees(angles, axis=0)
            cols = np.array([self.rotation_columns(j) for j in joints], dtype=np.int64)
            values[:, cols] = angles
        moved, axes, columns = self._position_map
        if translations is not None:
            values[:, columns] = np.asarray(translations)[:, moved, axes]
        elif frames != self.num_frames:
            values[:, columns] = self.offsets[moved, axes]
        return replace(
            self,
            values=values,
            frame_time=self.frame_time if frame_time is None else float(frame_time),
        )


def _pad_order(order: str, angles: np.ndarray | None) -> tuple[np.ndarray, str]:
    """Extend a partial rotation order (one or two axes) to three, the extra ones at 0."""
    full = order + "".join(a for a in "XYZ" if a not in order)
    if angles is None:
        return np.zeros(0), full
    padded = np.zeros(angles.shape[:-1] + (3,))
    padded[..., : len(order)] = angles
    return padded, full
