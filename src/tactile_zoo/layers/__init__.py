"""Layers shared by the encoders, the observation encoder, the ACT policy and training.

- :mod:`.batchnorm`: folding frozen BatchNorms into their convolutions (deployment, and live
  while training with ``RunConfig.fold_frozen_bn``).
- :mod:`.patchify`: the matmul patch embedding of ViT-style encoders and the CPU bf16 probes.
- :mod:`.pos_embed`: the fixed sinusoidal position embeddings.

They depend on torch alone: no encoder, fusion or policy of the library.
"""
