"""MCAP recordings with concealed camera effects, for ``hricell diagnose-bench``.

A small simulated cell (the pick-and-place cycle, one person walking, one or two
Kinect-v1-like depth cameras at a few frames per second, depth noise modelled
in the config) is run by :class:`sim.engine.CellSim` with hidden effects
switched on in its camera specs, and everything it publishes is written to a
real MCAP file with the recorder's writer, ``log_time`` = publication time.
The diagnosis then gets that file and the config without the hidden effects.

A hidden effect can be present only in part of the run (``window_s``): the
frames inside the window come from a second simulator with the effect on,
stepped in lockstep with the first (the same seed and inputs, so the arm, the
parts and the people are where they are in the first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from bus.base_bus import RawSample
from bus.codec import Codec, encoding_for
from bus.mcap_writer import McapRecorder, describe_metadata
from bus.messages import SpeedOverride
from configs import CONFIGS_DIR
from kinematics.robot_config import Placement
from sensors.pinhole import Intrinsics
from sim.controller import ControllerSettings, RobotEffects
from sim.depth_effects import DepthEffects
from sim.engine import CellSim
from sim.scene import CameraSpec, PersonSpec, SimSettings

__all__ = [
    "CAMERA_BANDS",
    "ROBOTS_DIR",
    "CameraCase",
    "base_settings",
    "camera_cases",
    "hidden_settings",
    "record_case",
    "settings_toml",
]

ROBOTS_DIR = CONFIGS_DIR
CELL = "diag"
BASE_NOISE = 1.425e-3  # the configured noise coefficient (Kinect v1, [KINECT-ERR])

#: Magnitude bands: low = barely above the noise of ~12k held-out samples.
CAMERA_BANDS: dict[str, dict[str, tuple[float, float]]] = {
    "depth_scale_bias": {"low": (4e-4, 1e-3), "mid": (3e-3, 1e-2), "high": (2e-2, 5e-2)},
    "depth_offset": {"low": (5e-4, 1.5e-3), "mid": (3e-3, 1e-2), "high": (2e-2, 5e-2)},
    "lens_distortion": {"low": (4e-3, 1e-2), "mid": (2e-2, 5e-2), "high": (8e-2, 0.15)},
    "extrinsic_offset": {"low": (5e-4, 1.5e-3), "mid": (3e-3, 8e-3), "high": (1.2e-2, 2.5e-2)},
    "depth_noise_quadratic": {"low": (1.1, 1.25), "mid": (1.5, 2.0), "high": (3.0, 5.0)},
    "depth_dropout": {"low": (4.6, 5.2), "mid": (3.8, 4.4), "high": (3.0, 3.5)},
    # the reaction acts at the controller's steps (8 ms): delays from 30 ms
    "braking_delay": {"low": (0.03, 0.05), "mid": (0.06, 0.12), "high": (0.15, 0.25)},
}
STOPS_S = ((3.0, 4.5), (8.0, 9.5))  # protective stops of the braking cases


@dataclass
class CameraCase:
    """One recording's recipe: hidden camera effects (name -> parameters)."""

    name: str
    seed: int
    truth: dict[str, dict[str, float]] = field(default_factory=dict)
    window_s: tuple[float, float] | None = None
    duration_s: float = 12.0
    camera: str = "kinect_a"
    stops_s: tuple[tuple[float, float], ...] = ()  # protective stops: (stop, resume) s


def base_settings(seed: int, cameras: int = 1, fps: float = 2.0) -> SimSettings:
    """The bench cell as its config describes it (noise modelled, nothing else)."""
    specs = [
        CameraSpec(
            name="kinect_a",
            look_from_m=(-0.8, 1.0, 1.8),
            look_at_m=(1.5, 0.0, 0.6),
            fps=fps,
            render_rgb=False,
            effects=DepthEffects(noise=True, noise_coeff_per_m=BASE_NOISE),
        ),
        CameraSpec(
            name="kinect_b",
            look_from_m=(-0.8, -1.0, 1.8),
            look_at_m=(1.5, 0.0, 0.6),
            fps=fps,
            render_rgb=False,
            effects=DepthEffects(noise=True, noise_coeff_per_m=BASE_NOISE),
        ),
    ][:cameras]
    return SimSettings(
        robot="robots/lrmate200ib_opw.toml",
        seed=seed,
        controller=ControllerSettings(require_override=False),
        cameras=tuple(specs),
        people=(PersonSpec(start_xy_m=(3.5, -0.5), end_xy_m=(1.6, -0.5), speed_m_s=0.8),),
    )


