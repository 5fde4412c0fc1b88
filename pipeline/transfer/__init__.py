"""Transfer stage: Monte Carlo SH transfer of the original plant (OpenCL / Embree backends).

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.transfer.stage import TransferSettings, compute_transfer

__all__ = ["TransferSettings", "compute_transfer"]
