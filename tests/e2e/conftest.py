import pytest


@pytest.fixture
def vae_config(tmp_path):
    """A factory of small fleet TOML configs (the shipped weights, AdaMap-Lite)."""

    def make(*, cavs: int, frames: int, extra: str = "") -> str:
        path = tmp_path / "fleet.toml"
        path.write_text(f'[fleet]\ncavs = {cavs}\nframes = {frames}\npolicy = "adamap-lite"\n'
                        f'tick_deadline_ms = 20000.0\n{extra}')
        return str(path)

    return make
