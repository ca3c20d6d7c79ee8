import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from settling.cli import register_configs
from settling.config import CONFIG_DIR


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


@pytest.fixture(scope="module")
def one_thread():
    """Tiny models gain nothing from intra-op threads, and on a shared 2-core machine a second,
    spinning thread makes them many times slower. Restored after the module."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(autouse=True)
def keep_threads():
    """Some experiments set torch's thread count (``threads:``); restore it after each test."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _central_differences(f, s, eps=1e-6):
    g = torch.zeros_like(s)
    for j in range(s.shape[1]):
        d = torch.zeros_like(s)
        d[:, j] = eps
        g[:, j] = (f(s + d) - f(s - d)) / (2 * eps)
    return g


@pytest.fixture
def central_differences():
    """central_differences(f, s (B, D), eps) -> (B, D): the reference gradient of a batched f."""
    return _central_differences
