"""Shared fixtures; puts this folder on ``sys.path`` so that test files import
``helpers`` (never one another)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def paper_study():
    """The source study, ``studies/paper.toml`` (:func:`helpers.paper_study`)."""
    from helpers import paper_study as load

    return load()
