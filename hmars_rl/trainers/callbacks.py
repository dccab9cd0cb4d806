"""Callbacks: what a training run does besides training, as hooks instead of special parameters
(after BenchMARL's ``experiment/callback.py`` and Stable-Baselines3's ``callbacks.py``).

A :class:`Callback` sees the :class:`~hmars_rl.trainers.trainer.Trainer` at each point of a run,
in this order::

    on_start
    on_phase_start("imitation")  on_epoch_end ...  on_phase_end("imitation")   (new runs only)
    on_phase_start("mappo")
        on_rollout  on_iteration_end   (each MAPPO iteration)
    on_phase_end("mappo")
    on_end
    close                              (always, also after an error)

and every metric as ``on_log(tag, value, step)``. ``trainer.counters`` holds the phase, the
MAPPO iteration, the frames and the teacher samples so far; ``trainer.request_stop()`` ends the
MAPPO loop after the current iteration. The trainer's own callbacks
(:func:`default_callbacks`) write TensorBoard events, draw the progress bars, write the
checkpoints and turn SIGINT / SIGTERM into a checkpoint and a clean stop; a user's callbacks run
after them.
"""

from __future__ import annotations

import signal
import threading
from typing import TYPE_CHECKING, Any, Optional

from hmars_rl.errors import StorageError
from hmars_rl.trainers.imitation import epochs_before, stages

if TYPE_CHECKING:  # the trainer imports this module
    from hmars_rl.trainers.collectors import Rollout
    from hmars_rl.trainers.trainer import Trainer


class Callback:
    """Hooks of a training run; each does nothing unless overridden."""

    def on_start(self, trainer: "Trainer") -> None:
        """The run folder, the team and (when resuming) the counters are ready."""

    def on_phase_start(self, trainer: "Trainer", phase: str) -> None:
        """``phase`` (``"imitation"`` or ``"mappo"``) begins."""

    def on_epoch_end(self, trainer: "Trainer", epoch: int) -> None:
        """A cloning epoch of the imitation phase ended (``epoch`` counts all its rounds' epochs from 0)."""

    def on_log(self, trainer: "Trainer", tag: str, value: float, step: int) -> None:
        """A scalar metric (CleanRL's names: ``charts/``, ``losses/``, ``timers/``)."""

    def on_rollout(self, trainer: "Trainer", rollout: "Rollout") -> None:
        """A MAPPO rollout was collected, before the update on it."""

    def on_iteration_end(self, trainer: "Trainer", info: dict[str, Any]) -> None:
        """A MAPPO iteration ended; ``trainer.counters`` counts it. ``info``: its ``frames``, ``sps``,
        finished ``episodes``, and per collector its ``worker`` ids and ``weights`` digests."""

    def on_checkpoint(self, trainer: "Trainer", path) -> None:
        """A checkpoint was written to ``path``."""

    def on_phase_end(self, trainer: "Trainer", phase: str) -> None:
        """``phase`` ended (MAPPO: finished, or stopped on request)."""

    def on_end(self, trainer: "Trainer", result: dict[str, Any]) -> None:
        """The run ended normally; ``result`` is what :meth:`Trainer.run` returns."""

    def close(self, trainer: "Trainer") -> None:
        """Release what the callback holds (files, signal handlers); called also after an error."""


class CallbackList(Callback):
    """Several callbacks called in turn."""

    def __init__(self, callbacks: list[Callback]):
        self.callbacks = list(callbacks)

    def _each(self, hook: str, *args: Any) -> None:
        for cb in self.callbacks:
            getattr(cb, hook)(*args)

    def on_start(self, trainer):
        self._each("on_start", trainer)

    def on_phase_start(self, trainer, phase):
        self._each("on_phase_start", trainer, phase)

    def on_epoch_end(self, trainer, epoch):
        self._each("on_epoch_end", trainer, epoch)

    def on_log(self, trainer, tag, value, step):
        self._each("on_log", trainer, tag, value, step)

    def on_rollout(self, trainer, rollout):
        self._each("on_rollout", trainer, rollout)

    def on_iteration_end(self, trainer, info):
        self._each("on_iteration_end", trainer, info)

    def on_checkpoint(self, trainer, path):
        self._each("on_checkpoint", trainer, path)

    def on_phase_end(self, trainer, phase):
        self._each("on_phase_end", trainer, phase)

    def on_end(self, trainer, result):
        self._each("on_end", trainer, result)

    def close(self, trainer):
        for cb in self.callbacks:  # every callback gets to release its own, whatever the others raise
            try:
                cb.close(trainer)
            except Exception:  # noqa: BLE001  (an error of the run itself is already on its way)
                pass


class TensorBoard(Callback):
    """TensorBoard events in the run folder (``charts/``, ``losses/``, ``timers/``, per group)."""

    def __init__(self):
        self.writer = None

    def on_start(self, trainer):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(trainer.run_folder.path))

    def on_log(self, trainer, tag, value, step):
        try:
            self.writer.add_scalar(tag, float(value), int(step))
        except OSError as exc:  # the writer's thread re-raises a failed write (a full disk) here
            newest = trainer.run_folder.newest()
            raise StorageError(f"{trainer.run_folder.path}: TensorBoard events cannot be written "
                               f"({exc.strerror or exc}); "
                               + (f"the last checkpoint is {newest}: free space, then continue "
                                  f"with  hmars train --resume --name {trainer.train.name}" if newest else
                                  "no checkpoint yet: free space and start again")) from None

    def close(self, trainer):
        if self.writer is not None:
            self.writer.close()
            self.writer = None


