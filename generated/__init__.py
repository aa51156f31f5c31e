"""Generated models of fwsens (output of `make generate`; do not edit)."""
