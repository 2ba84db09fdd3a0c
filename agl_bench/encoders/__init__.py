"""Multi-modal encoders (CLIP-MMFE style): aerial patches, ground photos and text in one space.

Only :mod:`agl_bench.encoders.base` and :mod:`agl_bench.app.encoder_commands` are light; the
backends import torch.
"""
