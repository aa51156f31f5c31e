"""fwsens."""
