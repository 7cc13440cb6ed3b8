"""Speed measurements of tactile_zoo (not part of the installed library).

``python -m benchmarks run [--device cpu|cuda] [--quick | --smoke] [--out DIR]`` runs the suite
(:mod:`benchmarks.suite`); ``policy_step.py``, ``default_path.py``, ``encoders.py`` and
``soak_rollout.py`` here are single-purpose scripts. Speed claims live here, never in tests.
"""
