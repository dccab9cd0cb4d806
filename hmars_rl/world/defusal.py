"""The team's mine under dyadic (team) defusing: one rule shared by the tabular planners and the
simulator's window channel, so the learned humans see the mine their teacher goes to."""

from __future__ import annotations

import torch


def team_mine_choice(d2: torch.Tensor, need: int) -> torch.Tensor:
    """(..., D, M) squared distances of D defusers to M mines (``inf``: not an open mine, or not a
    defuser) -> (...,) long: the mine whose ``need``-th nearest defuser is nearest, the one the team
    can gather at first; ties go to the lower mine index; -1 where no mine has ``need`` finite
    distances (no open mine, or fewer defusers than the team needs).

    Squared distances of integer cells are exact, and sqrt is monotone, so this picks what a
    Euclidean comparison picks.
    """
    if d2.shape[-2] < need or d2.shape[-1] == 0:
        return torch.full(d2.shape[:-2], -1, dtype=torch.long, device=d2.device)
    score = torch.sort(d2, dim=-2).values[..., need - 1, :]  # (..., M)
    best = score.argmin(-1)
    found = torch.isfinite(torch.gather(score, -1, best[..., None]))[..., 0]
    return torch.where(found, best, torch.full_like(best, -1))
