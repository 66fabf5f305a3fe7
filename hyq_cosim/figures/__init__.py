"""Figures of runs (PNG through explicit matplotlib canvases: no global backend switch)."""
