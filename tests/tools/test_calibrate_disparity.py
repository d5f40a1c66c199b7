"""A Kinect v1's disparity model: both forms with their inverses, the fit of a cell's
own constants by `hricell calibrate disparity` (a plane rendered at known distances
through each form, quantised and noisy), and the freenect driver's choice of model."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus.errors import CalibrationError
from sensors.disparity_model import DisparityModel, fit_disparity_models
from services.camera.devices import disparity_to_mm
from services.camera.sources import FreenectSettings

from ..conftest import REPO_ROOT

TAN = DisparityModel(form="tan")  # [HRI-3D] eq. 8's constants
LINEAR = DisparityModel()  # Burrus'


@given(st.floats(0.5, 4.5), st.sampled_from([TAN, LINEAR]))
def test_each_form_inverts(z: float, model: DisparityModel) -> None:
    assert model.depth_m(np.array([model.disparity(z)]))[0] == pytest.approx(z, rel=1e-9)


def test_no_data_and_values_past_the_models_reach_are_nan() -> None:
    for model in (TAN, LINEAR):
        assert np.isnan(model.depth_m(np.array([2047.0]))).all()
    # tan's pole: d / b + c past pi/2 wraps to negative depths
    assert np.isnan(TAN.depth_m(np.array([1200.0]))).all()


def _planes(folder: Path, model: DisparityModel, rng: np.random.Generator) -> None:
    folder.mkdir()
    for z in np.linspace(0.6, 3.8, 12):
        d = model.disparity(z) + rng.normal(0.0, 0.7, (120, 160))
        img = np.clip(np.rint(d), 0, 2047).astype(np.uint16)
        img[:10] = 2047  # no data at the top
        cv2.imwrite(str(folder / f"{z:.3f}.png"), img)


def test_the_cli_fits_a_cells_constants_from_plane_images(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    _planes(tmp_path / "planes", TAN, rng)
    out = tmp_path / "fit.json"
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "calibrate", "disparity", "--planes",
         str(tmp_path / "planes"), "--json", str(out)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    print(r.stdout)  # the fit's figures (docs/calibration.md)
    assert "source_settings = { disparity = { form = " in r.stdout
    fit = json.loads(out.read_text())
    assert fit["measurements"] == 12
    tan = msgspec.convert(fit["tan"]["model"], DisparityModel)
    z = np.linspace(0.6, 3.8, 50)
    # the fitted tan form gives the planes' depths back within a few millimetres
    gap = np.abs(tan.depth_m(TAN.disparity(z)) - z).max()
    print(f"the refitted tan form's depths: within {gap * 1000:.2f} mm of eq. 8's")
    assert gap < 0.005
    assert fit["tan"]["rms_m"] < 0.003 and fit["inverse_linear"]["rms_m"] < 0.01


def test_pairs_from_a_csv_and_bad_input(tmp_path: Path) -> None:
    z = np.linspace(0.7, 3.5, 9)
    csv = tmp_path / "pairs.csv"
    rows = "\n".join(
        f"{d:.0f},{zz:.4f}" for d, zz in zip(np.rint(LINEAR.disparity(z)), z, strict=True)
    )
    csv.write_text("disparity,distance_m\n" + rows + "\n")
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "calibrate", "disparity", "--pairs", str(csv)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "inverse_linear" in r.stdout and "9 measurements" in r.stdout
    csv.write_text("disparity,distance_m\n700,1.0\n750,x\n")
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "calibrate", "disparity", "--pairs", str(csv)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "pairs.csv:3:" in r.stderr
    with pytest.raises(CalibrationError, match="at least 4"):
        fit_disparity_models(np.array([700.0, 800.0]), np.array([1.0, 2.0]))
    with pytest.raises(CalibrationError, match="span"):
        fit_disparity_models(np.array([700.0, 701, 702, 703]), np.array([1.0, 1.01, 1.02, 1.03]))


def test_the_freenect_source_takes_the_cells_model() -> None:
    s = msgspec.convert({"disparity": {"form": "tan"}}, FreenectSettings)
    raw = np.array([[600.0, 800.0, 2047.0]])
    tan_mm, lin_mm = disparity_to_mm(raw, s.disparity), disparity_to_mm(raw)
    assert tan_mm[0, 2] == 0 and lin_mm[0, 2] == 0  # no data stays no data
    assert tan_mm[0, 1] == round(TAN.depth_m(np.array([800.0]))[0] * 1000)
    assert tan_mm[0, 1] != lin_mm[0, 1]
    with pytest.raises(msgspec.ValidationError, match="form"):
        msgspec.convert({"disparity": {"form": "cubic"}}, FreenectSettings)
