"""Joint-space chunking: what ACT (``methods/act``) and Diffusion Policy (``methods/diffusion_policy``)
share, and what a new joint-space method subclasses. Not a method itself: it registers no runner.

- ``methods.joint_chunk.runner.JointChunkRunner``: the Runner plumbing (one policy named
  ``"policy"``, joint-space observations and actions, chunked execution, checkpoints that hold the
  normalisation statistics, resumable training). A subclass supplies the model, its loss and the
  chunk prediction.
- ``methods.joint_chunk.common``: the demo dataset over joint positions, normalisation, the
  ResNet-18 image encoder, the image augmentation, chunked execution and the training loop.
"""
