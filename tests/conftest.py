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

# Seconds of work per test file (summed test durations of session 47's suite
# on the 2-core CPU, after its slow marks; an order, not a budget).
# pytest-xdist sends whole files to the workers in collection order
# (pyproject: --dist loadfile --no-loadscope-reorder), so collecting the
# heaviest first lets the two workers end together (session 47: 799 and 775
# s of work): by default it orders files by their number of tests, and
# test_grad.py (three tests, ~200 s, most of it one compile) ran last,
# alone, while the other worker idled. Files not listed come last, in their
# usual order.
FILE_SECONDS = {
    "test_grad.py": 220, "test_api.py": 210, "test_safety.py": 200, "test_train.py": 180,
    "test_compact.py": 165, "test_chatter.py": 110, "test_blockwise.py": 90,
    "test_native.py": 85, "test_envs_mjx.py": 70, "test_tight.py": 65,
    "test_rebound.py": 40, "test_precision.py": 40, "test_envs_velocity.py": 30,
    "test_closed_form.py": 30, "test_properties.py": 25, "test_tightness.py": 15,
}


def pytest_collection_modifyitems(config, items):
    """Heaviest files first (:data:`FILE_SECONDS`); a stable sort, so each
    file keeps its own order."""
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))
