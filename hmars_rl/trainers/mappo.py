"""MAPPO fine-tuning of the hierarchical team (TorchRL's ``MAPPOLoss``, GAE, value norm).

:class:`MAPPO` is the algorithm, in the shape of BenchMARL's ``algorithms/common.py``: a few
hooks (:meth:`~MAPPO.loss_for` a group and level, :meth:`~MAPPO.parameters` and the optimiser,
:meth:`~MAPPO.batch` from a rollout, :meth:`~MAPPO.update`) and its state for checkpoints. It
collects nothing: the trainer (:class:`hmars_rl.trainers.trainer.Trainer`) hands it each
rollout of ``envs x rollout_steps`` steps (from :mod:`hmars_rl.trainers.collectors`); it then
runs, for each group, two PPO updates:

- **cell level**, every step: the group's agents under the team reward, GAE over steps
  (TorchRL's ``vec_generalized_advantage_estimate``), a centralised critic on the state;
- **region level**, one transition per option: semi-MDP advantages
  (:mod:`hmars_rl.trainers.semimdp`).

Each loss is TorchRL's :class:`~torchrl.objectives.multiagent.MAPPOLoss` (clipped ratio,
value normalisation, entropy bonus) plus ``kl_coef`` times the KL divergence from the
cloned teacher (the policy after imitation, frozen), which decays linearly to 0. During the
critic warm-up only the critic terms are back-propagated. The value normalisation is TorchRL's
(a ``PopArtValueNorm``): the squared error of prediction and target, both standardised by running
statistics of the targets. The critics themselves output returns, which the advantages read
(critics of standardised returns, the MAPPO reference's, learned no better here: CHANGELOG.md).

The team reward is shared by both groups (a cooperative team); time-limit ends are terminal
because the state holds the time left.
"""

from __future__ import annotations

import copy
from typing import Callable, Optional

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import PopArtValueNorm, ProbabilisticActor
from torchrl.objectives.multiagent import MAPPOLoss
from torchrl.objectives.value.functional import vec_generalized_advantage_estimate

from hmars_rl.envs.core import SearchCore
from hmars_rl.errors import TrainingDivergedError
from hmars_rl.policies.team import TeamPolicy, region_structure
from hmars_rl.trainers.collectors import Rollout
from hmars_rl.trainers.config import PPOConfig
from hmars_rl.trainers.semimdp import option_advantages


