"""Sim-vs-real diagnosis (``hricell diagnose``): locate where a recording and the
simulation disagree, name the effect that was left out, fit it, and show the fit
improve on held-out data. See docs/diagnose.md."""
