"""The take/place gestures scored against labelled intervals: on scripted arm motions
and on real recorded Kinect skeleton streams (tests and ``bench``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from perception.skeleton.gestures import (
    GestureDetector,
    GestureSettings,
    elbow_angles,
)
from sensors.kinect_recordings import SkeletonRecording, load_skeleton_recording

__all__ = [
    "GestureScore",
    "gestures_on_recording",
    "gestures_on_scripted",
    "lift_labels",
    "score_events",
    "scripted_gestures",
]

Array = NDArray[np.float64]


@dataclass
class GestureScore:
    """Events against labelled intervals."""

    true_positive: int = 0
    false_positive: int = 0
    labelled: int = 0
    found: int = 0
    events: list[_Event] = field(default_factory=list)

    @property
    def precision(self) -> float:
        n = self.true_positive + self.false_positive
        return self.true_positive / n if n else 1.0

    @property
    def recall(self) -> float:
        return self.found / self.labelled if self.labelled else 1.0

    def add(self, other: GestureScore) -> None:
        self.true_positive += other.true_positive
        self.false_positive += other.false_positive
        self.labelled += other.labelled
        self.found += other.found
        self.events += other.events


class _Event(Protocol):
    """A gesture event as scoring reads it (a detector's, or a ``GestureEvent``)."""

    @property
    def stamp_ns(self) -> int: ...

    @property
    def gesture(self) -> str: ...


def score_events(
    events: Sequence[_Event], labels: list[tuple[str, float, float]], slack_s: float = 0.5
) -> GestureScore:
    """An event is right if a label of its gesture covers its time (with ``slack_s``);
    a label is found if at least one right event falls in it."""
    sc = GestureScore(labelled=len(labels), events=list(events))
    hit = [False] * len(labels)
    for e in events:
        t = e.stamp_ns / 1e9
        ok = False
        for i, (g, a, b) in enumerate(labels):
            if g == e.gesture and a - slack_s <= t <= b + slack_s:
                ok, hit[i] = True, True
        sc.true_positive += ok
        sc.false_positive += not ok
    sc.found = sum(hit)
    return sc


def _arm_pose(pose: dict[str, Array], side: str, bend_deg: float, elev_deg: float) -> None:
    """Set one arm: upper arm raised ``elev_deg`` forward from hanging, elbow bent
    ``bend_deg`` further up (the standing pose faces +x, z up)."""
    s = pose[f"shoulder_{side}"]
    up_len = float(np.linalg.norm(pose[f"elbow_{side}"] - s))
    fore_len = float(np.linalg.norm(pose[f"wrist_{side}"] - pose[f"elbow_{side}"]))
    hand_len = float(np.linalg.norm(pose[f"hand_{side}"] - pose[f"wrist_{side}"]))

    def direction(deg: float) -> Array:
        r = np.radians(deg)
        return np.array([np.sin(r), 0.0, -np.cos(r)])

    e = s + up_len * direction(elev_deg)
    fd = direction(elev_deg + bend_deg)
    pose[f"elbow_{side}"] = e
    pose[f"wrist_{side}"] = e + fore_len * fd
    pose[f"hand_{side}"] = e + (fore_len + hand_len) * fd


def scripted_gestures(
    seed: int = 0,
) -> tuple[list[tuple[float, dict[str, Array]]], list[tuple[str, float, float]]]:
    """A scripted sequence at 30 Hz: standing, walking (arms swinging), take poses
    (elbow at 90 deg) and place poses (arm stretched out forward), with joint noise;
    returns the frames and the labelled intervals."""
    from kinematics.body import standing_pose

    rng = np.random.default_rng(seed)
    frames: list[tuple[float, dict[str, Array]]] = []
    labels: list[tuple[str, float, float]] = []
    t = 0.0
    script = ["stand", "walk", "take", "stand", "place", "walk", "take", "walk", "place"] * 2
    for k, seg in enumerate(script):
        dur = 2.0 if seg == "walk" else 1.2
        side = ("right", "left")[k % 2]
        start = t
        while t < start + dur:
            pose = standing_pose()
            ph = 2 * np.pi * 0.9 * t
            if seg == "walk":
                pose = {n: p + np.array([0.8 * t, 0.0, 0.0]) for n, p in pose.items()}
                _arm_pose(pose, "left", 20 + 10 * np.sin(ph), 25 * np.sin(ph))
                _arm_pose(pose, "right", 20 - 10 * np.sin(ph), -25 * np.sin(ph))
            elif seg == "take":
                _arm_pose(pose, side, 90 + 8 * np.sin(ph), 10 + 10 * np.sin(ph))
            elif seg == "place":
                _arm_pose(pose, side, 5 + 5 * np.sin(ph), 80 + 10 * np.sin(ph))
            noisy = {n: p + rng.normal(0, 0.015, 3) for n, p in pose.items()}
            frames.append((t, noisy))
            t += 1 / 30
        if seg in ("take", "place"):
            labels.append((seg, start, t))
    return frames, labels


def gestures_on_scripted(settings: GestureSettings | None = None, seed: int = 0) -> GestureScore:
    """Precision/recall of the detector on :func:`scripted_gestures`."""
    frames, labels = scripted_gestures(seed)
    det = GestureDetector(settings or GestureSettings())
    events = [e for t, j in frames for e in det.step(int(t * 1e9), 1, j)]
    return score_events(events, labels)


def lift_labels(
    rec: SkeletonRecording, stretched_max_bend_deg: float | None = 35.0
) -> list[tuple[str, float, float]]:
    """Labelled *place* intervals of an MSRC-12 G1 stream ("lift outstretched arms",
    Start system), seconds from its first frame.

    The MSRC-12 label files (.tagstream) are not in ../shared/data, so the labels are
    made here from the recorded joints: a *lift* is both hands above the head for 0.3 s
    or more. A lift is a labelled *place* ([HRI-3D]'s stretched arm) when the median
    elbow bend of both arms over it is at most ``stretched_max_bend_deg``; a lift with
    the elbows bent more (subject p21: 38-80 deg) is neither gesture, so any event in
    it is wrong. ``None``: every lift is a *place* whatever the arms do. *Take* is
    never labelled. Kinect skeleton space: +y is up.
    """
    names = rec.joint_names
    present = rec.person_present()
    pos = rec.positions_m
    head, hl, hr = (names.index(n) for n in ("head", "hand_left", "hand_right"))
    above = present & (pos[:, hl, 1] > pos[:, head, 1]) & (pos[:, hr, 1] > pos[:, head, 1])
    up = np.array([0.0, 1.0, 0.0])

    def bend(f: int, side: str) -> float:
        sh, el, wr = (pos[f, names.index(f"{n}_{side}")] for n in ("shoulder", "elbow", "wrist"))
        return elbow_angles(sh, el, wr, up)[0]

    t = rec.t_ns / 1e9
    labels: list[tuple[str, float, float]] = []
    i = 0
    while i < len(above):
        if above[i]:
            j = i
            while j + 1 < len(above) and above[j + 1]:
                j += 1
            if t[j] - t[i] >= 0.3:
                worst = max(
                    float(np.median([bend(f, side) for f in range(i, j + 1)]))
                    for side in ("left", "right")
                )
                if stretched_max_bend_deg is None or worst <= stretched_max_bend_deg:
                    labels.append(("place", float(t[i]), float(t[j])))
            i = j + 1
        else:
            i += 1
    return labels


def gestures_on_recording(
    path: Path,
    settings: GestureSettings | None = None,
    stretched_max_bend_deg: float | None = 35.0,
) -> GestureScore:
    """The detector on an MSRC-12 G1 stream, scored against :func:`lift_labels`."""
    rec = load_skeleton_recording(path)
    names, pos = rec.joint_names, rec.positions_m
    det = GestureDetector(settings or GestureSettings(), up=np.array([0.0, 1.0, 0.0]))
    events = []
    for f in np.nonzero(rec.person_present())[0]:
        joints = {n: pos[f, k] for k, n in enumerate(names) if rec.confidence[f, k] > 0}
        events += det.step(int(rec.t_ns[f]), 1, joints)
    return score_events(events, lift_labels(rec, stretched_max_bend_deg))


# --- real depth -------------------------------------------------------------------
#: URFD fall-01 frames in which the person only walks (the fall starts near frame 70:
#: the head drops from there on).
