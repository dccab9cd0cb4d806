"""The typed config of the learned team's networks and options."""

from __future__ import annotations

import dataclasses
from typing import Literal

from hmars_rl.config import check_at_least, fld


@dataclasses.dataclass
class PolicyConfig:
    """Sizes of the learned networks."""

    region_hidden: int = fld(16, "channels of the region policy's dilated convolutions")
    cell_hidden: int = fld(128, "last hidden width of the cell policy")
    cell_channels: int = fld(16, "channels of the cell policy's first convolution (the second has twice as many)")
    critic_hidden: int = fld(128, "trunk width of the centralised critics")
    option_timeout: int = fld(4, "steps after which a region option ends even before arrival (and a 'stay' option ends)")
    region_arch: Literal["cnn", "graph"] = fld(
        "cnn", "the region policy: a CNN over pooled PMF images whose pixel logits are pooled per region (cnn), or "
               "one token per region with message passing over the region adjacency (graph, "
               "hmars_rl/policies/region_graph.py); the critics read the same kind of state")
    region_patch: int = fld(8, "graph: the side of each region's patch, in pixels")
    graph_hidden: int = fld(64, "graph: the width of the region tokens (and of the critics' tokens)")
    graph_layers: int = fld(2, "graph: rounds of message passing over the region adjacency")
    region_draws: Literal["independent", "shared_by_humans"] = fld(
        "shared_by_humans", "how the agents' sampled region choices are drawn: each from its own random number, or "
                            "the humans of an environment from one shared number per step (each still from its own "
                            "policy: the same marginals, but two humans whose policies agree go to the same region, "
                            "where a dyadic defusal needs them both)")

    def validate(self) -> None:
        check_at_least(self, 2, "region_patch")
        check_at_least(self, 0, "graph_layers")
        check_at_least(self, 1, "graph_hidden", "region_hidden", "cell_hidden", "cell_channels", "critic_hidden", "option_timeout")
