"""The HTTP localization service (FastAPI) and its map page."""
