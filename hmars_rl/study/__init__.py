"""hmars_rl.study: the leader-follower study of paper 4.3.2 with simulated dyads (docs/STUDY.md).

:mod:`~hmars_rl.study.runner` (``StudyConfig``, the plan, one round, the whole study),
:mod:`~hmars_rl.study.stats` (paired tests, the hypotheses, the Markdown table) and
:mod:`~hmars_rl.cli.study` (``hmars study`` and its plots). Nothing is imported here, so that
``hmars`` starts fast. Every result is a simulation with model parameters, never human data.
"""
