"""Train the hierarchical team from a script, without the ``hmars`` command.

    python examples/train_script.py                      # the default config (minutes to hours)
    python examples/train_script.py --tiny --runs-dir /tmp/runs   # a budget of seconds

The parts are the ones ``hmars train`` uses: a config (the simulator, the team's networks, the
algorithm's settings), the :class:`~hmars_rl.trainers.trainer.Trainer` that runs imitation and
then MAPPO, and callbacks, which see every stage of the run. Everything the command does besides
training (TensorBoard, progress bars, checkpoints, Ctrl-C) is itself a callback, so a script
adds its own the same way.
"""

from __future__ import annotations

import argparse

from hmars_rl.config import from_dict, to_dict
from hmars_rl.experiment import ExperimentConfig, load_config
from hmars_rl.trainers.callbacks import Callback
from hmars_rl.trainers.trainer import RunOptions, Trainer


class DefusedLog(Callback):
    """Print the mines defused per finished training episode after every MAPPO iteration.

    ``trainer.last`` holds the last value of every metric the run logged (CleanRL's names),
    ``trainer.counters`` the phase, iteration and frames; ``trainer.request_stop()`` would end
    MAPPO after this iteration (e.g. on a target return).
    """

    def on_iteration_end(self, trainer, info):
        c = trainer.counters
        print(f"iteration {c['iteration']:3d}  frames {c['frames']:7d}  "
              f"defused {trainer.last.get('charts/episode_defused', float('nan')):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiny", action="store_true", help="a budget of seconds: small maps, few steps (a smoke test)")
    ap.add_argument("--runs-dir", default="runs", help="parent folder of the run folder")
    args = ap.parse_args()

    exp = load_config()  # configs/default.yaml; a path loads another one
    exp.train.name, exp.train.runs_dir = "script", args.runs_dir
    if args.tiny:
        # The env: small maps (the observation's image size must divide into them), short episodes.
        exp.env.map.height = exp.env.map.width = 24
        exp.env.observation.global_size, exp.env.max_steps = 12, 30
        # The team's imitation of the tabular teacher: one short rollout, one epoch, no DAgger.
        exp.train.train_maps = 1
        t = exp.train.teacher
        t.envs, t.steps, t.bc_epochs, t.dagger_rounds, t.workers = 1, 12, 1, 0, 1
        # The algorithm (MAPPO): a few small iterations; the critic warm-up is its first one.
        p = exp.train.ppo
        p.iterations, p.envs, p.rollout_steps, p.minibatch_size, p.critic_warmup_iterations = 3, 2, 8, 16, 1
    exp = from_dict(ExperimentConfig, to_dict(exp))  # the overrides are checked like a config file's fields

    # overwrite: the script's run folder is started afresh each time (a used one is refused otherwise).
    trainer = Trainer(exp, callbacks=[DefusedLog()], options=RunOptions(overwrite=True, progress=not args.tiny))
    result = trainer.run()
    print(f"final checkpoint {result['checkpoint']}: iteration {result['counters']['iteration']}")


if __name__ == "__main__":
    main()
