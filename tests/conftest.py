"""Test configuration: float64 on, the CPU fusion flag that keeps XLA fast here,
and one compilation cache for the whole run.

``--xla_cpu_use_fusion_emitters=false``: on this project's CPUs, jax >= 0.7
runs elementwise-heavy programs far slower with the fusion emitters
(../shared/FACTS.md); it must be set before jax runs, and only where XLA
knows it (:mod:`jaxsafe.xla_flags`).

Compilation cache: most of the suite's time is XLA compiling the range
solve (jaxsafe/search.py) into one program per test's
shapes. Tests in different files (and so in different pytest-xdist workers)
that build the same program share it through JAX's persistent cache in one
fresh directory per run: the controller creates it and removes it at exit,
and the workers it starts inherit its path through :data:`CACHE_ENV`. It
starts empty, so nothing carries over from an earlier run or another checkout.
"""

import atexit
import os
import shutil
import tempfile

from jaxsafe.xla_flags import add_cpu_fusion_flag

add_cpu_fusion_flag()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

CACHE_ENV = "JAXSAFE_TEST_COMPILATION_CACHE"


def _run_cache_dir() -> str:
    path = os.environ.get(CACHE_ENV)
    if path is None:  # the controller, or a run without xdist
        path = tempfile.mkdtemp(prefix="jaxsafe-test-compilation-cache-")
        os.environ[CACHE_ENV] = path
        atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


jax.config.update("jax_compilation_cache_dir", _run_cache_dir())
