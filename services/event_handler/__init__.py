"""The event handler: commands from several applications, validated and forwarded to the
software robot in priority order, with a result for every request."""

from services.event_handler.core import EventHandlerCore
from services.event_handler.settings import EventHandlerSettings

__all__ = ["EventHandlerCore", "EventHandlerSettings"]
