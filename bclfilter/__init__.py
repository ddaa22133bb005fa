"""bclfilter: BCLNet (Miao et al., AAAI 2024) as an OpenCV-style correspondence filter."""

from .api import BCLFilter, filter_matches, find_essential_bcl, intrinsics_from_image_size
from .model import BCLNet, BCLNetConfig, BCLNetOutput
from .weights import WeightsError, load_model

__version__ = "0.1.0"

__all__ = ["BCLNet", "BCLNetConfig", "BCLNetOutput", "WeightsError", "__version__", "load_model",
           "BCLFilter", "filter_matches", "find_essential_bcl", "intrinsics_from_image_size"]
