"""Transfer stage: Monte Carlo SH transfer of the original plant (OpenCL / Embree backends)."""
