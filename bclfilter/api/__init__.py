"""The user-facing calls: OpenCV-shaped (``find_essential_bcl``, ``filter_matches``,
``BCLFilter``), PoseLib-shaped (``estimate_relative_pose``) and torch (``find_essential_torch``).

Every input check of the library happens here, at the public boundary (``checks``); the
pipeline below it takes normalized, validated arrays.
"""

from bclfilter.api.core import (
                                BCLFilter,
                                BCLFilterWarning,
                                filter_matches,
                                find_essential_bcl,
                                intrinsics_from_image_size,
)
from bclfilter.api.pose import estimate_relative_pose
from bclfilter.api.torch_api import find_essential_torch

__all__ = ["BCLFilter", "BCLFilterWarning", "estimate_relative_pose", "filter_matches",
           "find_essential_bcl", "find_essential_torch", "intrinsics_from_image_size"]
