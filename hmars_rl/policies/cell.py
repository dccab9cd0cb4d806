"""The cell policy: phases 1 and 3 of H-MARS (and the travel of phase 2) as a learned choice.

An egocentric window CNN over the ``window`` observation (belief, blocked, searched,
teammates, goal region, progress toward the goal region, progress toward the nearest group
mate): the goal region conditions it through its two channels. Outputs masked logits over
the simulator's actions (stay, moves, defuse).
"""

from __future__ import annotations

import torch
from torch import nn

from hmars_rl.policies.region import masked_logits


class CellPolicy(nn.Module):
    """Window CNN -> masked action logits.

    :param in_channels: window channels (7: :attr:`SearchCore.WINDOW_LAYOUT`).
    :param window: window side K = 2r + 1 (at least 5).
    :param n_actions: simulator actions (moves + stay + defuse).
    :param hidden: width of the last hidden layer.
    :param channels: channels of the first convolution (the second, strided one has twice as many).
    """

    def __init__(self, in_channels: int, window: int, n_actions: int, hidden: int = 64, channels: int = 8):
        super().__init__()
        if window < 5:
            raise ValueError(f"the cell policy needs a window of at least 5 cells, got {window}")
        side = (window - 2 - 3) // 2 + 1
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, channels, 3), nn.ReLU(),
            nn.Conv2d(channels, 2 * channels, 3, stride=2), nn.ReLU(),
            nn.Flatten(), nn.Linear(2 * channels * side * side, hidden), nn.ReLU(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, window: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(N, C, K, K) windows and (N, n_actions) masks -> (N, n_actions) masked logits."""
        # Channels-last, as in the region policy (a smaller gain here: 0.90-0.98 of the NCHW time).
        return masked_logits(self.net(window.contiguous(memory_format=torch.channels_last)), mask)
