"""The staged pipeline (ingest, track, compensate, identify, image), its configuration,
the batch runner and the reports.

>>> from vibroelasto.pipeline import load_config, run_scan, run_batch
>>> config = load_config("my.toml", overrides=["track.window_m=0.002"])   # doctest: +SKIP
>>> run = run_scan("scan.h5", "out/", config)                              # doctest: +SKIP
"""
from vibroelasto.pipeline.batch import BatchSummary, run_batch
from vibroelasto.pipeline.config import (BatchParams, ImageParams, IngestParams,
                                         PipelineConfig, default_config, load_config)
from vibroelasto.pipeline.plan import IdentificationPlan, identification_plan
from vibroelasto.pipeline.runner import PRODUCTS, STAGES, run_scan
from vibroelasto.pipeline.toml_out import dump_toml

__all__ = ["BatchParams", "BatchSummary", "IdentificationPlan", "ImageParams", "IngestParams",
           "PipelineConfig", "identification_plan",
           "PRODUCTS", "STAGES", "default_config", "dump_toml", "load_config", "run_batch",
           "run_scan"]