def hidden_settings(
    settings: SimSettings, camera: str, truth: dict[str, dict[str, float]]
) -> SimSettings:
    """``settings`` with the hidden effects switched on in camera ``camera`` (and,
    for ``servo_lag``, ``backlash``, ``gravity_sag``, ``joint_offset``, in the robot)."""
    robot = {k: v for k, v in truth.items() if k in _ROBOT}
    brake = truth.get("braking_delay")
    truth = {k: v for k, v in truth.items() if k not in _ROBOT and k != "braking_delay"}
    if brake is not None:
        from diagnosis.braking import braking_settings

        settings = braking_settings(
            settings, brake.get("braking_delay_s", 0.0), brake.get("brake_decel_ratio", 1.0)
        )
    if robot:
        fields = {f: v for p in robot.values() for f, v in p.items()}
        settings = msgspec.structs.replace(
            settings,
            robot_effects=msgspec.convert(
                msgspec.to_builtins(settings.robot_effects) | fields, RobotEffects
            ),
        )
    cams = []
    for c in settings.cameras:
        if c.name != camera:
            cams.append(c)
            continue
        e = c.depth_effects()
        depth: Intrinsics = c.depth
        extr = c.extrinsic_offset
        for name, p in truth.items():
            if name == "depth_scale_bias":
                e = msgspec.structs.replace(e, scale=p["scale"])
            elif name == "depth_offset":
                e = msgspec.structs.replace(e, offset_m=p["offset_m"])
            elif name == "depth_noise_quadratic":
                e = msgspec.structs.replace(e, noise=True, noise_coeff_per_m=p["noise_coeff_per_m"])
            elif name == "depth_dropout":
                e = msgspec.structs.replace(
                    e,
                    range_limits=True,
                    range_min_m=p.get("range_min_m", 0.0),
                    range_max_m=p["range_max_m"],
                )
            elif name == "lens_distortion":
                depth = msgspec.structs.replace(depth, dist=(p["k1"], p["k2"], 0.0, 0.0, 0.0))
            elif name == "extrinsic_offset":
                extr = Placement(
                    xyz_m=(p["tx_m"], p["ty_m"], p["tz_m"]),
                    rpy_rad=(p["rx_rad"], p["ry_rad"], p["rz_rad"]),
                )
            else:
                raise ValueError(f"unknown camera effect {name!r}")
        cams.append(msgspec.structs.replace(c, effects=e, depth=depth, extrinsic_offset=extr))
    return msgspec.structs.replace(settings, cameras=tuple(cams))


_ROBOT = ("servo_lag", "backlash", "gravity_sag", "joint_offset")


def _draw(name: str, band: str, rng: np.random.Generator) -> dict[str, float]:
    lo, hi = CAMERA_BANDS[name][band]
    mag = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    sign = float(rng.choice([-1.0, 1.0]))
    if name == "depth_scale_bias":
        return {"scale": 1.0 + sign * mag}
    if name == "depth_offset":
        return {"offset_m": sign * mag}
    if name == "lens_distortion":
        k1 = sign * mag
        return {"k1": k1, "k2": float(-0.3 * k1 * rng.uniform(0.0, 1.0))}
    if name == "extrinsic_offset":
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        rot = d * mag  # rad
        tr = t * mag * 2.0  # m: 2 mm per mrad
        return dict(
            zip(("rx_rad", "ry_rad", "rz_rad", "tx_m", "ty_m", "tz_m"), [*rot, *tr], strict=True)
        )
    if name == "depth_noise_quadratic":
        return {"noise_coeff_per_m": BASE_NOISE * mag}
    if name == "depth_dropout":
        return {"range_max_m": mag}
    if name == "braking_delay":
        return {"braking_delay_s": mag, "brake_decel_ratio": float(rng.uniform(0.6, 0.9))}
    raise ValueError(name)


def camera_cases(seed0: int, quick: bool = False) -> list[CameraCase]:
    """Each camera effect at three magnitudes, two present only in part of the run,
    pairs, and null recordings (``seed0`` picks the set)."""
    rng = np.random.default_rng(seed0 + 500)
    cases: list[CameraCase] = []
    seed = seed0 * 1000 + 500
    names = list(CAMERA_BANDS)
    bands = ["low", "high"] if quick else ["low", "mid", "high"]
    for name in names:
        for band in bands:
            seed += 1
            stops = STOPS_S if name == "braking_delay" else ()
            truth = {name: _draw(name, band, rng)}
            cases.append(CameraCase(f"{name}/{band}", seed, truth, stops_s=stops))
    for name in [] if quick else ["depth_offset", "extrinsic_offset"]:
        seed += 1
        a = float(rng.uniform(3.0, 5.0))
        cases.append(
            CameraCase(f"{name}/partial", seed, {name: _draw(name, "mid", rng)}, (a, a + 5.0))
        )
    mean_effects = ["depth_scale_bias", "depth_offset", "lens_distortion", "extrinsic_offset"]
    camera = [n for n in names if n != "braking_delay"]
    for _ in range(2 if quick else 8):
        seed += 1
        e1 = str(rng.choice(mean_effects))
        e2 = str(rng.choice([n for n in camera if n != e1]))
        cases.append(
            CameraCase(f"{e1}+{e2}", seed, {e1: _draw(e1, "mid", rng), e2: _draw(e2, "high", rng)})
        )
    for i in range(2 if quick else 8):
        seed += 1
        # half of them with protective stops: braking as configured
        cases.append(CameraCase(f"null/{i}", seed, stops_s=STOPS_S if i % 2 else ()))
    return cases


