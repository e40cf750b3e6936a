"""Rerun replay of logged episodes, and the same content as PNG figures."""
