"""``hricell gestures FILE...``: the take/place gestures found in recorded skeleton
streams, with precision and recall where the file has labels."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``gestures`` to the CLI."""
    p = sub.add_parser(
        "gestures",
        help="list the take/place gestures in recorded skeleton streams (Kinect files, MCAP)",
    )
    p.add_argument("files", nargs="+", type=Path)
    p.add_argument(
        "--up",
        type=_up,
        default=(0.0, 0.0, 1.0),
        help="a recording's up in its skeletons' frame, x,y,z (default 0,0,1: the base "
        "frame; Kinect files are +y up)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")


def _event_json(t: float, stream: str, e: Any) -> dict[str, Any]:
    return {
        "t_s": round(t, 3),
        "stream": stream,
        "track_id": e.track_id,
        "gesture": e.gesture,
        "hand": e.hand,
        "elbow_angle_deg": round(e.elbow_angle_deg, 1),
    }


def _up(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not x,y,z") from None
    return x, y, z


def run(args: argparse.Namespace) -> int:
    """Run ``hricell gestures``; 0 done (a file it cannot read: main prints it, 2)."""
    from tools.gestures.find import find_gestures

    results = [find_gestures(path, up=args.up) for path in args.files]
    if args.json:
        print(
            json.dumps(
                [
                    {
                        "file": r.path,
                        "frames": r.frames,
                        "duration_s": round(r.duration_s, 2),
                        "events": [_event_json(t, s, e) for t, s, e in r.events],
                        "labels": r.labels,
                        "precision": r.precision,
                        "recall": r.recall,
                    }
                    for r in results
                ],
                indent=1,
            )
        )
        return 0
    for r in results:
        print(
            f"{r.path}: {r.frames} frames over {r.duration_s:.1f} s: "
            f"{r.count('take')} takes, {r.count('place')} places"
        )
        for t, stream, e in r.events:
            where = f" {stream}" if stream != "kinect" else ""
            print(
                f"  {t:7.2f} s{where} track {e.track_id}: {e.gesture:5s} {e.hand:5s} "
                f"(elbow {e.elbow_angle_deg:.0f} deg)"
            )
        if r.labels is not None and r.score is not None:
            print(
                f"  labels ({r.label_source}): {len(r.labels)}; precision "
                f"{r.score.precision:.2f}, recall {r.score.recall:.2f} ({r.score.found}/"
                f"{len(r.labels)} found, {r.score.false_positive} events outside them)"
            )
    return 0
