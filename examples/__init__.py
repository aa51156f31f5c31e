"""The example configurations shipped with fwsens, installed as ``fwsens.examples``: ``fwsens examples DIR`` copies
them into a folder to run or edit (the TOML files beside this one)."""
