"""ecu package."""
