"""bclfilter: BCLNet (Miao et al., AAAI 2024) as an OpenCV-style correspondence filter.

The public API, all of it importable from here:

- ``find_essential_bcl``: a drop-in for ``cv2.findEssentialMat`` (same calls, same returns);
- ``filter_matches`` / ``BCLFilter``: keypoints and matches in, inlier matches and E out;
- ``find_essential_torch``: batched tensors in and out, on the model's device;
- ``estimate_relative_pose``: PoseLib-style ``(pose, info)``;
- ``load_model``, ``BCLNet``, ``BCLNetConfig``: the network and its weights.

Export to ONNX / TorchScript lives in ``bclfilter.export``, COLMAP in ``bclfilter.colmap``,
evaluation in ``bclfilter.bench``.
"""

from bclfilter.api import (
                           BCLFilter,
                           BCLFilterWarning,
                           estimate_relative_pose,
                           filter_matches,
                           find_essential_bcl,
                           find_essential_torch,
                           intrinsics_from_image_size,
)
from bclfilter.model import BCLNet, BCLNetConfig, BCLNetOutput
from bclfilter.weights import WeightsError, load_model

__version__ = "0.2.0"

__all__ = ["BCLFilter", "BCLFilterWarning", "BCLNet", "BCLNetConfig", "BCLNetOutput",
           "WeightsError", "estimate_relative_pose", "filter_matches", "find_essential_bcl",
           "find_essential_torch", "intrinsics_from_image_size", "load_model"]
