"""Figures and reports, Qt-free (matplotlib's Agg canvas, no pyplot state)."""
