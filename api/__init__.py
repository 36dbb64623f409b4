"""The HTTP service (FastAPI); imports storage and the Prefect client, never the model."""
