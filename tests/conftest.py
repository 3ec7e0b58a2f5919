from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.fixture
def coarse_text() -> str:
    return (EXAMPLES / "ha_bobaru_2010_coarse.toml").read_text()


@pytest.fixture
def write_case(tmp_path):
    def write(text: str, name: str = "case.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write
