"""Vision: a convolutional VAE over camera frames (`synjax.vision.vae`, trained by
`python -m synjax.vision.train_vae`) and the `latent` observation wrapper (`synjax.vision.latent`).
Specification/details: docs/vision.md#vision-the-vae-encoder-and-the-latent-observation-mode
"""

from synjax.vision.vae import (
    PRESETS,
    VAE,
    Decoder,
    Encoder,
    VAEConfig,
    encode_mean,
    load_encoder,
    save_encoder,
    train_vae,
    vae_loss,
)

__all__ = [
    "PRESETS",
    "VAE",
    "Decoder",
    "Encoder",
    "VAEConfig",
    "encode_mean",
    "load_encoder",
    "save_encoder",
    "train_vae",
    "vae_loss",
]