class _CellActorNet(nn.Module):
    """(N, A_g, C, K, K) windows and masks -> (N, A_g, n_actions) logits, for the loss."""

    def __init__(self, cell: nn.Module):
        super().__init__()
        self.cell = cell

    def forward(self, window: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        n, a = window.shape[:2]
        return self.cell(window.flatten(0, 1).float(), mask.flatten(0, 1)).view(n, a, -1)


class _RegionActorNet(nn.Module):
    def __init__(self, region: nn.Module, pools: torch.Tensor):
        super().__init__()
        self.region, self.pools = region, pools

    def forward(self, images: torch.Tensor, world: torch.Tensor, rmask: torch.Tensor) -> torch.Tensor:
        return self.region.logits(images.float(), rmask, self.pools, world)


class _RegionCriticNet(nn.Module):
    def __init__(self, critic: nn.Module):
        super().__init__()
        self.critic = critic

    def forward(self, state: torch.Tensor, agent: torch.Tensor) -> torch.Tensor:
        return self.critic.value_of(state, agent)


class _LastOutput:
    """A forward hook keeping a module's last output. The KL term reads the logits the loss has
    just computed: a second actor pass would double the actor's forward and backward cost."""

    def __init__(self, module: nn.Module):
        self.value: Optional[torch.Tensor] = None
        module.register_forward_hook(self)

    def __call__(self, module: nn.Module, args: tuple, output: torch.Tensor) -> None:
        self.value = output

    def take(self) -> torch.Tensor:
        value, self.value = self.value, None
        if value is None:
            raise RuntimeError("the loss did not run its actor")
        return value


def _actor(net: nn.Module, in_keys: list, prefix: tuple) -> ProbabilisticActor:
    logits = prefix + ("logits",)
    module = TensorDictModule(net, in_keys=in_keys, out_keys=[logits])
    return ProbabilisticActor(module, in_keys={"logits": logits}, out_keys=[prefix + ("action",)],
                              distribution_class=torch.distributions.Categorical, return_log_prob=True,
                              log_prob_key=prefix + ("action_log_prob",))


def _loss(actor: ProbabilisticActor, critic: TensorDictModule, cfg: PPOConfig, prefix: tuple, multi: bool) -> MAPPOLoss:
    loss = MAPPOLoss(actor, critic, value_norm=PopArtValueNorm(shape=1), clip_epsilon=cfg.clip_epsilon,
                     entropy_coeff=cfg.entropy_coef, critic_coeff=cfg.critic_coef,
                     normalize_advantage_exclude_dims=(-2,) if multi else ())
    loss.set_keys(action=prefix + ("action",), sample_log_prob=prefix + ("action_log_prob",),
                  value=prefix + ("state_value",), advantage=prefix + ("advantage",),
                  value_target=prefix + ("value_target",))
    return loss


def _linear_decay(iteration: int, span: int) -> float:
    """1 at iteration 0, falling linearly to 0 at ``span`` and staying there."""
    return max(0.0, 1.0 - iteration / span)


class MAPPO:
    """MAPPO on both levels of every group: a loss and a KL anchor per (group, level), one optimiser.

    :param policy: the team being trained (after imitation: its weights are also the frozen
        teacher the KL term anchors to).
    :param core: the learner's simulator (its maps' pooling matrices).
    :param seed: of the generator drawing minibatches and region subsets.
    """

    def __init__(self, policy: TeamPolicy, core: SearchCore, cfg: PPOConfig, seed: int):
        self.policy, self.core, self.cfg = policy, core, cfg
        self.pools = region_structure(core, policy.cfg)
        self.teacher = copy.deepcopy(policy).eval()  # the cloned teacher, frozen: the KL anchor
        for p in self.teacher.parameters():
            p.requires_grad_(False)
        self.losses: dict[tuple[str, str], MAPPOLoss] = {}
        self.loss_logits: dict[tuple[str, str], _LastOutput] = {}
        for g in policy.spec.groups:
            for level in ("cell", "region"):
                self.losses[(g, level)], self.loss_logits[(g, level)] = self.loss_for(g, level)
                # The loss's own buffers and value normaliser join the team on its device.
                self.losses[(g, level)].to(core.device)
        self.opt = torch.optim.Adam(self.parameters(), lr=cfg.lr)
        self.gen = torch.Generator().manual_seed(seed)

    # ------------------------------------------------------------------ hooks

    def loss_for(self, group: str, level: str) -> tuple[MAPPOLoss, _LastOutput]:
        """The loss of one group's level, and the hook keeping the logits it computes (for the KL)."""
        nets = self.policy.groups[group]
        if level == "cell":
            net = _CellActorNet(nets.cell)
            actor = _actor(net, [("agents", "window"), ("agents", "mask")], ("agents",))
            critic = TensorDictModule(nets.cell_critic, in_keys=["state"], out_keys=[("agents", "state_value")])
            return _loss(actor, critic, self.cfg, ("agents",), multi=True), _LastOutput(net)
        net = _RegionActorNet(nets.region, self.pools)
        actor = _actor(net, ["images", "world", "rmask"], ())
        critic = TensorDictModule(_RegionCriticNet(nets.region_critic), in_keys=["state", "agent"],
                                  out_keys=["state_value"])
        return _loss(actor, critic, self.cfg, (), multi=False), _LastOutput(net)

    def parameters(self) -> list[nn.Parameter]:
        """What the optimiser trains: the team's networks and the losses' value normalisers."""
        return list(self.policy.parameters()) + [p for l in self.losses.values() for p in l.value_norm.parameters()]

    def batch(self, ro: Rollout, group: str, level: str, states: Optional[torch.Tensor] = None) -> Optional[TensorDict]:
        """One group's level of a rollout as the loss reads it (advantages and targets included);
        None when the group made no decision of that level."""
        return self._cell_batch(ro, group, states) if level == "cell" else self._region_batch(ro, group, states)

    def state_dict(self) -> dict:
        """The algorithm's own state (the policy's weights and the collectors' are saved by the caller)."""
        return {
            "teacher": self.teacher.state_dict(), "optimizer": self.opt.state_dict(),
            "value_norms": {f"{g}/{lvl}": l.value_norm.state_dict() for (g, lvl), l in self.losses.items()},
            "rng": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.teacher.load_state_dict(state["teacher"])
        self.opt.load_state_dict(state["optimizer"])
        for (g, lvl), l in self.losses.items():
            l.value_norm.load_state_dict(state["value_norms"][f"{g}/{lvl}"])
        self.gen.set_state(state["rng"])

    def learning_rate(self, iteration: int) -> float:
        """The learning rate of MAPPO iteration ``iteration`` (0-based), from the counter alone, so
        a resumed run continues the schedule where it stopped."""
        if self.cfg.lr_schedule == "constant":
            return self.cfg.lr
        return self.cfg.lr * _linear_decay(iteration, max(self.cfg.iterations, 1))

    def kl_weight(self, iteration: int) -> float:
        return self.cfg.kl_coef * _linear_decay(iteration, self.cfg.kl_decay_iterations)

    # ------------------------------------------------------------------ batches

    def _cell_batch(self, ro: Rollout, g: str, states: Optional[torch.Tensor] = None) -> TensorDict:
        """:param states: ``policy.critic_state(ro.state)``, when the caller has it already."""
        states = self.policy.critic_state(ro.state) if states is None else states
        ids = torch.as_tensor(self.policy.spec.agents(g), device=ro.reward.device)
        B, T = ro.reward.shape
        critic = self.policy.groups[g].cell_critic
        with torch.no_grad():
            values = critic(states.flatten(0, 1)).view(B, T + 1, len(ids))
        v, nv = values[:, :-1], values[:, 1:]
        shape = (B, len(ids), T, 1)
        r = ro.reward[:, None, :, None].expand(shape)
        d = ro.done[:, None, :, None].expand(shape)
        adv, target = vec_generalized_advantage_estimate(self.cfg.gamma, self.cfg.lmbda, v.transpose(1, 2)[..., None],
                                                         nv.transpose(1, 2)[..., None], r, d, d, time_dim=-2)
        adv, target = adv[..., 0].transpose(1, 2), target[..., 0].transpose(1, 2)  # (B, T, A_g)
        n = B * T
        return TensorDict({
            "state": states[:, :-1].flatten(0, 1),
            "agents": TensorDict({
                "window": ro.window[:, :, ids].flatten(0, 1), "mask": ro.mask[:, :, ids].flatten(0, 1),
                "action": ro.action[:, :, ids].flatten(0, 1), "action_log_prob": ro.action_logp[:, :, ids].flatten(0, 1),
                "advantage": adv.flatten(0, 1)[..., None], "value_target": target.flatten(0, 1)[..., None],
            }, batch_size=(n, len(ids))),
        }, batch_size=(n,))

    def _region_batch(self, ro: Rollout, g: str, states: Optional[torch.Tensor] = None) -> Optional[TensorDict]:
        """:param states: ``policy.critic_state(ro.state)``, when the caller has it already."""
        states = self.policy.critic_state(ro.state) if states is None else states
        spec = self.policy.spec
        ids = torch.as_tensor(spec.agents(g), device=ro.reward.device)
        B, T = ro.reward.shape
        critic = self.policy.groups[g].region_critic
        with torch.no_grad():
            values = critic(states.flatten(0, 1)).view(B, T + 1, len(ids))
        due = ro.due[:, :, ids]  # (B, T, A_g)
        seq = lambda x: x.permute(0, 2, 1).reshape(B * len(ids), -1)  # noqa: E731  (B*A_g, T)
        adv, target = option_advantages(seq(due), seq(ro.reward[:, :, None].expand_as(due)),
                                        seq(ro.done[:, :, None].expand_as(due)), seq(values[:, :-1]),
                                        values[:, -1].reshape(-1), self.cfg.gamma, self.cfg.lmbda)
        unseq = lambda x: x.view(B, len(ids), T).permute(0, 2, 1)  # noqa: E731
        adv, target = unseq(adv), unseq(target)
        # Decisions of this group among all decisions (stored in (b, t, a) order).
        all_b, all_t, all_a = torch.nonzero(ro.due, as_tuple=True)
        mine = torch.isin(all_a, ids)
        if not bool(mine.any()):
            return None
        rows = torch.nonzero(mine).reshape(-1)
        if rows.numel() > self.cfg.region_samples:
            # Every decision gets an advantage; the (costly) update reads a random subset.
            pick = torch.randperm(rows.numel(), generator=self.gen)[: self.cfg.region_samples]
            rows = rows[pick.to(rows.device)].sort().values
        b, t, a = all_b[rows], all_t[rows], all_a[rows]
        local = torch.searchsorted(ids, a)
        return TensorDict({
            "images": ro.images[rows], "world": ro.decision_world[rows], "rmask": ro.decision_rmask[rows],
            "state": states[b, t], "agent": local,
            "action": ro.goal[b, t, a], "action_log_prob": ro.goal_logp[b, t, a],
            "advantage": adv[b, t, local][:, None], "value_target": target[b, t, local][:, None],
        }, batch_size=(rows.numel(),))

    # ------------------------------------------------------------------ update

    def _logits(self, policy: TeamPolicy, g: str, level: str, td: TensorDict) -> torch.Tensor:
        nets = policy.groups[g]
        if level == "cell":
            return _CellActorNet(nets.cell)(td["agents", "window"], td["agents", "mask"])
        return _RegionActorNet(nets.region, self.pools)(td["images"], td["world"], td["rmask"])

    def _with_teacher_logits(self, g: str, level: str, td: TensorDict) -> TensorDict:
        """``td`` with the frozen teacher's logits (``teacher_logits`` beside ``action``), computed
        once per batch rather than once per epoch and minibatch."""
        key = ("agents", "teacher_logits") if level == "cell" else "teacher_logits"
        with torch.no_grad():
            td.set(key, torch.cat([self._logits(self.teacher, g, level, td[i])
                                   for i in torch.arange(td.shape[0]).split(self.cfg.minibatch_size)]))
        return td

    @staticmethod
    def _kl(ref: torch.Tensor, logits_now: torch.Tensor) -> torch.Tensor:
        """KL(cloned teacher || policy), averaged over the minibatch's decisions."""
        p_ref = torch.softmax(ref, -1)
        return (p_ref * (torch.log_softmax(ref, -1) - torch.log_softmax(logits_now, -1))).sum(-1).mean()

    @staticmethod
    def _diverged_loss(where: str, out: TensorDict, kl: Optional[torch.Tensor], kl_w: float) -> None:
        terms = {k: out[k] for k in ("loss_objective", "loss_critic", "loss_entropy")}
        if kl is not None:
            terms["kl_teacher"] = kl_w * kl
        bad = [f"{k} = {float(v.detach().mean())}" for k, v in terms.items() if not bool(torch.isfinite(v).all())]
        raise TrainingDivergedError(f"{where}: non-finite loss ({', '.join(bad) or 'the total'}); "
                                    "the optimiser did not step")

    def _diverged_gradient(self, where: str) -> None:
        # Called only once the total norm is not finite: healthy runs never pay for the scan.
        bad = [n for n, p in self.policy.named_parameters()
               if p.grad is not None and not bool(torch.isfinite(p.grad).all())]
        raise TrainingDivergedError(f"{where}: non-finite gradient of {', '.join(bad[:3]) or 'the total norm'}"
                                    f"{f' and {len(bad) - 3} more' if len(bad) > 3 else ''}; the optimiser did not step")

    def update(self, ro: Rollout, iteration: int, log: Callable[[str, float, int], None]) -> None:
        """The update of MAPPO iteration ``iteration`` (0-based) from rollout ``ro``; ``log(tag,
        value, step)`` receives the losses and charts of every group and level."""
        cfg = self.cfg
        warm = iteration < cfg.critic_warmup_iterations
        kl_w = self.kl_weight(iteration)
        lr = self.learning_rate(iteration)
        for group in self.opt.param_groups:
            group["lr"] = lr
        states = self.policy.critic_state(ro.state)
        params = list(self.policy.parameters())
        for (g, level), loss_fn in self.losses.items():
            if cfg.train_levels not in ("both", level):
                continue
            td = self.batch(ro, g, level, states)
            if td is None:
                continue
            # Once the KL's weight is 0 the teacher only feeds the logged KL, so its logits are then
            # computed for the first minibatch alone, not for the whole rollout.
            kl_in_loss = not warm and kl_w > 0
            if kl_in_loss:
                td = self._with_teacher_logits(g, level, td)
            size = cfg.minibatch_size if level == "cell" else max(64, cfg.minibatch_size // 4)
            sums: dict[str, float] = {}
            count = kl_count = 0
            for _ in range(cfg.epochs):
                # Drawn on the CPU generator (the same numbers on every device), used where the batch lies.
                for idx in torch.randperm(td.shape[0], generator=self.gen).to(self.core.device).split(size):
                    mb = td[idx]
                    out = loss_fn(mb)
                    logits_now = self.loss_logits[(g, level)].take()
                    total = out["loss_critic"]
                    kl = None
                    if not warm:
                        total = total + out["loss_objective"] + out["loss_entropy"]
                        if kl_in_loss:
                            ref = mb["agents", "teacher_logits"] if level == "cell" else mb["teacher_logits"]
                            kl = self._kl(ref, logits_now)
                            total = total + kl_w * kl
                        elif count == 0:
                            with torch.no_grad():
                                kl = self._kl(self._logits(self.teacher, g, level, mb), logits_now)
                    if kl is not None:
                        sums["kl_teacher"] = sums.get("kl_teacher", 0.0) + float(kl.detach())
                        kl_count += 1
                    where = f"iteration {iteration}, {g}/{level} update, minibatch {count}"
                    if not bool(torch.isfinite(total)):
                        self._diverged_loss(where, out, kl, kl_w)
                    self.opt.zero_grad()
                    total.backward()
                    # clip_grad_norm_ in its two steps: the gradients are still unscaled when a
                    # non-finite norm names the tensors it came from.
                    norm = nn.utils.get_total_norm([p.grad for p in params if p.grad is not None])
                    if not bool(torch.isfinite(norm)):
                        self._diverged_gradient(where)
                    nn.utils.clip_grads_with_norm_(params, cfg.max_grad_norm, norm)
                    self.opt.step()
                    for k, v in (("loss_objective", out["loss_objective"]), ("loss_critic", out["loss_critic"]),
                                 ("loss_entropy", out["loss_entropy"]),
                                 ("clip_fraction", out.get("clip_fraction", torch.zeros(()))),
                                 ("approx_kl", out.get("kl_approx", torch.zeros(()))),
                                 ("explained_variance", out.get("explained_variance", torch.zeros(())))):
                        sums[k] = sums.get(k, 0.0) + float(v.detach().mean())
                    count += 1
            for k, v in sums.items():
                prefix = "charts" if k in ("clip_fraction", "approx_kl", "explained_variance") else "losses"
                log(f"{prefix}/{g}/{level}_{k}", v / max(kl_count if k == "kl_teacher" else count, 1), iteration)
        log("charts/kl_weight", kl_w, iteration)
        log("charts/learning_rate", lr, iteration)
