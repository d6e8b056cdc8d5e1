"""The staged pipeline (ingest, track, compensate, identify, image), its configuration,
the batch runner and the reports."""
