"""Manifests and what they name: reading and writing files atomically, the typed manifest, its
areas and episodes, the embedding cache, and manifest ids resolved to folders. Imports only
:mod:`agl_bench.core`; building a default world on first use goes through a builder named by a
string, not an import.
"""
