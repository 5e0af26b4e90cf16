"""The outer loop: choosing a fixture pose from the scene's depth image (paper, Section IV-A).

- ``cem``: the cross-entropy method over a pose box (pure numpy, batched objective).
- ``qnet``: the CNN Q_w(depth image, pose) -> predicted R^f, its regression fit, the argmax by CEM, save/load.

Nothing is imported here, so ``import fixture_bench.outer.cem`` does not load torch.
"""
