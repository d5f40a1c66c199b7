"""``hricell gestures`` on the real recorded streams in ../shared/data: MSRC-12's G1
lifts scored against the labels made from their joints, the Labanotation clips'
events listed (no labels), and an MCAP recording's Skeletons stream read the same way."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bus import Codec, RawSample, encoding_for
from bus.mcap_writer import McapRecorder
from sensors.kinect_recordings import load_skeleton_recording
from services.skeleton_player.core import SkeletonPlayerCore, SkeletonPlayerSettings
from tools.gestures import find_gestures

from ..conftest import REPO_ROOT, SHARED_DATA

MSRC = SHARED_DATA / "msrc12_kinectv1"
LABAN = SHARED_DATA / "labanotation_kinectv2"


@pytest.fixture
def msrc() -> list[Path]:
    files = sorted(MSRC.glob("P1_1_1_*.csv"))
    if not files:
        pytest.skip(f"{MSRC} is absent: no MSRC-12 streams to find gestures in")
    return files


def test_the_cli_scores_msrc12_lifts_and_lists_laban_clips(msrc: list[Path]) -> None:
    laban = sorted(LABAN.glob("Ges*.csv"))
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "gestures", *map(str, msrc + laban), "--json"],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    got = {Path(f["file"]).stem: f for f in json.loads(r.stdout)}
    # the stretched-arm lifts: every one found, by both hands, nothing outside them
    for name in ("P1_1_1_p06", "P1_1_1_p19", "P1_1_1_p22"):
        f = got[name]
        assert (f["precision"], f["recall"], len(f["labels"])) == (1.0, 1.0, 10), name
        assert {e["gesture"] for e in f["events"]} == {"place"}
    # p21 lifts with bent elbows (no label): what it fires is wrong by the labels
    assert got["P1_1_1_p21"]["labels"] == [] and got["P1_1_1_p21"]["precision"] == 0.0
    # the Labanotation clips have no labels: their events are listed, unscored
    for path in laban:
        assert got[path.stem]["labels"] is None and got[path.stem]["precision"] is None
    text = subprocess.run(
        [sys.executable, "-m", "tools.cli", "gestures", str(msrc[0])],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    ).stdout  # fmt: skip
    assert "20 places" in text and "precision 1.00, recall 1.00" in text


def test_a_recordings_skeleton_stream_gives_the_kinect_files_gestures(
    msrc: list[Path], tmp_path: Path
) -> None:
    rec = load_skeleton_recording(msrc[0])
    player = SkeletonPlayerCore(rec, SkeletonPlayerSettings(file=str(msrc[0])))
    codec = Codec()
    path = tmp_path / "played.mcap"
    w = McapRecorder(path)
    t0 = 1_700_000_000_000_000_000
    for i in player.frames:
        msg = player.message(i, t0 + int(rec.t_ns[i]))
        w.write(
            RawSample(
                "hricell/t/human/skeletons",
                codec.encode(msg),
                encoding_for(type(msg)),
                msg.stamp_ns,
            )
        )
    w.close()
    from_file = find_gestures(msrc[0])
    # the player's frame is the sensor's: +y up
    from_mcap = find_gestures(path, up=(0.0, 1.0, 0.0))
    assert from_mcap.frames == from_file.frames
    assert [(round(t, 3), e.gesture, e.hand) for t, _s, e in from_mcap.events] == [
        (round(t, 3), e.gesture, e.hand) for t, _s, e in from_file.events
    ]
    assert from_mcap.labels is None  # a recording has no labels
