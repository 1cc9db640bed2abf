"""Experiments: thin scripts that call the library and draw figures."""