class ProgressBar(Callback):
    """tqdm bars: imitation epochs, then MAPPO iterations (with SPS and the mines defused)."""

    def __init__(self, enabled: bool = True):
        self.enabled, self.bar = enabled, None

    def on_phase_start(self, trainer, phase):
        from tqdm import tqdm

        if phase == "imitation":
            tc = trainer.train.teacher
            self.bar = tqdm(total=epochs_before(tc, stages(tc)), desc="imitation (epochs)",
                            initial=epochs_before(tc, trainer.counters.get("stages_done", 0)), disable=not self.enabled)
        else:
            self.bar = tqdm(total=trainer.train.ppo.iterations, initial=trainer.counters["iteration"],
                            desc="MAPPO (iterations)", disable=not self.enabled)

    def on_epoch_end(self, trainer, epoch):
        self.bar.update(1)

    def on_iteration_end(self, trainer, info):
        self.bar.update(1)
        self.bar.set_postfix(sps=f"{info['sps']:.0f}", defused=f"{trainer.last.get('charts/episode_defused', 0):.2f}")

    def on_phase_end(self, trainer, phase):
        self.close(trainer)

    def close(self, trainer):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class Checkpoints(Callback):
    """A checkpoint after imitation (also kept as ``imitation.pt``), every ``train.checkpoint_every``
    MAPPO iterations, at the last one, and where MAPPO stops early."""

    def on_phase_end(self, trainer, phase):
        cfg, it = trainer.train, trainer.counters["iteration"]
        if phase == "imitation":
            path = trainer.save_checkpoint()
            # Kept apart from the pruned series: the cloned team is the baseline MAPPO is measured against.
            trainer.run_folder.keep_imitation(path)
        elif it % cfg.checkpoint_every and it < cfg.ppo.iterations:
            trainer.save_checkpoint()

    def on_iteration_end(self, trainer, info):
        cfg, it = trainer.train, trainer.counters["iteration"]
        if it % cfg.checkpoint_every == 0 or it == cfg.ppo.iterations:
            trainer.save_checkpoint()


class Interrupted(KeyboardInterrupt):
    """A signal stopped the run before it had anything to checkpoint; ``exit_code`` is 128 + the signal."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.exit_code = 128 + signum


class StopOnSignal(Callback):
    """SIGINT (Ctrl-C) and SIGTERM stop MAPPO after the current iteration, which is then
    checkpointed; the run reports the signal (``hmars train`` exits 130 or 143). During imitation,
    whose stages take minutes, a signal stops the run at once: it continues from the last stage's
    checkpoint (or, before the first, starts again)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, say=print):
        self.say = say
        self.signum: Optional[int] = None
        self._old: dict[int, Any] = {}
        self._trainer: Optional["Trainer"] = None

    def on_start(self, trainer):
        self._trainer = trainer
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}

    def _handle(self, signum, frame) -> None:
        trainer = self._trainer
        if trainer.counters["phase"] != "mappo":
            # an imitation stage takes minutes and its checkpoint needs its end: stop now, losing only this stage
            name, newest = signal.Signals(signum).name, trainer.run_folder.newest()
            if newest is not None:
                raise Interrupted(signum, f"{name} during imitation: the work since the last checkpoint is lost; "
                                          f"continue from {newest} with  hmars train --resume --name "
                                          f"{trainer.train.name} (and the same --config)")
            raise Interrupted(signum, f"{name} during imitation, before the first checkpoint: nothing to resume; "
                                      f"the same command starts it again")
        self.signum = signum
        trainer.request_stop(signal=signum)

    def on_phase_end(self, trainer, phase):
        if phase == "mappo":  # its checkpoint is written (Checkpoints runs first): what follows is not stopped softly
            self.close(trainer)

    def on_end(self, trainer, result):
        if self.signum is not None:
            self.say(f"interrupted by {signal.Signals(self.signum).name}: checkpoint written at iteration "
                     f"{trainer.counters['iteration']}; continue with  hmars train --resume --name {trainer.train.name}"
                     f" (and the same --config)")

    def close(self, trainer):
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}


class StopAfter(Callback):
    """Stop MAPPO after ``iterations`` iterations of this call (e.g. to test resuming)."""

    def __init__(self, iterations: int):
        self.iterations, self.done = int(iterations), 0

    def on_iteration_end(self, trainer, info):
        self.done += 1
        if self.done >= self.iterations:
            trainer.request_stop()


def default_callbacks(progress: bool = True, say=print) -> list[Callback]:
    """The trainer's own: TensorBoard, the progress bars, checkpoints, SIGINT / SIGTERM."""
    return [TensorBoard(), ProgressBar(progress), Checkpoints(), StopOnSignal(say)]
