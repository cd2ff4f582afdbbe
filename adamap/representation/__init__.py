"""The VAE with early-exit tunnels, its losses, training, profile dataset and latent codec."""
