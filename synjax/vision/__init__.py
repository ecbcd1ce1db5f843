"""Vision: a convolutional VAE over camera frames and the `latent` observation wrapper.

`synjax.vision.vae` (the model, training, checkpoints), `synjax.vision.latent` (the
`LatentObsEnv` wrapper behind `synjax.make("River-v0", obs_mode="latent", encoder_path=...)`),
`python -m synjax.vision.train_vae` (collect frames, train, save the encoder).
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
