"""View bypass: the renderer, not the game, turns the newest sensor pose into view parameters.

The game hands the renderer a *view generator*: a callable from a sensor pose to the eye poses
of both eyes. The renderer samples the tracker once at render start and calls the generator
with that sample, so the view is as fresh as the render start rather than the simulation
start. A generator is an immutable object holding only its own parameters (frozen
dataclasses here): it references no game state, so game and renderer threads never race on it.

Generators here:

* :class:`HeadNeckModel`: the eyes sit on a head that turns about a neck pivot; the eye
  centre is offset from the pivot (up and forward, in head axes) and so moves with orientation,
  the two eyes are half an IPD either side of it. Orientation-only trackers get positional
  parallax from head turns; with a positional tracker the sample's position is the neck pivot.
* :class:`FixedView`: ignores the sensor (cut scenes, a dead player).
* :class:`DeltaView`: the article's minimal form: the game's own view, corrected by the head's
  motion between the game's input sample and the newest one.

All poses are world from eye / head, OpenXR axes (+X right, +Y up, -Z forward), metres.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol

import numpy as np

from devices.pose import Pose, rotate_vector
from devices.samples import PoseSample, Vec3
from warp.errors import WarpError
from warp.eye import IPD_M, eye_pose

__all__ = [
    "ViewParams",
    "ViewGenerator",
    "HeadNeckModel",
    "FixedView",
    "DeltaView",
    "bypass_view",
    "as_pose",
]

SensorPose = PoseSample | Pose
"""What a generator takes: a tracker sample (with its time) or a bare pose."""


@dataclass(frozen=True)
class ViewParams:
    """What the renderer draws with: world-from-eye poses of the left and right eye, the head
    pose they derive from, the sensor time they reflect (ns, None when unknown), and the
    world poses of models attached to the head (by name)."""

    left: Pose
    right: Pose
    head: Pose
    sensor_t_ns: int | None = None
    attached: Mapping[str, Pose] = field(default_factory=lambda: MappingProxyType({}))

    @property
    def eyes(self) -> tuple[Pose, Pose]:
        """(left, right)."""
        return self.left, self.right


class ViewGenerator(Protocol):
    """Sensor pose → view parameters; must not read or write game state."""

    def __call__(self, sensor: SensorPose, /) -> ViewParams: ...


def as_pose(sensor: SensorPose, default_position: Vec3 = (0.0, 0.0, 0.0)) -> tuple[Pose, int | None, bool]:
    """(pose, t_ns or None, has_position) of a PoseSample or a Pose."""
    if isinstance(sensor, Pose):
        return sensor, None, True
    if isinstance(sensor, PoseSample):
        has_pos = sensor.position is not None
        return Pose(sensor.orientation, sensor.position if has_pos else default_position), int(sensor.t_ns), has_pos
    raise WarpError("view generator", f"needs a PoseSample or a Pose, got {type(sensor).__name__}")


def _compose(a: Pose, b: Pose) -> Pose:
    """a ∘ b (apply b, then a)."""
    r = a.rotation * b.rotation
    p = np.add(rotate_vector(a.orientation, b.position), a.position)
    return Pose(tuple(r.as_quat()), tuple(p))


def _freeze(attached: Mapping[str, Pose]) -> Mapping[str, Pose]:
    for name, pose in attached.items():
        if not isinstance(pose, Pose):
            raise WarpError("view generator", f"attached model {name!r} needs a Pose, got {type(pose).__name__}")
    return MappingProxyType(dict(attached))


@dataclass(frozen=True)
class HeadNeckModel:
    """Eyes on a head that pivots about the neck.

    ``neck_to_eyes_m``: from the neck pivot to the point midway between the eyes, in head axes
    (default 7.5 cm up, 8 cm forward). ``ipd_m``: interpupillary distance. ``neck_position_m``:
    the pivot in the world, used for orientation-only samples and bare orientations given as a
    Pose (its position is taken as the pivot); a PoseSample with a position is the head itself.
    ``attached``: models fixed to the head, head-from-model poses.
    """

    ipd_m: float = IPD_M
    neck_to_eyes_m: Vec3 = (0.0, 0.075, -0.08)
    neck_position_m: Vec3 = (0.0, -0.075, 0.08)  # so that the identity pose puts the eyes at the origin
    attached: Mapping[str, Pose] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (0.0 <= self.ipd_m < 0.2) or not np.isfinite(self.ipd_m):
            raise WarpError("head/neck model", f"ipd_m must be in [0, 0.2) metres, got {self.ipd_m}")
        for name in ("neck_to_eyes_m", "neck_position_m"):
            v = getattr(self, name)
            if len(v) != 3 or not np.isfinite(v).all():
                raise WarpError("head/neck model", f"{name} must be 3 finite numbers, got {v}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        object.__setattr__(self, "attached", _freeze(self.attached))

    def __call__(self, sensor: SensorPose, /) -> ViewParams:
        tracked, t_ns, has_pos = as_pose(sensor, self.neck_position_m)
        if has_pos and isinstance(sensor, PoseSample):
            head = tracked  # a positional tracker measures the head itself: no model needed
        else:
            centre = np.add(tracked.position, rotate_vector(tracked.orientation, self.neck_to_eyes_m))
            head = Pose(tracked.orientation, tuple(centre))
        left, right = eye_pose(head, 0, self.ipd_m), eye_pose(head, 1, self.ipd_m)
        attached = {name: _compose(head, rel) for name, rel in self.attached.items()}
        return ViewParams(left, right, head, t_ns, MappingProxyType(attached))


@dataclass(frozen=True)
class FixedView:
    """Ignores the sensor: the same view whatever the head does (cut scene, dead player)."""

    head: Pose
    ipd_m: float = IPD_M

    @classmethod
    def from_view(cls, view: ViewParams) -> "FixedView":
        ipd = float(np.linalg.norm(np.subtract(view.right.position, view.left.position)))
        return cls(view.head, ipd)

    def __call__(self, sensor: SensorPose, /) -> ViewParams:
        _, t_ns, _ = as_pose(sensor)
        left, right = eye_pose(self.head, 0, self.ipd_m), eye_pose(self.head, 1, self.ipd_m)
        return ViewParams(left, right, self.head, t_ns)


@dataclass(frozen=True)
class DeltaView:
    """The game's view, corrected by how the head moved since the game sampled it.

    ``game_view``: what the game computed from the head pose ``game_head`` (world from head).
    Called with a newer sample, every pose of the view is moved by newest ∘ game_head⁻¹ (a
    world-space delta). Orientation-only samples correct orientation only.
    """

    game_view: ViewParams
    game_head: Pose

    def __call__(self, sensor: SensorPose, /) -> ViewParams:
        newest, t_ns, has_pos = as_pose(sensor, self.game_head.position)
        inv_old = self.game_head.rotation.inv()
        d_rot = newest.rotation * inv_old
        old_p = np.asarray(self.game_head.position)
        new_p = np.asarray(newest.position) if has_pos else old_p

        def moved(p: Pose) -> Pose:
            pos = d_rot.apply(np.asarray(p.position) - old_p) + new_p
            return Pose(tuple((d_rot * p.rotation).as_quat()), tuple(pos))

        attached = {k: moved(v) for k, v in self.game_view.attached.items()}
        return ViewParams(moved(self.game_view.left), moved(self.game_view.right), moved(self.game_view.head), t_ns, MappingProxyType(attached))


def bypass_view(generator: ViewGenerator, sample_pose: Callable[[int], SensorPose], render_start_ns: int) -> ViewParams:
    """What the renderer does at render start: sample the newest pose for ``render_start_ns``
    (``sample_pose`` is the tracker's latest-pose query, e.g. a pose history lookup) and run
    the game's generator on it. ``render_start_ns`` is passed in, never read from a clock."""
    if not callable(generator):
        raise WarpError("view bypass", f"the view generator must be callable, got {type(generator).__name__}")
    view = generator(sample_pose(int(render_start_ns)))
    if not isinstance(view, ViewParams):
        raise WarpError("view bypass", f"the view generator returned {type(view).__name__}, not ViewParams")
    return view

