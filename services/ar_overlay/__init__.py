"""The AR overlay service: virtual parts by gesture, the overlay image, real parts."""

from services.ar_overlay.settings import DEFAULT_SESSION, ArOverlaySettings

__all__ = ["DEFAULT_SESSION", "ArOverlaySettings"]
