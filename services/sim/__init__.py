"""The cell simulator service (``hricell run sim``)."""

__all__: list[str] = []
