"""Evaluation: ``memix run`` (one policy over one stream, with outputs), ``memix eval``
(policies × streams → paper-layout report and plots) and ``memix bench`` (fps and memory).

Submodules: :mod:`~memix.evaluation.runner` (streaming a backbone with a policy),
:mod:`~memix.evaluation.scoring` (metrics of one run), :mod:`~memix.evaluation.jobs` (resumable
job store), :mod:`~memix.evaluation.worker` (serial / process pool / Ray execution),
:mod:`~memix.evaluation.report` and :mod:`~memix.evaluation.plots` (report files).
Importing this package is cheap (no torch).
"""
