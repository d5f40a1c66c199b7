"""One benchmark part in a fresh interpreter, so no part measures in the state another left.

``hricell bench`` runs each part this way (``--profile`` excepted: the profiler has to be
in the part's own process). Run in the one process, the pipeline part would come after
the others have grown the bench process (memory, threads), and its player runs in that
process: every process of the pipeline then uses more CPU for the same frames than in a
run of the part alone (docs/bench.md, "Each part in its own interpreter").

The child runs ``python -m tools.bench.isolated PART --out FILE [--quick] [--long]
[--profile-dir DIR]`` and writes the part's metrics to FILE as JSON, notes and goals
included; :func:`run_isolated` reads them back into the parent's report. A part that
fails fails the run, with its exit code and the end of its output.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric

__all__ = ["BenchPartError", "main", "metrics_from_json", "metrics_to_json", "run_isolated"]


class BenchPartError(RuntimeError):
    """A part run in its own process failed.

    Attributes:
        part: The part's name.
        returncode: The child's exit code.
    """

    def __init__(self, part: str, returncode: int, tail: str) -> None:
        super().__init__(f"bench part {part} failed (exit code {returncode}): {tail}")
        self.part = part
        self.returncode = returncode


def _number(x: float | None) -> float | str | None:
    # JSON has no NaN or infinity: they travel as strings.
    if x is None or math.isfinite(x):
        return x
    return repr(x)


def _float(x: float | str | None) -> float | None:
    return float(x) if x is not None else None


def metrics_to_json(metrics: list[Metric]) -> str:
    """``metrics`` as JSON, everything a :class:`Metric` holds (NaN and infinity kept)."""
    return json.dumps(
        [
            {
                "name": m.name,
                "value": _number(m.value),
                "unit": m.unit,
                "goal": None
                if m.goal is None
                else {"limit": m.goal.limit, "higher_is_better": m.goal.higher_is_better},
                "note": m.note,
                "baseline": _number(m.baseline),
            }
            for m in metrics
        ],
        allow_nan=False,
    )


def metrics_from_json(text: str) -> list[Metric]:
    """The metrics :func:`metrics_to_json` wrote."""
    out = []
    for d in json.loads(text):
        goal = d["goal"]
        value = _float(d["value"])
        assert value is not None
        out.append(
            Metric(
                name=d["name"],
                value=value,
                unit=d["unit"],
                goal=None if goal is None else Goal(goal["limit"], goal["higher_is_better"]),
                note=d["note"],
                baseline=_float(d["baseline"]),
            )
        )
    return out


def run_isolated(part: str, report: BenchReport, opts: BenchOptions) -> None:
    """Run ``part`` in a child interpreter and add its metrics to ``report``.

    Raises:
        BenchPartError: The child failed (its stderr went to ours as it ran).
    """
    with tempfile.TemporaryDirectory(prefix=f"hricell-bench-{part}-") as tmp:
        out = Path(tmp) / "metrics.json"
        cmd = [sys.executable, "-m", "tools.bench.isolated", part, "--out", str(out)]
        cmd += ["--quick"] * opts.quick + ["--long"] * opts.long
        if opts.profile_dir is not None:
            cmd += ["--profile-dir", str(opts.profile_dir)]
        # The part's progress goes to our stderr as it runs; its table is ours to print.
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False)
        if proc.returncode != 0 or not out.exists():
            raise BenchPartError(part, proc.returncode, proc.stdout[-500:])
        for m in metrics_from_json(out.read_text()):
            report.add(m)


def main(argv: list[str] | None = None) -> int:
    """The child's entry point."""
    from tools.bench import PARTS, load_part

    p = argparse.ArgumentParser(prog="python -m tools.bench.isolated")
    p.add_argument("part", choices=sorted(PARTS))
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--long", action="store_true")
    p.add_argument("--profile-dir", type=Path)
    args = p.parse_args(argv)
    report = BenchReport()
    opts = BenchOptions(quick=args.quick, long=args.long, profile_dir=args.profile_dir)
    load_part(args.part)(report, opts)
    args.out.write_text(metrics_to_json(report.metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
