"""``hricell demo``: the gesture-driven assembly cell run end to end, and its report
(docs/demo.md)."""

from tools.demo.command import run_demo

__all__ = ["run_demo"]
