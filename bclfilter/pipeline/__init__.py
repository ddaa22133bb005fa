"""From normalized correspondences to ``(E, inliers)``: BCLNet's ranking, PoseLib guided by it,
the never-worse checks and the refit (``refine``), one acceptance rule (``acceptance``), the
documented fallbacks (``core``), the keypoint-frame prior (``prior``), and the tuning as one
frozen object (``config.PipelineConfig``)."""

from bclfilter.pipeline.acceptance import msac_score, verify
from bclfilter.pipeline.config import PipelineConfig
from bclfilter.pipeline.core import PipelineResult, estimate_normalized, estimate_normalized_batch

__all__ = ["PipelineConfig", "PipelineResult", "estimate_normalized",
           "estimate_normalized_batch", "msac_score", "verify"]
