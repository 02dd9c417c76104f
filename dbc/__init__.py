"""dbc package."""
