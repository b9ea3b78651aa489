"""batlab application layer: the command line and the FastAPI + viser dashboard."""
