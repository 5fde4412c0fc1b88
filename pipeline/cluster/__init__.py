"""Cluster stage: a plant -> a billboard cloud (planes with an error bound, no face lost).

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.cluster.stage import ClusterSettings, cluster_plant

__all__ = ["ClusterSettings", "cluster_plant"]
