"""BCLNet, one file per block of the paper (Figure 2):

- ``resnet_block.ResNetBlock``: the residual point-wise block.
- ``graph_conv.GroupedGraphConv``: annular (grouped graph) convolution on a k-NN graph.
- ``bcma.BCMA``: bilateral consensus mining attention (global consensus).
- ``order_aware.OrderAwareBranch``: differentiable pooling / OAFilter / unpooling (local).
- ``bcr.BCR``: bilateral consensus recalibration (fusion).
- ``pruning_module.PruningModule``: one pruning stage.
- ``bclnet.BCLNet``: two pruning modules, weighted eight-point, full-size verification.
"""

from bclfilter.model.bclnet import BCLNet, BCLNetOutput
from bclfilter.model.config import BCLNetConfig
from bclfilter.model.official_layout import from_official, official_key_map, to_official

__all__ = ["BCLNet", "BCLNetConfig", "BCLNetOutput", "from_official", "official_key_map",
           "to_official"]
