"""Semi-MDP (option-level) returns and advantages for the region policy.

An agent's rollout of T steps is cut into options at its decision steps (``due``). Option
``k`` starts at ``t_k`` and lasts ``tau_k`` steps (to the next decision, the end of its episode
or the end of the rollout). Its reward is the discounted sum over its steps,
``R_k = sum_{i < tau_k} gamma^i r_{t_k + i}``, and the next option's value is discounted by
``gamma^tau_k``. GAE runs over the options with that per-option discount (TorchRL's
``vec_generalized_advantage_estimate`` takes a tensor gamma).

The simulator's state carries the time left, so an episode's end (by success or the time
limit) is the end of the MDP: its option is terminal (no bootstrap). The last option of a
rollout that is still running is bootstrapped with the region critic's value of the state
after the rollout's last step.
"""

from __future__ import annotations

import torch
from torchrl.objectives.value.functional import vec_generalized_advantage_estimate


def option_segments(due: torch.Tensor, reward: torch.Tensor, done: torch.Tensor, gamma: float):
    """Per step, the discounted reward to the end of its option and the steps left in it.

    :param due: (N, T) bool, an option starts at this step. Steps before a sequence's first
        decision belong to an option of the previous rollout (bootstrapped there) and are
        not attributed here.
    :param reward: (N, T) reward per step; ``done``: (N, T) bool, the episode ended at this step.
    :return: ``(ret, tau, ends_done)``, each (N, T): at an option's first step, its
        discounted reward, its length, and whether it ended with its episode.
    """
    n, t_len = due.shape
    dev = due.device
    ret = torch.zeros(n, t_len, dtype=reward.dtype, device=dev)
    tau = torch.zeros(n, t_len, dtype=torch.long, device=dev)
    ends = torch.zeros(n, t_len, dtype=torch.bool, device=dev)
    acc = torch.zeros(n, dtype=reward.dtype, device=dev)
    steps = torch.zeros(n, dtype=torch.long, device=dev)
    last_done = torch.zeros(n, dtype=torch.bool, device=dev)
    for t in reversed(range(t_len)):
        # The option going on at t continues into t + 1 unless t + 1 starts a new one or t ends the episode.
        cont = ~done[:, t] & (~due[:, t + 1] if t + 1 < t_len else torch.zeros(n, dtype=torch.bool, device=dev))
        acc = reward[:, t] + gamma * acc * cont
        steps = 1 + steps * cont
        last_done = torch.where(cont, last_done, done[:, t])
        ret[:, t], tau[:, t], ends[:, t] = acc, steps, last_done
    return ret, tau, ends


def pad_options(due: torch.Tensor, *values: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Gather per-option values (taken at decision steps) into (N, K_max) rows, left aligned.

    :return: ``(valid, padded)``: (N, K_max) bool of real options and each value padded with 0.
    """
    n, _ = due.shape
    k = due.long().cumsum(1) - 1
    k_max = int(due.sum(1).max()) if due.numel() else 0
    rows, cols = torch.nonzero(due, as_tuple=True)
    valid = torch.zeros(n, k_max, dtype=torch.bool, device=due.device)
    valid[rows, k[rows, cols]] = True
    out = []
    for v in values:
        p = torch.zeros((n, k_max) + v.shape[2:], dtype=v.dtype, device=v.device)
        p[rows, k[rows, cols]] = v[rows, cols]
        out.append(p)
    return valid, out


def option_advantages(due: torch.Tensor, reward: torch.Tensor, done: torch.Tensor, value: torch.Tensor,
                      last_value: torch.Tensor, gamma: float, lmbda: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-MDP GAE of every option.

    :param value: (N, T) region critic's value at every step (read at decision steps).
    :param last_value: (N,) value after the rollout's last step (bootstrap of a running option).
    :return: ``(advantage, value_target)``, (N, T), valid at decision steps (0 elsewhere).
    """
    if not bool(due.any()):
        return torch.zeros_like(value), torch.zeros_like(value)
    ret, tau, ends = option_segments(due, reward, done, gamma)
    valid, (r_k, tau_k, end_k, v_k) = pad_options(due, ret, tau, ends, value)
    n, k_max = valid.shape
    # The next option's value: the following real option, else the rollout's bootstrap.
    nxt = torch.cat([v_k[:, 1:], v_k.new_zeros(n, 1)], 1)
    last = valid & ~torch.cat([valid[:, 1:], valid.new_zeros(n, 1)], 1)
    nxt = torch.where(last, last_value[:, None].expand(n, k_max), nxt)
    g = torch.where(valid, torch.as_tensor(gamma, dtype=v_k.dtype, device=v_k.device) ** tau_k.to(v_k.dtype), torch.zeros_like(v_k))
    done_k = end_k | last | ~valid  # the rollout's last option stops the recursion; padding too
    adv, target = vec_generalized_advantage_estimate(
        g[..., None], lmbda, v_k[..., None], nxt[..., None], r_k[..., None], done_k[..., None],
        (end_k & valid)[..., None], time_dim=-2)
    adv, target = adv[..., 0], target[..., 0]
    k = due.long().cumsum(1) - 1
    rows, cols = torch.nonzero(due, as_tuple=True)
    out_a = torch.zeros_like(value)
    out_t = torch.zeros_like(value)
    out_a[rows, cols] = adv[rows, k[rows, cols]]
    out_t[rows, cols] = target[rows, k[rows, cols]]
    return out_a, out_t
