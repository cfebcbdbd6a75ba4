"""Pixel encoders for the driver: uint8 frames in, a feature vector out (normalised inside).

XLA's CPU convolutions, and above all their backward pass, are slow next to its matmuls, so the candidates
range from the classic NatureCNN to a patch encoder that is one matmul over non-overlapping patches
(a stride-8 8x8 convolution written as a reshape + Dense). `experiments/bench_encoders.py` measures them.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp


def _to_float(frames):
    return frames.astype(jnp.float32) * (1.0 / 255.0)


class PatchEncoder(nn.Module):
    """Non-overlapping patches -> shared Dense (one matmul) -> Dense. Fast forward and backward on CPU."""

    patch: int = 8
    patch_features: int = 64
    features: int = 256

    @nn.compact
    def __call__(self, frames):
        x = _to_float(frames)
        *batch, h, w, c = x.shape
        p = self.patch
        x = x.reshape(*batch, h // p, p, w // p, p, c)
        x = jnp.moveaxis(x, -4, -3).reshape(*batch, (h // p) * (w // p), p * p * c)
        x = nn.relu(nn.Dense(self.patch_features, name="patches")(x))
        x = x.reshape(*batch, -1)
        return nn.relu(nn.Dense(self.features, name="mix")(x))


class SlimCNN(nn.Module):
    """NatureCNN's shape with fewer channels (16-32-32)."""

    channels: tuple = (16, 32, 32)
    features: int = 256

    @nn.compact
    def __call__(self, frames):
        x = _to_float(frames)
        for ch, k, s in zip(self.channels, (8, 4, 3), (4, 2, 1)):
            x = nn.relu(nn.Conv(ch, (k, k), strides=(s, s), padding="VALID")(x))
        x = x.reshape(*x.shape[:-3], -1)
        return nn.relu(nn.Dense(self.features)(x))


class NatureCNN(SlimCNN):
    """The DQN/SB3 encoder (32-64-64, 512 features), the reference point."""

    channels: tuple = (32, 64, 64)
    features: int = 512


class SpaceToDepthCNN(nn.Module):
    """Space-to-depth by 4 (64x64x3 -> 16x16x48), then two small convs: most work moves into channels."""

    block: int = 4
    channels: tuple = (32, 32)
    features: int = 256

    @nn.compact
    def __call__(self, frames):
        x = _to_float(frames)
        *batch, h, w, c = x.shape
        b = self.block
        x = x.reshape(*batch, h // b, b, w // b, b, c)
        x = jnp.moveaxis(x, -4, -3).reshape(*batch, h // b, w // b, b * b * c)
        x = nn.relu(nn.Conv(self.channels[0], (3, 3), strides=(2, 2), padding="VALID")(x))
        x = nn.relu(nn.Conv(self.channels[1], (3, 3), strides=(1, 1), padding="VALID")(x))
        x = x.reshape(*x.shape[:-3], -1)
        return nn.relu(nn.Dense(self.features)(x))


ENCODERS = {
    "patch": PatchEncoder,
    "slim": SlimCNN,
    "nature": NatureCNN,
    "s2d": SpaceToDepthCNN,
}
