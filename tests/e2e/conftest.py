import pytest

from adamap.representation.runtime import DEFAULT_WEIGHTS


@pytest.fixture
def vae_config(tmp_path):
    """A factory of fleet TOML configs; they use the shipped weights (untrained ones if none ship)."""

    def make(*, cavs: int, frames: int, extra: str = "") -> str:
        weights = DEFAULT_WEIGHTS
        if not weights.exists():
            from adamap.representation.model import TunnelVAE
            from adamap.representation.runtime import save_weights

            weights = save_weights(TunnelVAE(), tmp_path / "untrained-vae.npz")
        path = tmp_path / "fleet.toml"
        path.write_text(f'[representation]\nweights = "{weights}"\n[fleet]\ncavs = {cavs}\nframes = {frames}\n'
                        f'policy = "adamap-lite"\ntick_deadline_ms = 20000.0\n{extra}')
        return str(path)

    return make
