import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from settling.config import CONFIG_DIR, register_configs


@pytest.fixture
def compose_cfg():
    """compose_cfg(config_name, overrides) -> DictConfig, via Hydra's compose API."""
    register_configs()

    def _compose(name="eval", overrides=()):
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            return compose(config_name=name, overrides=list(overrides))

    yield _compose
    GlobalHydra.instance().clear()
