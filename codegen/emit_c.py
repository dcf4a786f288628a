"""Print :data:`codegen.derive.PROFILES` as C99 and splice them into the C path.

Two generated files, both self-contained (C99, ``<math.h>`` only, no
allocation, no global state):

* ``jaxsafe/native/jaxsafe.h``: the public interface (from
  ``codegen/native_template.h``);
* ``jaxsafe/native/jaxsafe.c``: the expression functions printed here from
  the same SymPy profiles as the JAX module, followed by the case logic of
  ``jaxsafe/certificates.py``, ``search.py`` and ``ranges.py`` ported by hand in
  ``codegen/native_template.c``, with the solver constants taken from
  ``jaxsafe.search``, ``jaxsafe.certificates`` and ``jaxsafe.tolerances`` themselves.

Each expression is printed after the same common-subexpression elimination as
``codegen.emit_jax`` and with integer powers spelled out as the products
``jax.lax.integer_pow`` computes, so the C arithmetic happens in the same
order as the JAX float64 arithmetic. The output is deterministic;
``tests/test_codegen.py`` checks it byte for byte.
"""

from __future__ import annotations

import pathlib

import numpy as np
import sympy as sp
from sympy.printing.c import C99CodePrinter

from codegen.derive import PROFILES, Profile

HERE = pathlib.Path(__file__).resolve().parent
TEMPLATE_C = HERE / "native_template.c"
TEMPLATE_H = HERE / "native_template.h"

BANNER = """/* GENERATED FILE by `python -m codegen`: do not edit by hand.
 *
 * The expression functions (jsg_*) are printed by codegen/emit_c.py from the
 * SymPy derivation in codegen/derive.py; the case logic is the hand-written
 * port of jaxsafe/{{certificates,search,ranges}}.py in codegen/{template}; the
 * solver constants come from jaxsafe/{{search,certificates,tolerances}}.py.
 * Change those and re-run codegen.
 */
"""

PREFIX = "jsg_"


class _Printer(C99CodePrinter):
    """C99 printer; ``x**2`` and ``x**3`` become the products of ``integer_pow``."""

    def _print_Pow(self, expr):
        base, exp = expr.args
        if exp.is_Integer and exp in (2, 3):
            b = self.parenthesize(base, 100)
            # jax.lax.integer_pow squares repeatedly: x**2 = x*x, x**3 = x*(x*x).
            return f"({b}*{b})" if exp == 2 else f"({b}*({b}*{b}))"
        return super()._print_Pow(expr)


def _function_source(profile: Profile, printer: _Printer) -> str:
    names = [name for name, _ in profile.outputs]
    exprs = [expr for _, expr in profile.outputs]
    temps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("_t"), optimizations="basic")
    args = [f"double {a}" for a in profile.args]
    single = len(names) == 1
    if not single:
        args += [f"double *out_{name}" for name in names]
    ret = "double" if single else "void"
    lines = [f"/* {profile.doc} */",
             f"static inline {ret} {PREFIX}{profile.name}({', '.join(args)}) {{"]
    for sym, sub in temps:
        lines.append(f"    const double {sym} = {printer.doprint(sub)};")
    if single:
        lines.append(f"    return {printer.doprint(reduced[0])};")
    else:
        for name, expr in zip(names, reduced):
            lines.append(f"    *out_{name} = {printer.doprint(expr)};")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _constants() -> str:
    from jaxsafe import certificates, search, tolerances

    tol = tolerances.FEASIBILITY_TOL[np.dtype(np.float64)]
    f64 = np.dtype(np.float64)
    if search.ROOT_WEIGHTS[f64] != "anderson_bjorck":  # the rule js_solve implements
        raise ValueError(f"the C template weighs kept ends as Anderson-Bjorck, but "
                         f"search.ROOT_WEIGHTS[float64] is {search.ROOT_WEIGHTS[f64]!r}")
    return "\n".join([
        "/* Solver constants of jaxsafe/{search,certificates,tolerances}.py (float64),\n"
        " * see the comments there. */",
        f"#define JS_SOLVER_ITERATIONS {int(search.DEFAULT_ITERATIONS[f64])}",
        f"#define JS_AB_MIN_DIVISOR {float(search.AB_MIN_DIVISOR[f64])!r}",
        f"#define JS_BRAKE_SCALE_ITERATIONS {int(certificates.BRAKE_SCALE_ITERATIONS)}",
        f"#define JS_FEASIBILITY_TOL {float(tol)!r}",
        f"#define JS_SEARCH_MARGIN {float(tolerances.SEARCH_MARGIN)!r}",
        "#define JS_CLOSED_FORM_RTOL "
        f"{float(tolerances.CLOSED_FORM_RTOL[np.dtype(np.float64)])!r}",
        f"#define JS_CLOSED_FORM_ULPS {float(tolerances.CLOSED_FORM_ULPS)!r}",
        "#define JS_RESIDUAL_RESOLUTION "
        f"{float(tolerances.RESIDUAL_RESOLUTION[np.dtype(np.float64)])!r}",
    ])


def render_source() -> str:
    """The full text of ``jaxsafe/native/jaxsafe.c``."""
    printer = _Printer()
    body = "\n".join(_function_source(p, printer) for p in PROFILES)
    text = TEMPLATE_C.read_text()
    text = text.replace("/*@BANNER@*/\n", BANNER.format(template=TEMPLATE_C.name))
    text = text.replace("/*@CONSTANTS@*/", _constants())
    return text.replace("/*@EXPRESSIONS@*/\n", body)


def render_header() -> str:
    """The full text of ``jaxsafe/native/jaxsafe.h``."""
    return BANNER.format(template=TEMPLATE_H.name) + TEMPLATE_H.read_text()
