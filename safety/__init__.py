"""Safety core: speed and separation monitoring (ISO/TS 15066), pure and I/O-free.

Lands with the safety issue; the supervisor service will wrap it.
"""

__all__: list[str] = []
