"""Generated modules (written by codegen; never edit by hand)."""
