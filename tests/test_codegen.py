"""Generated files are reproduced by codegen; the runtime never imports sympy."""

import subprocess
import sys

from codegen import emit_c, emit_jax
from codegen.__main__ import TARGETS
from codegen.derive import PROFILES


def test_codegen_reproduces_committed_files_byte_for_byte():
    for path, render in TARGETS.items():
        assert path.read_text() == render(), f"{path} differs: run python -m codegen"


def test_generated_module_is_marked_generated():
    text = emit_jax.render()
    assert "GENERATED FILE: do not edit by hand" in text


def test_runtime_does_not_import_sympy():
    code = "import jaxsafe, sys; jaxsafe.safe_acceleration_range; print('sympy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_c_path_is_generated_from_the_same_profiles():
    names = {path.name for path in TARGETS}
    assert {"jaxsafe.h", "jaxsafe.c"} <= names
    source = emit_c.render_source()
    assert "GENERATED FILE" in source and "GENERATED FILE" in emit_c.render_header()
    for profile in PROFILES:  # every SymPy profile is printed as a C function
        assert f"jsg_{profile.name}(" in source
    assert "@" not in source.replace("@param", "")  # every template marker was replaced


def test_c_template_refuses_a_float64_rule_it_does_not_implement(monkeypatch):
    """js_solve implements Anderson-Bjorck weights; a float64 ROOT_WEIGHTS of
    Illinois would leave the C path out of step with the JAX one, so the
    emitter raises instead of writing it."""
    import numpy as np
    import pytest

    from jaxsafe import search

    monkeypatch.setitem(search.ROOT_WEIGHTS, np.dtype(np.float64), "illinois")
    with pytest.raises(ValueError, match="ROOT_WEIGHTS"):
        emit_c.render_source()
