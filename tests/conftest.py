"""Test configuration: float64 on, and the CPU fusion flag that keeps XLA fast here.

``--xla_cpu_use_fusion_emitters=false``: on this project's CPUs, jax >= 0.7
runs elementwise-heavy programs far slower with the fusion emitters
(../shared/FACTS.md); it must be set before jax runs, and only where XLA
knows it (:mod:`jaxsafe.xla_flags`).
"""

from jaxsafe.xla_flags import add_cpu_fusion_flag

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
