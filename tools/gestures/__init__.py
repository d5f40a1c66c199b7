"""``hricell gestures``: the take and place gestures found in recorded skeleton streams."""

from tools.gestures.find import FileGestures, find_gestures

__all__ = ["FileGestures", "find_gestures"]
