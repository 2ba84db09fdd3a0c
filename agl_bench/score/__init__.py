"""Scores: success ratio per C and B with area-bootstrap intervals, the exact random and blind
references, results files, comparisons, tables and pictures. Imports only the core and data
layers.
"""
