"""The skeleton tracker's settings (``[services.<name>.tracker]``): the stride and the
settings of each stage."""

from __future__ import annotations

from typing import Annotated

import msgspec

from perception.skeleton.background import BackgroundSettings
from perception.skeleton.body_model import BodySettings
from perception.skeleton.gestures import GestureSettings
from perception.skeleton.joint_filter import JointFilterSettings
from perception.skeleton.people import PeopleSettings

__all__ = ["TrackerSettings"]


class TrackerSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The tracker (``[services.<name>.tracker]``).

    Attributes:
        stride: Take every ``stride``-th pixel of each row and column. 3: a 4 cm voxel
            still holds several pixels of a person at 4.5 m (Kinect v1): the error
            is no worse than at 2, for far fewer pixels; 4 loses the far frames of
            the real URFD recording (docs/bench.md, "Stride 3").
        robot_margin_m: Foreground within the arm's capsules grown by this is the robot.
        turn_speed_m_s: Walking faster than this, a person faces where they walk.
        background: Background model.
        people: Clustering and tracks.
        body: Body model fit.
        filter: Per-joint filters.
        gestures: Take/place detection.
    """

    stride: Annotated[int, msgspec.Meta(ge=1, le=16)] = 3
    robot_margin_m: float = 0.08
    turn_speed_m_s: float = 0.4
    background: BackgroundSettings = BackgroundSettings()
    people: PeopleSettings = PeopleSettings()
    body: BodySettings = BodySettings()
    filter: JointFilterSettings = JointFilterSettings()
    gestures: GestureSettings = GestureSettings()
