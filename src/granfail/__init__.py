"""granfail."""