class _Writer:
    def __init__(self, path: Path, meta: dict[str, object]) -> None:
        self.rec = McapRecorder(path, metadata=describe_metadata(meta))
        self.codec = Codec()

    def put(self, stream: str, msg: msgspec.Struct, t_ns: int) -> None:
        self.rec.write(
            RawSample(
                key=f"hricell/{CELL}/{stream}",
                payload=self.codec.encode(msg),  # type: ignore[arg-type]
                encoding=encoding_for(type(msg)),  # type: ignore[arg-type]
                received_ns=t_ns,
            )
        )


def record_case(
    case: CameraCase,
    path: Path,
    settings: SimSettings | None = None,
    start_ns: int = 1_700_000_000_000_000_000,
) -> SimSettings:
    """Write the case's recording to ``path``; returns the config's settings (the
    ones without the hidden effects)."""
    base = settings or base_settings(case.seed)
    hidden = hidden_settings(base, case.camera, case.truth)
    main = CellSim(hidden if case.window_s is None else base, ROBOTS_DIR, start_ns=start_ns)
    twin = CellSim(hidden, ROBOTS_DIR, start_ns=start_ns) if case.window_s is not None else None
    w = _Writer(path, {"cell": CELL, "recorder": "hricell diagnose-bench", "start_ns": start_ns})
    end = start_ns + int(case.duration_s * 1e9)
    t = start_ns
    events = sorted(
        [(start_ns + int(a * 1e9), True) for a, _ in case.stops_s]
        + [(start_ns + int(b * 1e9), False) for _, b in case.stops_s]
    )
    seq = 0
    try:
        while t < end:
            t = min(end, t + 20_000_000)
            if events and events[0][0] - 1 <= t:
                t = events[0][0] - 1
            outs = main.advance(t)
            if twin is not None:
                alt = {(o.stream, o.msg.stamp_ns): o for o in twin.advance(t)}
                assert case.window_s is not None
                a, b = (start_ns + int(x * 1e9) for x in case.window_s)
                outs = [
                    alt.get((o.stream, o.msg.stamp_ns), o)
                    if o.stream.startswith("camera/") and a <= o.msg.stamp_ns <= b
                    else o
                    for o in outs
                ]
            for o in outs:
                w.put(o.stream, o.msg, o.publish_ns)
            while events and events[0][0] - 1 <= t:
                at, stop = events.pop(0)
                seq += 1
                for sim in (main, twin):
                    if sim is not None:
                        sim.set_override(0.0 if stop else 1.0, stop, at)
                msg = SpeedOverride(stamp_ns=at, scale=0.0 if stop else 1.0, stop=stop, seq=seq)
                w.put("safety/speed_override", msg, at)
    finally:
        w.rec.close()
    return base


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError("TOML cannot hold a non-finite number here")
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_fmt(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(type(v))


def settings_toml(settings: SimSettings, robots_dir: Path = ROBOTS_DIR) -> str:
    """A cell config (TOML) whose ``[services.sim]`` is ``settings`` (robot path made
    absolute), for the command-line tests and for running the bench's cell."""
    doc = msgspec.to_builtins(settings)
    doc["robot"] = str((robots_dir / settings.robot).resolve())
    lines = [
        "[cell]",
        f'id = "{CELL}"',
        "",
        "[[hosts]]",
        'name = "pc"',
        'services = ["sim"]',
        "",
        "[services.sim]",
    ]
    tables: list[str] = []
    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                tables.append(f"[[services.sim.{k}]]")
                tables += [f"{kk} = {_fmt(vv)}" for kk, vv in item.items() if vv is not None]
                tables.append("")
        elif isinstance(v, dict):
            tables.append(f"[services.sim.{k}]")
            tables += [f"{kk} = {_fmt(vv)}" for kk, vv in v.items() if vv is not None]
            tables.append("")
        elif v is not None:
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join([*lines, "", *tables]) + "\n"
