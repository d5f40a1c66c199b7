"""``hricell bench skeleton``: accuracy against the simulator's truth, detection on real
depth, gesture precision/recall, and frames per second on one core with the per-stage
breakdown, for 1 and 3 people. Baseline in the same run: the body template placed on
the blob without the fit (what the fit adds).

One person's accuracy covers two walks: an MSRC-12 recording walking slowly in, and
the demo's person coming in twice (``evaluate.sim_two_visits``: the background learned
while they stand at the far end, which keeps them there; a returning person is found
again on what sticks out of that model), scored on both visits."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from configs import CONFIGS_DIR
from perception.skeleton.body_model import KINECT_V1
from perception.skeleton.core import TrackerSettings
from perception.skeleton.people import PeopleSettings
from tools.bench.clusters_evaluate import captured_clouds, compare_with_open3d, import_rss_mb
from tools.bench.framework import BenchOptions, BenchReport, Goal, Metric
from tools.bench.gesture_evaluate import gestures_on_recording, gestures_on_scripted
from tools.bench.real_depth_evaluate import run_on_real
from tools.bench.skeleton_evaluate import HANDS, SimAccuracy, run_on_sim, sim_people, sim_two_visits

__all__ = ["run"]

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = CONFIGS_DIR
DATA = ROOT.parent / "shared" / "data"
#: The MSRC-12 recordings are Kinect v1: its joint definitions (pelvis, "Spine").
V1 = TrackerSettings(body=KINECT_V1)


def _fps(acc: SimAccuracy) -> tuple[float, dict[str, float]]:
    frames = [f for f in acc.results[5:] if f.people]
    stages = {k: float(np.mean([f.stage_s[k] for f in frames])) for k in frames[0].stage_s}
    return 1.0 / sum(stages.values()), stages


def _open3d(report: BenchReport, clouds: list[np.ndarray], s: PeopleSettings) -> None:
    """The compiled voxel grid and DBSCAN against open3d's on the 3-people run's clouds."""
    try:
        c = compare_with_open3d(clouds, s)
    except ImportError as exc:  # open3d is the bench extra's
        report.add(Metric("skeleton.clusters_skipped", 1.0, "flag", note=f"open3d: {exc}"))
        return
    report.add(
        Metric(
            "skeleton.clusters_ms",
            c.ours_ms,
            "ms",
            note=f"voxels + DBSCAN of a foreground cloud as the tracker runs them (4 cm voxels,"
            f" DBSCAN on the 8 cm grid), median of {c.clouds} clouds of the 3-people run "
            f"({c.points_median:.0f} points); baseline open3d's voxel_down_sample + "
            f"cluster_dbscan on the voxels; ours that way {c.ours_plain_ms:.3f} ms, the same "
            f"voxels in {c.same_voxels}/{c.clouds}, clusters in {c.same_clusters}/{c.clouds}; "
            f"importing open3d adds {import_rss_mb('open3d'):.0f} MB to a process",
            baseline=c.open3d_ms,
        )
    )


def run(report: BenchReport, opts: BenchOptions) -> None:
    """Add the skeleton tracker metrics to ``report``."""
    quick = opts.quick
    if not DATA.is_dir():
        report.add(Metric("skeleton.skipped", 1.0, "flag", note=f"{DATA} is absent"))
        return
    seconds = 4.0 if quick else 8.0
    one = run_on_sim(CONFIGS, sim_people(DATA, 1), seconds, V1, keep_frames=True)
    # The demo's person (its body, walk and camera rate: its default body settings, not
    # Kinect v1's), the background learned with them in view: two visits.
    visits = sim_two_visits()

    def demo(settings: TrackerSettings) -> SimAccuracy:
        return run_on_sim(
            CONFIGS, visits.people, visits.seconds, settings, learn_background=True, fps=15.0
        )

    again = demo(TrackerSettings())
    both = SimAccuracy.pooled(one, again)
    first_m, second_m = again.mpjpe(to_s=visits.split_s), again.mpjpe(from_s=visits.split_s)
    per_joint = ", ".join(f"{k} {v * 100:.1f}" for k, v in one.per_joint().items())
    note = (
        f"1 person: an MSRC-12 walk ({one.matched}/{one.expected} frames at 1.5-3.5 m "
        f"matched, MPJPE {one.mpjpe():.4f} m, cm: {per_joint}) and the demo's two visits "
        f"({again.matched}/{again.expected} matched, first {first_m:.4f} m, second "
        f"{second_m:.4f} m), pooled"
    )
    report.add(
        Metric(
            "skeleton.mpjpe_hands_m",
            both.mpjpe(HANDS),
            "m",
            goal=Goal(0.10),
            note=f"hands (MSRC-12 walk {one.mpjpe(HANDS):.4f} m, two visits "
            f"{again.mpjpe(HANDS):.4f} m)",
        )
    )
    # On the MSRC-12 walk only: without the fit the template does not keep up with the
    # demo's walker (it is matched in few of its frames).
    base = run_on_sim(
        CONFIGS,
        sim_people(DATA, 1),
        seconds,
        TrackerSettings(body=msgspec.structs.replace(KINECT_V1, iterations=0, init_iterations=0)),
    )
    report.add(
        Metric(
            "skeleton.mpjpe_m",
            both.mpjpe(),
            "m",
            goal=Goal(0.05),
            note=note + "; baseline the template without the fit (the MSRC-12 walk)",
            baseline=base.mpjpe(),
        )
    )
    report.add(
        Metric(
            "skeleton.mpjpe_second_visit_m",
            second_m,
            "m",
            goal=Goal(0.05),
            note=f"the demo's person back for a second visit ({again.count(visits.split_s)} "
            f"frames); baseline their first visit ({again.count(to_s=visits.split_s)})",
            baseline=first_m,
        )
    )
    report.add(
        Metric(
            "skeleton.baseline_template_mpjpe_m",
            base.mpjpe(),
            "m",
            note="baseline: standing template on the blob, no fit "
            f"(hands {base.mpjpe(HANDS):.3f} m)",
        )
    )
    fps1, st1 = _fps(one)
    with captured_clouds() as clouds:
        three = run_on_sim(CONFIGS, sim_people(DATA, 3), seconds / 2, V1, keep_frames=True)
    fps3, st3 = _fps(three)
    _open3d(report, clouds, V1.people)
    for name, fps, st, goal in (
        ("1_person", fps1, st1, Goal(60.0, True)),
        ("3_people", fps3, st3, None),
    ):
        stages = ", ".join(f"{k} {v * 1e3:.2f}" for k, v in st.items())
        report.add(
            Metric(
                f"skeleton.fps_{name}",
                fps,
                "fps",
                goal=goal,
                note=f"640x480, mean stage times of the accuracy run (each stage runs on one "
                f"thread), ms: {stages}",
            )
        )
    # Baseline: every track confirmed on its second frame (no first-frame confirmation).
    two = TrackerSettings(people=PeopleSettings(confirm_height_m=0.0))
    three2 = run_on_sim(
        CONFIGS, sim_people(DATA, 3), seconds / 2, msgspec.structs.replace(V1, people=two.people)
    )
    report.add(
        Metric(
            "skeleton.mpjpe_3_people_m",
            three.mpjpe(),
            "m",
            note=f"{three.matched}/{three.expected} matched; baseline: confirmed on the "
            f"second frame ({three2.matched} matched)",
            baseline=three2.mpjpe(),
        )
    )
    real = run_on_real(DATA / "urfd_fall01_cam0_depth")
    second = run_on_real(DATA / "urfd_fall01_cam0_depth", two)
    report.add(
        Metric(
            "skeleton.real_detection_rate",
            real.detected / real.frames,
            "fraction",
            goal=Goal(1.0, True),
            note=f"URFD fall-01, {real.frames} frames, head>neck>torso in {real.plausible}, "
            f"worst bone CV {max(real.bone_cv.values()):.3f}, gesture events "
            f"{real.events_walking} while walking (first 60 frames), {real.events} in all "
            "(the fall starts ~frame 70); a body wholly in view is a person from its first "
            f"frame: confirmed on the second instead {second.detected}/{second.frames}",
        )
    )
    sc = gestures_on_scripted()
    every = gestures_on_scripted()
    recs = sorted((DATA / "msrc12_kinectv1").glob("*.csv"))
    for f in recs:
        sc.add(gestures_on_recording(f))
        every.add(gestures_on_recording(f, stretched_max_bend_deg=None))
    note = (
        f"scripted + {len(recs)} MSRC-12 G1 streams, lifts with stretched arms labelled "
        f"place: {sc.true_positive} right, {sc.false_positive} wrong, "
        f"{sc.found}/{sc.labelled} found; every lift labelled place: P {every.precision:.3f}"
        f" R {every.recall:.3f} ({every.found}/{every.labelled})"
    )
    report.add(
        Metric(
            "skeleton.gesture_precision", sc.precision, "fraction", goal=Goal(0.95, True), note=note
        )
    )
    report.add(Metric("skeleton.gesture_recall", sc.recall, "fraction", goal=Goal(0.95, True)))
