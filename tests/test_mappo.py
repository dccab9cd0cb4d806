"""MAPPO: TorchRL's loss is PPO's clipped surrogate on standardised advantages, the update moves
each policy towards the actions its advantages favour (a sign check that can fail), and the
critic warm-up leaves the actors alone."""

from __future__ import annotations

import pytest
import torch

from hmars_rl.envs.core import SearchCore
from hmars_rl.envs.factory import MapPool, make_worlds
from hmars_rl.policies.team import TeamSpec
from hmars_rl.trainers.collectors import CollectionJob, DirectCollector
from hmars_rl.trainers.config import CollectorConfig
from hmars_rl.trainers.mappo import MAPPO
from hmars_rl.policies.checkpoint import build_policy

from .test_trainers import tiny


def make_trainer(arch: str = "cnn", **ppo):
    ppo = {"kl_coef": 0.0, **ppo}
    exp = tiny("/nonexistent", envs=4, rollout_steps=24, minibatch_size=48, entropy_coef=0.0,
               critic_warmup_iterations=1, **ppo)
    exp.train.policy.region_arch = arch
    core = SearchCore(exp.env, make_worlds(exp.env, 1), exp.train.ppo.envs)
    policy = build_policy(TeamSpec.of(core), exp.train.policy, 0)
    collector = DirectCollector(CollectorConfig(), CollectionJob(exp.env, MapPool(1), exp.train.ppo.rollout_steps, 0), policy, core)
    trainer = MAPPO(policy, core, exp.train.ppo, seed=0)
    trainer.collect = collector.collect  # the tests' rollouts, on the learner's own simulator
    return trainer


def log_probs(trainer, group: str, level: str, td) -> torch.Tensor:
    key = ("agents",) if level == "cell" else ()
    with torch.no_grad():
        logits = trainer._logits(trainer.policy, group, level, td)
    return torch.log_softmax(logits, -1).gather(-1, td[key + ("action",)][..., None].long())[..., 0]


@pytest.mark.parametrize("level,arch", [("cell", "cnn"), ("region", "cnn"), ("region", "graph")])
def test_an_update_raises_the_log_probability_of_advantaged_actions(level, arch):
    trainer = make_trainer(arch)
    ro = trainer.collect()
    batches = {g: trainer._cell_batch(ro, g) if level == "cell" else trainer._region_batch(ro, g)
               for g in trainer.policy.spec.groups}
    before = {g: log_probs(trainer, g, level, td) for g, td in batches.items() if td is not None}
    trainer.update(ro, iteration=1, log=lambda *a: None)  # past the warm-up: actors train
    key = ("agents",) if level == "cell" else ()
    for g, lp in before.items():
        adv = batches[g][key + ("advantage",)][..., 0]
        adv = (adv - adv.mean(0)) / adv.std(0).clamp_min(1e-8)  # what MAPPOLoss weighs the ratio by
        change = log_probs(trainer, g, level, batches[g]) - lp
        assert float(change.abs().max()) > 0, g  # the actor moved ...
        assert float((change * adv).sum()) > 0, g  # ... towards the advantaged actions


def test_the_critic_warm_up_leaves_the_actors_unchanged():
    trainer = make_trainer()
    ro = trainer.collect()
    actors = {k: v.clone() for k, v in trainer.policy.state_dict().items() if "critic" not in k}
    critics = {k: v.clone() for k, v in trainer.policy.state_dict().items() if "critic" in k}
    trainer.update(ro, iteration=0, log=lambda *a: None)
    after = trainer.policy.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in actors.items())
    assert any(not torch.equal(v, after[k]) for k, v in critics.items())


@pytest.mark.parametrize("level", ["cell", "region"])
def test_the_loss_is_the_clipped_surrogate_on_standardised_advantages(level):
    trainer = make_trainer()
    ro = trainer.collect()
    with torch.no_grad():  # move the policy off the behaviour one, so ratios differ from 1
        gen = torch.Generator().manual_seed(1)
        for p in trainer.policy.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen))
    g = "drones"
    td = trainer._cell_batch(ro, g) if level == "cell" else trainer._region_batch(ro, g)
    out = trainer.losses[(g, level)](td)
    key = ("agents",) if level == "cell" else ()
    adv = td[key + ("advantage",)][..., 0]
    adv = (adv - adv.mean(0)) / adv.std(0).clamp_min(1e-6)  # per agent for the cell level (MAPPOLoss's exclude dim)
    logits = trainer._logits(trainer.policy, g, level, td)
    lp = torch.log_softmax(logits, -1).gather(-1, td[key + ("action",)][..., None].long())[..., 0]
    ratio = (lp - td[key + ("action_log_prob",)]).exp()
    eps = trainer.cfg.clip_epsilon
    mine = -torch.min(ratio * adv, ratio.clamp(1 - eps, 1 + eps) * adv).mean()
    assert float((ratio.detach() - 1).abs().max()) > 0.01
    grads = []
    for loss in (out["loss_objective"], mine):
        trainer.opt.zero_grad()
        loss.backward(retain_graph=True)
        grads.append(torch.cat([p.grad.flatten() for p in trainer.policy.parameters() if p.grad is not None]))
    assert float(out["loss_objective"].detach()) == pytest.approx(float(mine.detach()), rel=1e-4, abs=1e-6)
    assert torch.allclose(grads[0], grads[1], rtol=1e-3, atol=1e-6)


