"""AR overlay core: virtual parts placed by gesture, collision checks, drawing.

Lands with the AR issue; the ar_overlay service will wrap it.
"""

__all__: list[str] = []
