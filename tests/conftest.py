import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=150, derandomize=True)
settings.register_profile("thorough", max_examples=3000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

import tkheur  # noqa: E402  (after the profiles: hypothesis reads them at import)
from tkheur.core.files import absolute  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


PATH_VARIABLES = ("TKHEUR_DATA", "TKHEUR_MOVINGAI", "TKHEUR_MODELS")


def pytest_configure(config):
    """Paths given relative to the folder pytest was started in stay right in every test, also in the
    subprocesses that run the CLIs in other folders: resolve them once, here."""
    for name in PATH_VARIABLES:
        if os.environ.get(name):
            os.environ[name] = absolute(os.environ[name])
    for opt in ("data_dir", "movingai_dir"):
        v = config.getoption(opt, default=None)
        if v:
            setattr(config.option, opt, absolute(v))


def pytest_addoption(parser):
    parser.addoption("--data-dir", default=None, help="dataset folder <env>/<split>/<n>.png (default $TKHEUR_DATA)")
    parser.addoption("--movingai-dir", default=None, help="folder with arena.map(.scen) (default $TKHEUR_MOVINGAI)")


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    """One ti.init per test process, on the CPU."""
    tkheur.init("cpu")


@pytest.fixture(scope="session")
def data_dir(request):
    d = request.config.getoption("--data-dir") or os.environ.get("TKHEUR_DATA")
    if not d or not Path(d).is_dir():
        pytest.skip("real dataset not given (--data-dir or $TKHEUR_DATA)")
    return Path(d)


@pytest.fixture(scope="session")
def movingai_dir(request):
    d = request.config.getoption("--movingai-dir") or os.environ.get("TKHEUR_MOVINGAI")
    if not d and os.environ.get("TKHEUR_DATA"):
        d = str(Path(os.environ["TKHEUR_DATA"]).parent / "movingai")
    if not d or not (Path(d) / "arena.map.scen").is_file():
        pytest.skip("Moving AI files not given (--movingai-dir or $TKHEUR_MOVINGAI)")
    return Path(d)


def random_map(rng, h, w, density):
    """A random bool map with obstacles at ``density``."""
    return rng.random((h, w)) >= density


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