@pytest.mark.parametrize("level", ["cell", "region"])
def test_the_kl_term_reads_the_losss_own_logits(level):
    """The KL to the cloned teacher reuses the logits the loss has just computed (one actor pass,
    not two): its gradient equals that of a separate forward pass."""
    trainer = make_trainer()
    with torch.no_grad():  # a teacher unlike the policy, so the KL has a gradient
        gen = torch.Generator().manual_seed(3)
        for p in trainer.teacher.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=gen))
    ro = trainer.collect()
    g = "drones"
    td = trainer._cell_batch(ro, g) if level == "cell" else trainer._region_batch(ro, g)
    td = trainer._with_teacher_logits(g, level, td)
    key = ("agents", "teacher_logits") if level == "cell" else "teacher_logits"
    assert torch.allclose(td[key], trainer._logits(trainer.teacher, g, level, td), atol=1e-6)
    grads = []
    for separate in (False, True):
        trainer.opt.zero_grad()
        out = trainer.losses[(g, level)](td)
        now = trainer.loss_logits[(g, level)].take()
        if separate:
            now = trainer._logits(trainer.policy, g, level, td)
        (out["loss_objective"] + trainer._kl(td[key], now)).backward()
        grads.append(torch.cat([p.grad.flatten() for p in trainer.policy.parameters() if p.grad is not None]))
    assert float(trainer._kl(td[key], now).detach()) > 0
    assert torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-7)
    with pytest.raises(RuntimeError, match="did not run its actor"):
        trainer.loss_logits[(g, level)].take()  # taken once: a stale value is never read twice


def test_a_linear_learning_rate_anneals_from_the_iteration_counter():
    trainer = make_trainer(lr_schedule="linear", iterations=10, lr=1e-3)
    ro = trainer.collect()
    logged = {}
    for iteration in (0, 4, 9):
        trainer.update(ro, iteration=iteration, log=lambda k, v, i: logged.__setitem__((k, i), v))
        expected = 1e-3 * (1 - iteration / 10)
        assert all(g["lr"] == pytest.approx(expected) for g in trainer.opt.param_groups)
        assert logged[("charts/learning_rate", iteration)] == pytest.approx(expected)
    constant = make_trainer(lr=1e-3, iterations=10)
    constant.update(ro, iteration=9, log=lambda *a: None)
    assert all(g["lr"] == 1e-3 for g in constant.opt.param_groups)


def test_once_the_kls_weight_is_0_the_teacher_reads_one_minibatch_and_moves_nothing():
    """After the KL's decay the teacher only feeds the logged KL: it reads each update's first
    minibatch, not the whole rollout, and a different teacher leaves the update as it was. While
    the weight is above 0, the same two teachers give two different updates."""
    trainers = [make_trainer(kl_coef=0.5, kl_decay_iterations=2) for _ in range(2)]
    with torch.no_grad():
        gen = torch.Generator().manual_seed(5)
        for p in trainers[1].teacher.parameters():
            p.add_(0.2 * torch.randn(p.shape, generator=gen))
    ro = trainers[0].collect()
    rows: dict[str, int] = {}
    for g in trainers[0].policy.spec.groups:
        trainers[0].teacher.groups[g].cell.register_forward_pre_hook(
            lambda m, args, g=g: rows.__setitem__(g, rows.get(g, 0) + args[0].shape[0]))
    logged: dict = {}
    states = []
    for t in trainers:
        t.update(ro, iteration=2, log=lambda k, v, i: logged.__setitem__(k, v))
        states.append(t.policy.state_dict())
    assert all(torch.equal(v, states[1][k]) for k, v in states[0].items())
    spec, cfg = trainers[0].policy.spec, trainers[0].cfg
    for g, n in rows.items():  # one minibatch of steps, each with a window per agent of the group
        assert 0 < n <= cfg.minibatch_size * len(spec.agents(g)) < ro.window[:, :, spec.agents(g)].shape[:3].numel()
    assert logged["losses/drones/cell_kl_teacher"] > 0  # still logged, from the one minibatch
    for t in trainers:
        t.update(ro, iteration=1, log=lambda *a: None)
    after = [t.policy.state_dict() for t in trainers]
    assert any(not torch.equal(v, after[1][k]) for k, v in after[0].items() if "critic" not in k)
