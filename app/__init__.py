"""batlab application layer: the command line and (later) the FastAPI + viser dashboard."""
