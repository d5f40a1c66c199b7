"""The health monitor service."""

from services.health_monitor.core import HealthMonitorCore, HealthMonitorSettings

__all__ = ["HealthMonitorCore", "HealthMonitorSettings"]
