"""Generated files are reproduced by codegen; the runtime never imports sympy."""

import subprocess
import sys

from codegen import emit_jax
from codegen.__main__ import TARGETS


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
