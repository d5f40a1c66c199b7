"""``hricell calibrate``: the calibration procedures from the command line, on a live
cell or a recording (docs/calibration.md)."""
