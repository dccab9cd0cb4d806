"""hmars_rl.guidance: guidance streams per human and their pictures (docs/GUIDANCE.md).

:mod:`~hmars_rl.guidance.streams` (``TeamGuidance``: one stream per human, a message per step),
:mod:`~hmars_rl.guidance.config` (``GuidanceConfig``), :mod:`~hmars_rl.guidance.heatmap` (the
four descriptive types of paper 4.2 and their visual load), :mod:`~hmars_rl.guidance.stability`
(hysteresis), :mod:`~hmars_rl.guidance.rationale`, :mod:`~hmars_rl.guidance.message` (the
versioned JSON schema), :mod:`~hmars_rl.guidance.minimap`, :mod:`~hmars_rl.guidance.render`
(Fig. 1, Fig. 2), :mod:`~hmars_rl.guidance.frames` (GIF/MP4), :mod:`~hmars_rl.guidance.compare`
and :mod:`~hmars_rl.cli.guide` (``hmars guide``). Nothing is imported here, so that
``hmars`` starts fast.
"""
