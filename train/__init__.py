"""Training with brax PPO on the project's environments, evaluation and paper tables.

``python -m train --task velocity_max --freq 20 --action-mode safe --preset smoke``
trains (see :mod:`train.runner` for the run folder), ``python -m train.evaluate
RUN`` evaluates. Presets are data in :mod:`train.presets`. Importing this
package changes nothing in jax; the brax compatibility shim is applied
explicitly by :func:`train.runner.train` (:mod:`train.compat`).
"""
