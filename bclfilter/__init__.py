"""bclfilter: BCLNet (Miao et al., AAAI 2024) as an OpenCV-style correspondence filter."""

from .api import BCLFilter, filter_matches, find_essential_bcl, intrinsics_from_image_size
from .model import BCLNet, BCLNetConfig, BCLNetOutput
from .weights import WeightsError, load_model
from .api import BCLFilterWarning  # noqa: E402,I001
from .export import ExportedBCLNet, export_model, load_exported
from .pose import estimate_relative_pose
from .torch_api import find_essential_torch

__version__ = "0.1.0"

__all__ = ["BCLNet", "BCLNetConfig", "BCLNetOutput", "WeightsError", "__version__", "load_model",
           "BCLFilter", "filter_matches", "find_essential_bcl", "intrinsics_from_image_size"]
__all__ += ["BCLFilterWarning", "ExportedBCLNet", "estimate_relative_pose", "export_model",
            "find_essential_torch", "load_exported"]
