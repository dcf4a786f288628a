"""``python -m codegen [--check]``: write (or check) every generated file."""

from __future__ import annotations

import argparse
import pathlib
import sys

from codegen import emit_c, emit_jax

ROOT = pathlib.Path(__file__).resolve().parent.parent
TARGETS = {
    ROOT / "jaxsafe" / "_generated" / "kinematics.py": emit_jax.render,
    ROOT / "jaxsafe" / "native" / "jaxsafe.h": emit_c.render_header,
    ROOT / "jaxsafe" / "native" / "jaxsafe.c": emit_c.render_source,
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail if a file differs")
    args = parser.parse_args(argv)
    stale = []
    for path, render in TARGETS.items():
        text = render()
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(path)
        else:
            path.write_text(text)
            print(f"wrote {path.relative_to(ROOT)}")
    for path in stale:
        print(f"stale: {path.relative_to(ROOT)} (run python -m codegen)", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
