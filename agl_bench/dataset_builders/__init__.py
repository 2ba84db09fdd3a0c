"""Dataset builders: turn a dataset's files into a versioned episode manifest.

Installed as ``agl_bench.dataset_builders`` (the repository folder ``dataset_builders/``).
"""
