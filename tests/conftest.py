import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def pytest_configure(config):
    # until pyproject.toml registers it (another branch): tests that spawn processes or
    # take more than a couple of seconds
    config.addinivalue_line("markers", "slow: spawns processes or takes more than a few seconds")
