"""Procedurally generated search areas for active geo-localization.

The main entry point is :func:`agl_bench.worlds.synthetic.generate_area`, which builds a
deterministic, textured top-down RGB "search area" together with per-cell text descriptions
and JSON-serialisable semantics.
"""
